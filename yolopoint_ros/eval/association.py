"""Pairing estimated poses with ground-truth frames by their stamps (a live run may drop frames)."""

from __future__ import annotations

import numpy as np

from yolopoint_ros.data.kitti import KITTI_EPOCH_S
from yolopoint_ros.errors import DatasetError

# Largest stamp difference accepted as the same frame: KITTI times.txt holds 7 significant digits.
STAMP_TOLERANCE_S = 5e-3


def associate_by_stamps(gt_stamps: np.ndarray, est_stamps: np.ndarray, num_gt: int, num_est: int,
                        offset_s: float | None = None) -> tuple[np.ndarray, float]:
    """(index of the ground-truth frame of every estimated pose, the offset used): nearest stamp within
    STAMP_TOLERANCE_S after subtracting `offset_s` from the estimate's stamps (None: stamp_offset)."""
    if len(gt_stamps) != num_gt or len(est_stamps) != num_est:
        raise DatasetError(f"stamp files do not fit the pose files: {len(gt_stamps)} stamps for {num_gt} "
                           f"ground-truth poses, {len(est_stamps)} for {num_est} estimated ones")
    if offset_s is None:
        offset_s = stamp_offset(gt_stamps, est_stamps)
    shifted = est_stamps - offset_s
    frames = _nearest(gt_stamps, shifted)
    off = np.abs(gt_stamps[frames] - shifted) > STAMP_TOLERANCE_S
    if off.any():
        raise DatasetError(f"{int(off.sum())} estimated stamps match no ground-truth stamp within "
                           f"{STAMP_TOLERANCE_S * 1e3:.0f} ms (first: {est_stamps[off][0]:.6f} s, offset "
                           f"{offset_s:.6f} s): are the stamp files of the same sequence?")
    return frames, offset_s


def stamp_offset(gt_stamps: np.ndarray, est_stamps: np.ndarray) -> float:
    """0 when the stamps pair as they are, else KITTI_EPOCH_S when the estimate starts after it and the ground
    truth before (a bag written by kitti_to_bag with its default --epoch-offset). A shift cannot be told from the
    stamps alone: every multiple of the frame period pairs them as well."""
    if not len(est_stamps) or _paired(gt_stamps, est_stamps) == len(est_stamps):
        return 0.0
    return KITTI_EPOCH_S if est_stamps[0] >= KITTI_EPOCH_S > gt_stamps[-1] else 0.0


def _nearest(gt_stamps: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    after = np.clip(np.searchsorted(gt_stamps, stamps), 0, len(gt_stamps) - 1)
    before = np.clip(after - 1, 0, len(gt_stamps) - 1)
    return np.where(np.abs(gt_stamps[before] - stamps) < np.abs(gt_stamps[after] - stamps), before, after)


def _paired(gt_stamps: np.ndarray, stamps: np.ndarray) -> int:
    return int(np.count_nonzero(np.abs(gt_stamps[_nearest(gt_stamps, stamps)] - stamps) <= STAMP_TOLERANCE_S))
