"""One evaluation of an estimated trajectory against ground truth: KITTI t_rel/r_rel, ATE and RPE, with units."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from yolopoint_ros.errors import DatasetError
from yolopoint_ros.eval.alignment import Similarity, umeyama_alignment
from yolopoint_ros.eval.kitti_metrics import (
    KITTI_SEGMENT_LENGTHS_M,
    KITTI_STEP_FRAMES,
    SegmentErrors,
    kitti_segment_errors,
    trajectory_distances_m,
    usable_segment_lengths,
)
from yolopoint_ros.eval.trajectory_metrics import frame_to_frame_errors, position_errors_m, rmse

ALIGNMENT_NAMES = {"se3": "SE(3)", "sim3": "Sim(3)"}


@dataclass(frozen=True)
class OdometryEvaluation:
    """Everything one evaluation measured, per frame and per segment; summary() is the public dict."""

    alignment: str
    transform: Similarity  # est world -> gt world, from the Umeyama fit of positions
    gt_poses: np.ndarray  # N×4×4, the common prefix
    est_aligned_poses: np.ndarray  # N×4×4 est mapped by transform (what ATE and the plot use)
    distances_m: np.ndarray  # distance travelled along gt up to each frame
    position_errors_m: np.ndarray  # per frame, after alignment
    rpe_trans_m: np.ndarray  # per consecutive frame pair
    rpe_rot_rad: np.ndarray
    segments: SegmentErrors
    segment_lengths_m: tuple[float, ...]
    segment_length_divisor: int  # 1: the devkit's lengths; 10, 100...: a short trajectory's scaled lengths
    gt_frames: int
    est_frames: int
    notes: tuple[str, ...]

    def summary(self) -> dict:
        """The metrics as plain JSON-ready values (None where a metric could not be computed)."""
        frames = len(self.gt_poses)
        name = ALIGNMENT_NAMES[self.alignment]
        has_segments = len(self.segments) > 0
        scaled = f", est scaled by {self.transform.scale:.4f} from the Sim(3) fit" if self.alignment == "sim3" else ""
        if has_segments:
            protocol = (
                "KITTI devkit"
                if self.segment_length_divisor == 1
                else (f"KITTI devkit with lengths divided by {self.segment_length_divisor} (run under 100 m)")
            )
            segment_protocol = (
                f"{protocol}, {_length_range(self.segment_lengths_m)} segments, start every "
                f"{KITTI_STEP_FRAMES} frames, mean of {len(self.segments)} segments{scaled}"
            )
        else:
            segment_protocol = "not computed: trajectory too short for any segment"
        pair_protocol = f"RMSE over {frames - 1} consecutive frame pairs{scaled}"
        return {
            "t_rel_percent": float(np.mean(self.segments.t_err) * 100) if has_segments else None,
            "r_rel_deg_per_100m": (
                float(np.degrees(np.mean(self.segments.r_err_rad_per_m)) * 100) if has_segments else None
            ),
            # How the scale wanders: est / gt distance over each segment (1 everywhere for a perfect scale).
            "scale_ratio_mean": float(np.mean(self.segments.length_ratio)) if has_segments else None,
            "scale_ratio_std": float(np.std(self.segments.length_ratio)) if has_segments else None,
            "ate_rmse_m": rmse(self.position_errors_m),
            "rpe_trans_m": rmse(self.rpe_trans_m),
            "rpe_rot_deg": float(np.degrees(rmse(self.rpe_rot_rad))),
            "frames": frames,
            "gt_frames": self.gt_frames,
            "est_frames": self.est_frames,
            "trajectory_length_m": float(self.distances_m[-1]),
            "alignment": self.alignment,
            "alignment_scale": self.transform.scale,
            "segment_lengths_m": list(self.segment_lengths_m),
            "segment_step_frames": KITTI_STEP_FRAMES,
            "segments": len(self.segments),
            # True whenever some of the devkit's eight lengths could not be used (see notes).
            "short_trajectory": self.segment_lengths_m != KITTI_SEGMENT_LENGTHS_M,
            "segment_length_divisor": self.segment_length_divisor,
            "errors_by_segment_length": [self._length_errors(length) for length in self.segment_lengths_m],
            "rpe_statistic": "rmse",
            "rpe_delta_frames": 1,
            "protocols": {
                "t_rel_percent": segment_protocol,
                "r_rel_deg_per_100m": segment_protocol,
                "scale_ratio": f"est / gt distance travelled over the t_rel segments{scaled}",
                "ate_rmse_m": f"RMSE of positions after {name} Umeyama alignment, {frames} frames",
                "rpe_trans_m": pair_protocol,
                "rpe_rot_deg": pair_protocol,
            },
            "notes": list(self.notes),
        }

    def _length_errors(self, length_m: float) -> dict:
        of_length = self.segments.length_m == length_m
        return {
            "length_m": length_m,
            "segments": int(np.count_nonzero(of_length)),
            "t_rel_percent": float(np.mean(self.segments.t_err[of_length]) * 100),
            "r_rel_deg_per_100m": float(np.degrees(np.mean(self.segments.r_err_rad_per_m[of_length])) * 100),
        }


def evaluate(gt_poses: np.ndarray, est_poses: np.ndarray, align: str = "se3") -> dict:
    """KITTI t_rel/r_rel, ATE and RPE of N×4×4 (or N×3×4) est against gt poses; the dict of `kitti_eval --json`."""
    return evaluate_trajectories(gt_poses, est_poses, align).summary()


def evaluate_trajectories(gt_poses: np.ndarray, est_poses: np.ndarray, align: str = "se3") -> OdometryEvaluation:
    """The full evaluation, per frame and per segment (for plots); est may be a prefix of gt, not longer."""
    gt = _as_poses(gt_poses, "ground-truth")
    est = _as_poses(est_poses, "estimated")
    notes = []
    if len(est) > len(gt):
        raise DatasetError(
            f"estimated trajectory has {len(est)} poses but ground truth only {len(gt)}: "
            "check that both files belong to the same sequence"
        )
    if len(est) < 2:
        raise DatasetError(f"estimated trajectory has {len(est)} pose(s): at least 2 are needed")
    if len(est) < len(gt):
        notes.append(
            f"est has {len(est)} poses, gt {len(gt)}: evaluated on the common prefix (frames 0–{len(est) - 1})"
        )
    gt_prefix = gt[: len(est)]

    transform = umeyama_alignment(est[:, :3, 3], gt_prefix[:, :3, 3], align)
    est_aligned = transform.apply_to_poses(est)
    # Relative errors ignore the rigid part of the alignment, so only its scale is applied: for se3 the
    # devkit numbers are those of the raw estimate.
    est_scaled = est.copy()
    est_scaled[:, :3, 3] *= transform.scale
    if align == "sim3":
        notes.append(f"Sim(3) alignment scaled est by {transform.scale:.4f} before all metrics")

    distances = trajectory_distances_m(gt_prefix)
    lengths, divisor = usable_segment_lengths(float(distances[-1]))
    notes.extend(_segment_notes(float(distances[-1]), lengths, divisor))
    rpe_trans, rpe_rot = frame_to_frame_errors(gt_prefix, est_scaled)
    return OdometryEvaluation(
        alignment=align,
        transform=transform,
        gt_poses=gt_prefix,
        est_aligned_poses=est_aligned,
        distances_m=distances,
        position_errors_m=position_errors_m(gt_prefix[:, :3, 3], est_aligned[:, :3, 3]),
        rpe_trans_m=rpe_trans,
        rpe_rot_rad=rpe_rot,
        segments=kitti_segment_errors(gt_prefix, est_scaled, lengths),
        segment_lengths_m=lengths,
        segment_length_divisor=divisor,
        gt_frames=len(gt),
        est_frames=len(est),
        notes=tuple(notes),
    )


def format_report(summary: dict) -> str:
    """The summary as text, one metric per line with its unit and protocol, notes first."""
    lines = [f"note: {note}" for note in summary["notes"]]
    for key, label, unit in (
        ("t_rel_percent", "t_rel", "%"),
        ("r_rel_deg_per_100m", "r_rel", "deg/100 m"),
        ("ate_rmse_m", "ate_rmse", "m"),
        ("rpe_trans_m", "rpe_trans", "m"),
        ("rpe_rot_deg", "rpe_rot", "deg"),
    ):
        value = "n/a" if summary[key] is None else f"{summary[key]:.4f}"
        lines.append(f"{label:<9} {value} {unit} ({summary['protocols'][key]})")
        if key == "r_rel_deg_per_100m" and summary["alignment"] == "sim3" and summary["scale_ratio_mean"] is not None:
            lines.append(f"scale     {summary['scale_ratio_mean']:.4f} ± {summary['scale_ratio_std']:.4f} "
                         f"(mean ± std, {summary['protocols']['scale_ratio']})")
    lines.append(f"frames    {summary['frames']} ({summary['trajectory_length_m']:.1f} m along ground truth)")
    return "\n".join(lines)


def _as_poses(poses: np.ndarray, which: str) -> np.ndarray:
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 3 or poses.shape[1:] not in ((4, 4), (3, 4)):
        raise DatasetError(f"{which} poses have shape {poses.shape}: expected N×4×4 or N×3×4 T_world_cam")
    if not np.all(np.isfinite(poses)):
        raise DatasetError(f"{which} poses contain NaN or infinity: fix the trajectory file")
    full = np.tile(np.eye(4), (len(poses), 1, 1))
    full[:, :3, :] = poses[:, :3, :]
    return full


def _length_range(lengths_m: tuple[float, ...]) -> str:
    if len(lengths_m) == 1:
        return f"{lengths_m[0]:g} m"
    return f"{lengths_m[0]:g}–{lengths_m[-1]:g} m"


def _segment_notes(trajectory_length_m: float, lengths_m: tuple[float, ...], divisor: int) -> list[str]:
    if not lengths_m:
        return [f"trajectory {trajectory_length_m:.3f} m long: too short for any segment, t_rel/r_rel not computed"]
    if divisor > 1:
        return [
            f"trajectory {trajectory_length_m:.1f} m long, shorter than the devkit's 100 m: segment lengths "
            f"divided by {divisor} ({_length_range(lengths_m)}); t_rel/r_rel not comparable with KITTI benchmark"
        ]
    missing = KITTI_SEGMENT_LENGTHS_M[len(lengths_m) :]
    if missing:
        return [
            f"trajectory {trajectory_length_m:.1f} m long: devkit segments of {_length_range(lengths_m)} only "
            f"({_length_range(missing)} need a longer trajectory)"
        ]
    return []
