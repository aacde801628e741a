"""Per-frame trajectory errors: position error after alignment (ATE) and frame-to-frame relative error (RPE)."""

from __future__ import annotations

import numpy as np


def rotation_angle_rad(rotations: np.ndarray) -> np.ndarray:
    """Angle of each ...×3×3 rotation (a 4×4 pose's block works too).

    atan2 of sine and cosine equals the devkit's acos((trace - 1) / 2) but keeps its precision near zero,
    where acos turns rounding noise of 1e-16 into angles of 1e-8.
    """
    r = np.asarray(rotations)[..., :3, :3]
    cos_angle = (np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0
    axis_times_sin = np.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], axis=-1
    )
    return np.arctan2(np.linalg.norm(axis_times_sin, axis=-1) / 2.0, cos_angle)


def relative_pose_errors(
    gt_poses: np.ndarray, est_poses: np.ndarray, first: np.ndarray, last: np.ndarray
) -> np.ndarray:
    """K×4×4 inv(est_first⁻¹ est_last) · (gt_first⁻¹ gt_last): what the estimate got wrong over each step."""
    delta_gt = np.linalg.inv(gt_poses[first]) @ gt_poses[last]
    delta_est = np.linalg.inv(est_poses[first]) @ est_poses[last]
    return np.linalg.inv(delta_est) @ delta_gt


def frame_to_frame_errors(gt_poses: np.ndarray, est_poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RPE over consecutive frames: (N-1) translation errors in metres and rotation errors in radians."""
    frames = np.arange(len(gt_poses) - 1)
    errors = relative_pose_errors(gt_poses, est_poses, frames, frames + 1)
    return np.linalg.norm(errors[:, :3, 3], axis=1), rotation_angle_rad(errors)


def position_errors_m(gt_xyz: np.ndarray, est_xyz: np.ndarray) -> np.ndarray:
    """Per-frame distance between ground-truth and (already aligned) estimated positions."""
    return np.linalg.norm(gt_xyz - est_xyz, axis=1)


def rmse(values: np.ndarray) -> float:
    """Root mean square of a non-empty 1-D array."""
    return float(np.sqrt(np.mean(np.square(values))))
