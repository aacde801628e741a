"""landmark_map: accumulates vo_node's `~/landmarks` clouds through TF into a map of the static scene, and
writes it when it stops: OUT/landmarks.ply, OUT/landmarks_top.png, OUT/landmark_map.json."""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import PointCloud2

from yolopoint_ros.cli import check_output_path, report_error
from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.data.ply import write_ply
from yolopoint_ros.errors import ConfigError, ExtrapolationError, InputError, TransformUnavailableError
from yolopoint_ros.eval.landmarks import LandmarkMap, spread_summary
from yolopoint_ros.eval.plots import plot_landmark_map
from yolopoint_ros.ros.client import landmarks_from_msg
from yolopoint_ros.ros.executable import init_ros, split_ros_args, stop_on_signals
from yolopoint_ros.ros.tf_buffer import TfBuffer
from yolopoint_ros.transform_tree import DEFAULT_CACHE_S

NODE_NAME = "landmark_map"
READY_LINE = "receiving"  # logged once the landmarks and /tf have publishers
RETRY_PERIOD_S = 0.05  # how often clouds waiting for TF are looked up again
STOP_DRAIN_S = 0.5  # on a stop, clouds already sent go on being taken in this long (a Ctrl-C right after the node)
_THROTTLE_S = 5.0
# Why a cloud was not mapped; each is a `skipped_<reason>` counter (0 until it happens).
SKIP_REASONS = ("before_tf", "not_connected", "tf_timeout", "queue_full", "bad_cloud")
OUTPUT_FILES = {"ply": "landmarks.ply", "png": "landmarks_top.png", "json": "landmark_map.json"}


@dataclass(frozen=True)
class MapOptions:
    out: Path
    landmarks_topic: str = "/yolopoint_vo/landmarks"
    map_frame: str = "odom"
    tf_cache_s: float = DEFAULT_CACHE_S
    tf_timeout_s: float = 2.0
    queue_size: int = 50
    duration_s: float | None = None
    idle_timeout_s: float | None = None
    max_range_m: float | None = None  # landmarks farther from the camera are not mapped
    inliers_only: bool = False  # map only landmarks that were inliers of their frame's pose

    def __post_init__(self) -> None:
        for flag, value in (("--tf-cache", self.tf_cache_s), ("--tf-timeout", self.tf_timeout_s),
                            ("--duration", self.duration_s), ("--idle-timeout", self.idle_timeout_s),
                            ("--max-range", self.max_range_m)):
            if value is not None and not value > 0:
                raise ConfigError(f"{flag} {value}: must be positive seconds")
        if self.queue_size < 1:
            raise ConfigError(f"--queue-size {self.queue_size}: must be at least 1 cloud")
        check_output_path(self.out, folder=True)


@dataclass
class _Cloud:
    """One landmarks cloud: what the map needs of it, and its wait for TF."""

    stamp_ns: int
    frame_id: str
    track_ids: np.ndarray
    points: np.ndarray  # N×3, camera frame
    deadline: float  # monotonic: skipped when TF has not come by then
    waiting_for: str = ""  # the SKIP_REASONS entry it would be skipped for, and why
    error: str = ""


