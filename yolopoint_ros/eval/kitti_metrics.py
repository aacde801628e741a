"""The KITTI odometry devkit's metrics (evaluate_odometry.cpp): relative errors over 100–800 m segments."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from yolopoint_ros.eval.trajectory_metrics import relative_pose_errors, rotation_angle_rad

KITTI_SEGMENT_LENGTHS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
KITTI_STEP_FRAMES = 10  # a segment starts every 10 frames (every second at KITTI's 10 Hz)
# Below 100 m the devkit lengths are divided by 10, 100, ... down to 1 cm segments, then we give up.
_MAX_LENGTH_DIVISOR = 10**4


@dataclass(frozen=True)
class SegmentErrors:
    """One entry per evaluated segment, in the devkit's order (by start frame, then by length)."""

    first_frame: np.ndarray  # int
    last_frame: np.ndarray  # int
    length_m: np.ndarray
    t_err: np.ndarray  # translation error / segment length (fraction)
    r_err_rad_per_m: np.ndarray  # rotation error angle / segment length
    length_ratio: np.ndarray  # distance travelled along est / along gt over the segment (the scale it had there)

    def __len__(self) -> int:
        return len(self.first_frame)


def trajectory_distances_m(poses: np.ndarray) -> np.ndarray:
    """Distance travelled up to each frame, along the positions of N×4×4 poses (0 at the first frame)."""
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def usable_segment_lengths(trajectory_length_m: float) -> tuple[tuple[float, ...], int]:
    """The devkit lengths that have at least one segment on a trajectory this long, and their divisor.

    Longer than 100 m: the devkit lengths shorter than the trajectory, divisor 1 (devkit behaviour: longer
    lengths have no segment). 100 m or shorter: the devkit lengths divided by the smallest power of ten
    that gives at least one segment, so a short run still gets the same kind of number (not comparable
    with the benchmark). Empty for a trajectory of 1 cm or less.
    """
    divisor = 1
    # Segments need a frame strictly beyond the length, so the shortest one must be shorter than the run.
    while KITTI_SEGMENT_LENGTHS_M[0] / divisor >= trajectory_length_m:
        divisor *= 10
        if divisor > _MAX_LENGTH_DIVISOR:
            return (), 1
    lengths = tuple(length / divisor for length in KITTI_SEGMENT_LENGTHS_M if length / divisor < trajectory_length_m)
    return lengths, divisor


def kitti_segment_errors(
    gt_poses: np.ndarray,
    est_poses: np.ndarray,
    lengths_m: tuple[float, ...] = KITTI_SEGMENT_LENGTHS_M,
    step_frames: int = KITTI_STEP_FRAMES,
) -> SegmentErrors:
    """calcSequenceErrors of the devkit, vectorised: distances along gt, a start every step_frames frames.

    For each start and length the segment ends at the first frame whose distance is strictly greater than
    the start's distance + length (the devkit's `>`); starts without such a frame are skipped.
    """
    distances = trajectory_distances_m(gt_poses)
    starts = np.arange(0, len(gt_poses), step_frames)
    first = np.repeat(starts, len(lengths_m))
    length = np.tile(np.asarray(lengths_m, dtype=float), len(starts))
    # side="right" on the non-decreasing distances: the first index with distance > the target.
    last = np.searchsorted(distances, distances[first] + length, side="right")
    keep = last < len(gt_poses)
    first, last, length = first[keep], last[keep], length[keep]
    errors = relative_pose_errors(gt_poses, est_poses, first, last)
    est_distances = trajectory_distances_m(est_poses)
    return SegmentErrors(
        first_frame=first,
        last_frame=last,
        length_m=length,
        t_err=np.linalg.norm(errors[:, :3, 3], axis=1) / length,
        r_err_rad_per_m=rotation_angle_rad(errors) / length,
        length_ratio=(est_distances[last] - est_distances[first]) / (distances[last] - distances[first]),
    )
