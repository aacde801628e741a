"""Pairing estimated poses with ground-truth frames by their stamps (a live run may drop frames)."""

from __future__ import annotations

import numpy as np

from yolopoint_ros.errors import DatasetError

# Largest stamp difference accepted as the same frame: KITTI times.txt holds 7 significant digits.
STAMP_TOLERANCE_S = 5e-3


def associate_by_stamps(gt_stamps: np.ndarray, est_stamps: np.ndarray, num_gt: int, num_est: int) -> np.ndarray:
    """Index of the ground-truth frame of every estimated pose (nearest stamp, within STAMP_TOLERANCE_S)."""
    if len(gt_stamps) != num_gt or len(est_stamps) != num_est:
        raise DatasetError(f"stamp files do not fit the pose files: {len(gt_stamps)} stamps for {num_gt} "
                           f"ground-truth poses, {len(est_stamps)} for {num_est} estimated ones")
    after = np.clip(np.searchsorted(gt_stamps, est_stamps), 0, num_gt - 1)
    before = np.clip(after - 1, 0, num_gt - 1)
    closer_before = np.abs(gt_stamps[before] - est_stamps) < np.abs(gt_stamps[after] - est_stamps)
    frames = np.where(closer_before, before, after)
    off = np.abs(gt_stamps[frames] - est_stamps) > STAMP_TOLERANCE_S
    if off.any():
        raise DatasetError(f"{int(off.sum())} estimated stamps match no ground-truth stamp within "
                           f"{STAMP_TOLERANCE_S * 1e3:.0f} ms (first: {est_stamps[off][0]:.6f} s): "
                           "are the stamp files of the same sequence?")
    return frames