class LandmarkMapNode(Node):
    """Looks each cloud up in TF at its stamp; clouds newer than TF wait in a bounded queue, never guessed."""

    def __init__(self, options: MapOptions):
        super().__init__(NODE_NAME)
        self.options = options
        self.tf = TfBuffer(self, options.tf_cache_s)
        self.map = LandmarkMap()
        self.counts: Counter[str] = Counter()
        self._waiting: deque[_Cloud] = deque()
        self._lock = threading.Lock()
        self._skip_logged_at: dict[str, float] = {}
        self.last_cloud_monotonic: float | None = None  # --idle-timeout counts from the first cloud on
        self.create_subscription(PointCloud2, options.landmarks_topic, self._on_cloud, QoSProfile(depth=100))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(RETRY_PERIOD_S, self._retry, clock=steady)
        self._publishers_timer = self.create_timer(RETRY_PERIOD_S, self._announce_publishers, clock=steady)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self.get_logger().info(f"mapping {self.resolve_topic_name(options.landmarks_topic)} into frame "
                               f"{options.map_frame!r}; writes {options.out} when stopped")

    def _announce_publishers(self) -> None:
        """Says once that the landmarks topic and /tf have publishers: from then on their messages reach the map
        (a script that starts the map beside a node waits for this line before it plays data)."""
        topic = self.resolve_topic_name(self.options.landmarks_topic)
        if self.count_publishers(topic) and self.count_publishers("/tf"):
            self.get_logger().info(f"{READY_LINE}: {topic} and /tf have publishers")
            self._publishers_timer.cancel()

    def _on_cloud(self, msg: PointCloud2) -> None:
        self.last_cloud_monotonic = time.monotonic()
        self.counts["clouds_received"] += 1
        try:
            if not msg.header.frame_id:
                raise InputError("landmarks cloud has an empty header.frame_id: the camera frame is needed "
                                 "to look it up in TF")
            landmarks = landmarks_from_msg(msg)
        except InputError as exc:
            self._skip("bad_cloud", str(exc))
            return
        in_range = np.ones(len(landmarks.points), bool)
        if self.options.max_range_m is not None:
            in_range = np.linalg.norm(landmarks.points, axis=1) <= self.options.max_range_m
            self.counts["landmarks_beyond_range"] += int(np.count_nonzero(~in_range))
        if self.options.inliers_only:
            self.counts["landmarks_not_inliers"] += int(np.count_nonzero(in_range & ~landmarks.inlier))
            in_range &= landmarks.inlier
        stamp = msg.header.stamp
        cloud = _Cloud(stamp.sec * 1_000_000_000 + stamp.nanosec, msg.header.frame_id,
                       landmarks.track_ids[in_range].astype(np.int64), landmarks.points[in_range].astype(float),
                       time.monotonic() + self.options.tf_timeout_s)
        with self._lock:
            if not self._map_or_skip(cloud):
                self.counts["clouds_waited_for_tf"] += 1
                if len(self._waiting) >= self.options.queue_size:
                    oldest = self._waiting.popleft()
                    self._skip("queue_full", f"{self.options.queue_size} clouds wait for TF: dropped the oldest "
                                             f"({oldest.error}); raise --queue-size if TF lags this much")
                self._waiting.append(cloud)

    def _map_or_skip(self, cloud: _Cloud) -> bool:
        """Look the cloud up: True when it is done with (mapped, skipped or an error), False to wait for TF."""
        try:
            T_map_camera = self.tf.lookup(self.options.map_frame, cloud.frame_id, cloud.stamp_ns)
        except ExtrapolationError as exc:
            if exc.into_future:
                cloud.waiting_for, cloud.error = "tf_timeout", str(exc)
                return False
            if exc.before_first:
                self._skip("before_tf", str(exc))
            else:
                self.counts["extrapolation_errors"] += 1
                self.get_logger().error(f"{exc} (landmarks cloud not mapped)", throttle_duration_sec=_THROTTLE_S)
            return True
        except TransformUnavailableError as exc:
            cloud.waiting_for, cloud.error = "not_connected", str(exc)
            return False
        self.map.add(cloud.stamp_ns, T_map_camera, cloud.track_ids, cloud.points)
        self.counts["clouds_mapped"] += 1
        return True

    def _retry(self, expire_all: bool = False) -> None:
        now = time.monotonic()
        with self._lock:
            still_waiting = deque()
            for cloud in self._waiting:
                if self._map_or_skip(cloud):
                    continue
                if expire_all or now >= cloud.deadline:
                    self._skip(cloud.waiting_for, f"{cloud.error} (gave up after {self.options.tf_timeout_s} s)")
                else:
                    still_waiting.append(cloud)
            self._waiting = still_waiting

    def _skip(self, reason: str, why: str) -> None:
        key = f"skipped_{reason}"
        self.counts[key] += 1
        now = time.monotonic()
        if now - self._skip_logged_at.get(reason, float("-inf")) >= _THROTTLE_S:  # each reason at most this often
            self._skip_logged_at[reason] = now
            self.get_logger().warning(f"landmarks cloud skipped ({reason}, {self.counts[key]} so far): {why}")

    def counters(self) -> dict[str, int]:
        keys = ("clouds_received", "clouds_mapped", "clouds_waited_for_tf", *(f"skipped_{r}" for r in SKIP_REASONS),
                "extrapolation_errors", "landmarks_beyond_range", "landmarks_not_inliers")
        return {**{key: self.counts[key] for key in keys}, "tf_rejected": self.tf.rejected}

    def _publish_diagnostics(self) -> None:
        values = {**self.counters(), "waiting_for_tf": len(self._waiting),
                  "observations": self.map.observation_count}
        problems = values["extrapolation_errors"] + sum(values[f"skipped_{r}"] for r in SKIP_REASONS)
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if problems else DiagnosticStatus.OK,
            name=f"{self.get_fully_qualified_name()}: landmark map", hardware_id=self.options.map_frame,
            message=f"{values['clouds_mapped']} clouds mapped, {problems} skipped or not in TF",
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)

    def finish(self) -> dict:
        """Last look-up of the waiting clouds (the rest are skipped), then write the three files; the summary."""
        self._retry(expire_all=True)
        out = self.options.out
        map_points = self.map.map_points()
        write_ply(out / OUTPUT_FILES["ply"], map_points.as_vertices())
        plot_landmark_map(map_points.points, self.map.trajectory_xyz(), out / OUTPUT_FILES["png"],
                          f"Landmark map in {self.options.map_frame!r}: {len(map_points.track_ids)} tracks")
        summary = {
            "map_frame": self.options.map_frame,
            "landmarks_topic": self.resolve_topic_name(self.options.landmarks_topic),
            **self.counters(),
            "observations": self.map.observation_count,
            "tracks": len(map_points.track_ids),
            "tracks_seen_twice": int(np.count_nonzero(map_points.observations >= 2)),
            "spread_observations": len(map_points.spread_m),
            **spread_summary(map_points.spread_m),
            "trajectory_poses": len(self.map.trajectory),
            "files": dict(OUTPUT_FILES),
        }
        with atomic_path(out / OUTPUT_FILES["json"], suffix=".json") as tmp:
            tmp.write_text(json.dumps(summary, indent=2) + "\n")
        return summary


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="landmark_map",
        description="Map vo_node's landmarks into a TF frame; on SIGINT/SIGTERM, --duration or --idle-timeout "
                    "write OUT/landmarks.ply, OUT/landmarks_top.png and OUT/landmark_map.json. ROS arguments "
                    "after --ros-args are honoured.")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--landmarks", default=MapOptions.landmarks_topic, metavar="TOPIC",
                        help=f"landmarks cloud topic (default {MapOptions.landmarks_topic})")
    parser.add_argument("--map-frame", default=MapOptions.map_frame, help="TF frame of the map (default odom)")
    parser.add_argument("--tf-cache", type=float, default=DEFAULT_CACHE_S, metavar="S",
                        help=f"seconds of TF history kept (default {DEFAULT_CACHE_S})")
    parser.add_argument("--tf-timeout", type=float, default=MapOptions.tf_timeout_s, metavar="S",
                        help=f"how long a cloud waits for its TF (default {MapOptions.tf_timeout_s})")
    parser.add_argument("--queue-size", type=int, default=MapOptions.queue_size, metavar="N",
                        help=f"clouds that may wait for TF at once (default {MapOptions.queue_size})")
    parser.add_argument("--max-range", type=float, metavar="M",
                        help="map only landmarks within M metres of the camera (stereo depth noise grows with the "
                             "square of the range; default: all)")
    parser.add_argument("--inliers-only", action="store_true",
                        help="map only landmarks that were inliers of their frame's pose (cuts the tail of wrong "
                             "stereo matches)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument("--idle-timeout", type=float, metavar="S",
                        help="stop S seconds after the last landmarks cloud (e.g. when a bag ends); counts from the "
                             "first cloud, so a slow start does not stop it")
    return parser


