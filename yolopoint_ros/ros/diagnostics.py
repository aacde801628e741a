"""Pipeline counters of vo_node and the DiagnosticStatus built from them once per second."""

from __future__ import annotations

import time
from collections import Counter, deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from yolopoint_ros.vo.types import FrameResult, TrackingState

# Why a frame was not processed; each kind is a `rejected_<kind>` key of /diagnostics (0 until it happens).
REJECTION_KINDS = ("no_camera_info", "camera_info", "encoding", "image_size", "duplicate_stamp", "old_stamp",
                   "unpaired", "non_finite", "invalid", "internal")

_LEVELS = {TrackingState.OK: DiagnosticStatus.OK, TrackingState.INITIALIZING: DiagnosticStatus.OK,
           TrackingState.WEAK: DiagnosticStatus.WARN, TrackingState.LOST: DiagnosticStatus.ERROR}


class PipelineStats:
    """Counts frames (processed, dropped, rejected) and keeps recent receive-to-publish latencies."""

    def __init__(self, latency_window: int = 200):
        self.latencies_ms: deque[float] = deque(maxlen=latency_window)
        self.processed = 0
        self.dropped = 0  # overwritten by a newer frame before the pipeline took it
        self.rejected: Counter[str] = Counter()  # per REJECTION_KINDS entry
        self.resets = 0  # back to the origin or to a given pose (~/reset, ~/set_pose, a bag loop)
        self.restarts = 0  # the engine restarted, the odometry went on from its last pose (REP-105)
        self.paused_frames = 0  # frames that came while ~/pause held the pipeline
        self.lost = 0  # frames whose motion could not be estimated (the 1 Hz `state` shows only the last)
        self.scale_restarts = 0  # mono: re-initialisations after a loss, each with a new scale
        self.last: FrameResult | None = None
        self._period_start = time.monotonic()
        self._period_frames = 0

    def frame_done(self, received_monotonic: float, result: FrameResult) -> None:
        self.latencies_ms.append((time.monotonic() - received_monotonic) * 1e3)
        self.processed += 1
        self.lost += result.state is TrackingState.LOST
        self.scale_restarts += result.scale_restarted
        self._period_frames += 1
        self.last = result

    def status(self, name: str, hardware_id: str, unpaired: int, paused: bool = False) -> DiagnosticStatus:
        """The status of the period since the previous call (rate) and of the recent frames (latency)."""
        now = time.monotonic()
        rate_hz = self._period_frames / max(now - self._period_start, 1e-9)
        self._period_start, self._period_frames = now, 0
        p50, p95 = (np.percentile(self.latencies_ms, [50, 95]) if self.latencies_ms else (float("nan"),) * 2)
        last = self.last
        state = last.state if last is not None else None
        values = {
            "rate_hz": f"{rate_hz:.2f}",
            "latency_p50_ms": f"{p50:.1f}",
            "latency_p95_ms": f"{p95:.1f}",
            "frames_processed": str(self.processed),
            "frames_dropped": str(self.dropped),
            "frames_rejected": str(sum(self.rejected.values())),
            **{f"rejected_{kind}": str(self.rejected[kind]) for kind in REJECTION_KINDS},
            "stereo_unpaired": str(unpaired),
            "resets": str(self.resets),
            "restarts": str(self.restarts),
            "frames_paused": str(self.paused_frames),
            "frames_lost": str(self.lost),
            "keypoints": str(len(last.features)) if last else "0",
            "dynamic_keypoints": str(len(last.dynamic_keypoints_px)) if last else "0",
            "matches": str(last.num_matches) if last else "0",
            "inliers": str(last.num_inliers) if last else "0",
            "state": state.value if state else "waiting",
            # Mono: tracking against an initialised map (false while initialising or lost), its points on the
            # last frame, how often the scale restarted, and with scale_source camera_height the last frame's
            # ground points and the metres per map unit applied.
            "initialized": str(state in (TrackingState.OK, TrackingState.WEAK)).lower(),
            "map_points": str(last.map_points) if last else "0",
            "scale_restarts": str(self.scale_restarts),
            "ground_points": str(last.ground_points) if last else "0",
            "scale_correction": f"{last.scale_correction:.4g}" if last else "1",
        }
        if paused:
            level, message = DiagnosticStatus.WARN, "paused: call ~/resume to go on"
        elif state is None:
            level, message = DiagnosticStatus.WARN, "waiting for images and camera_info"
        else:
            level, message = _LEVELS[state], f"tracking {state.value}"
        return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id,
                                values=[KeyValue(key=k, value=v) for k, v in values.items()])
