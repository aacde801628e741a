"""Rectified stereo: which left-right pairs are allowed, sub-pixel disparity by row search, triangulation."""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from yolopoint_ros.camera import Camera
from yolopoint_ros.features.base import Features
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.matching import Matches, mutual_nearest_pairs, pair_distances


def stereo_candidates(keypoints_left_px: np.ndarray, keypoints_right_px: np.ndarray,
                      config: VOConfig) -> tuple[np.ndarray, np.ndarray]:
    """Candidate pairs (index_left, index_right) allowed by the rectified epipolar constraint
    (|v_left - v_right| <= tolerance) and the disparity range, found by a row search, not all pairs."""
    tolerance = config.epipolar_tolerance_px
    order = np.argsort(keypoints_right_px[:, 1], kind="stable")
    rows_right = keypoints_right_px[order, 1]
    low = np.searchsorted(rows_right, keypoints_left_px[:, 1] - tolerance, side="left")
    high = np.searchsorted(rows_right, keypoints_left_px[:, 1] + tolerance, side="right")
    index_left, position = expand_runs(low, high)
    index_right = order[position]
    disparity = keypoints_left_px[index_left, 0] - keypoints_right_px[index_right, 0]
    keep = (disparity >= config.min_disparity_px) & (disparity <= config.max_disparity_px)
    return index_left[keep], index_right[keep]


def stereo_matches(left: Features, right: Features, config: VOConfig,
                   groups: list[tuple[np.ndarray, np.ndarray]]) -> list[Matches]:
    """Per group (bool masks over the left and the right keypoints): the mutual-NN stereo matches (indices into
    `left` and `right`) of its left keypoints among its right keypoints, the pairs allowed by stereo_candidates.

    Each group gets what matching its subsets alone would give (the same candidates, in the same order), but the
    candidates and their descriptor distances are found once for all groups (the static keypoints and, for the
    box motion check, the dynamic ones)."""
    candidates = stereo_candidates(left.keypoints_px, right.keypoints_px, config)
    distances = pair_distances(left, right, *candidates)
    max_distance = config.max_hamming_distance if left.binary else config.max_l2_distance
    matches = []
    for left_mask, right_mask in groups:
        kept = left_mask[candidates[0]] & right_mask[candidates[1]]
        rank_left, rank_right = np.cumsum(left_mask) - 1, np.cumsum(right_mask) - 1
        pairs = mutual_nearest_pairs(rank_left[candidates[0][kept]], rank_right[candidates[1][kept]],
                                     distances[kept], max_distance, config.ratio_test)
        matches.append(Matches(np.flatnonzero(left_mask)[pairs.index_a], np.flatnonzero(right_mask)[pairs.index_b],
                               pairs.distances))
    return matches


def triangulate_rectified(camera: Camera, keypoints_left_px: np.ndarray, disparity_px: np.ndarray) -> np.ndarray:
    """N×3 points in the left camera frame from left pixels and their disparities: z = fx·baseline / d."""
    z = camera.fx * camera.baseline_m / np.asarray(disparity_px, np.float64)
    x = (keypoints_left_px[:, 0] - camera.cx) * z / camera.fx
    y = (keypoints_left_px[:, 1] - camera.cy) * z / camera.fy
    return np.stack([x, y, z], axis=1)


def refine_disparities(left_gray: np.ndarray, right_gray: np.ndarray, keypoints_left_px: np.ndarray,
                       keypoints_right_px: np.ndarray, patch_radius_px: int,
                       search_radius_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel disparities of matched pairs by a row search on the full-resolution images.

    The (2r+1)² patch at the left keypoint is compared (zero-mean SAD) with right patches on the same row
    within ±search_radius_px of the matched right keypoint; a parabola through the best cost and its
    neighbours gives the sub-pixel offset. Pyramid keypoints are only as precise as their level, and depth
    error grows with the square of depth, so this matters for far points. Returns (disparity px, valid):
    invalid where a patch leaves the image or the best offset is at the search border (a mismatch).
    """
    height, width = left_gray.shape
    r, s = patch_radius_px, search_radius_px
    u_left = np.rint(keypoints_left_px[:, 0]).astype(np.int64)
    v = np.rint(keypoints_left_px[:, 1]).astype(np.int64)
    u_right = np.rint(keypoints_right_px[:, 0]).astype(np.int64)
    valid = ((v - r >= 0) & (v + r < height) & (u_left - r >= 0) & (u_left + r < width)
             & (u_right - s - r >= 0) & (u_right + s + r < width))
    disparity = np.full(len(keypoints_left_px), np.nan)
    if not valid.any():
        return disparity, valid
    u_left, v, u_right = u_left[valid], v[valid], u_right[valid]
    size = (2 * r + 1) ** 2
    steps = np.arange(-r, r + 1)
    offsets = np.arange(-s, s + 1)
    rows = (v[:, None, None] + steps[None, :, None]) * width
    left_pixels = np.take(left_gray.ravel(), rows + (u_left[:, None, None] + steps))
    # The right patches of all offsets are windows of one (2r+1)×(2r+1+2s) strip per pair: a quarter of the pixels
    # to gather at the defaults. The patch means are exact integer sums / size in float64, as numpy's float32 mean
    # computes them.
    strips = np.take(right_gray.ravel(), rows + (u_right[:, None, None] + np.arange(-s - r, s + r + 1)))
    column_sums = np.cumsum(strips.sum(axis=1, dtype=np.int64), axis=1)
    window_sums = column_sums[:, 2 * r:] - np.pad(column_sums[:, :-2 * r - 1], ((0, 0), (1, 0)))
    left_patches = left_pixels.astype(np.float32)
    left_patches -= (left_pixels.sum(axis=(1, 2), dtype=np.int64) / size).astype(np.float32)[:, None, None]
    windows = sliding_window_view(strips, 2 * r + 1, axis=2).transpose(0, 2, 1, 3)  # pair, offset, row, column
    right_patches = np.ascontiguousarray(windows, dtype=np.float32)
    right_patches -= (window_sums / size).astype(np.float32)[:, :, None, None]
    right_patches -= left_patches[:, None]  # in place: |right - left| is |left - right| exactly
    costs = np.abs(right_patches, out=right_patches).sum(axis=(2, 3))
    best = np.argmin(costs, axis=1)
    interior = (best > 0) & (best < len(offsets) - 1)
    index = np.arange(len(best))
    before = costs[index, np.clip(best - 1, 0, None)]
    at = costs[index, best]
    after = costs[index, np.clip(best + 1, None, len(offsets) - 1)]
    curvature = before - 2.0 * at + after
    delta = np.where(curvature > 0, 0.5 * (before - after) / np.where(curvature > 0, curvature, 1.0), 0.0)
    refined = u_left - (u_right + offsets[best] + np.clip(delta, -0.5, 0.5))
    disparity[np.flatnonzero(valid)] = np.where(interior, refined, np.nan)
    valid[np.flatnonzero(valid)] = interior
    return disparity, valid


def expand_runs(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For query i with the run [low[i], high[i]) of a sorted array: (query index, position) of every element."""
    counts = np.maximum(high - low, 0)
    query = np.repeat(np.arange(len(low)), counts)
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return query, np.repeat(low, counts) + within