def main(argv: list[str] | None = None) -> int:
    own_args, ros_args = split_ros_args(sys.argv[1:] if argv is None else list(argv))
    try:
        args = build_parser().parse_args(own_args)
    except SystemExit as exc:  # --help, or an unknown argument
        return int(exc.code or 0)
    try:
        options = MapOptions(out=args.out, landmarks_topic=args.landmarks, map_frame=args.map_frame,
                             tf_cache_s=args.tf_cache, tf_timeout_s=args.tf_timeout, queue_size=args.queue_size,
                             duration_s=args.duration, idle_timeout_s=args.idle_timeout, max_range_m=args.max_range,
                             inliers_only=args.inliers_only)
    except ConfigError as exc:
        return report_error(NODE_NAME, exc)
    stop = stop_on_signals()
    try:
        init_ros(NODE_NAME, ros_args)
    except ConfigError as exc:
        return report_error(NODE_NAME, exc)
    node = LandmarkMapNode(options)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    start = time.monotonic()
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
            now = time.monotonic()
            if options.duration_s is not None and now - start >= options.duration_s:
                break
            idle_since = node.last_cloud_monotonic
            if None not in (options.idle_timeout_s, idle_since) and now - idle_since >= options.idle_timeout_s:
                node.get_logger().info(f"no landmarks cloud for {options.idle_timeout_s} s: stopping")
                break
        drain_until = time.monotonic() + STOP_DRAIN_S
        while time.monotonic() < drain_until:
            executor.spin_once(timeout_sec=0.05)
        summary = node.finish()
        print(f"{NODE_NAME}: wrote {', '.join(str(options.out / name) for name in OUTPUT_FILES.values())}\n"
              + json.dumps(summary, indent=2), flush=True)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
