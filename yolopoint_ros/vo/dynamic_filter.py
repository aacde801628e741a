"""The dynamic-box filter: which boxes are of moving classes, and which keypoints lie inside them."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def dynamic_box_mask(boxes: np.ndarray, class_names: Sequence[str], dynamic_classes: Sequence[str]) -> np.ndarray:
    """Bool per box (M×6, column 5 = class_id indexing class_names): its class is in dynamic_classes.

    A class_id outside class_names is not dynamic (an unknown class cannot be named in the config).
    """
    if len(boxes) == 0:
        return np.zeros(0, bool)
    is_dynamic_class = np.array([name in set(dynamic_classes) for name in class_names], bool)
    class_ids = np.asarray(boxes)[:, 5].astype(np.int64)
    known = (class_ids >= 0) & (class_ids < len(is_dynamic_class))
    mask = np.zeros(len(boxes), bool)
    mask[known] = is_dynamic_class[class_ids[known]]
    return mask


def keypoints_in_boxes(keypoints_px: np.ndarray, boxes: np.ndarray, margin_px: float) -> np.ndarray:
    """Bool per keypoint (N×2 u, v): inside at least one box grown by margin_px on every side (edges count)."""
    return keypoints_in_each_box(keypoints_px, boxes, margin_px).any(axis=1)


def keypoints_in_each_box(keypoints_px: np.ndarray, boxes: np.ndarray, margin_px: float) -> np.ndarray:
    """N×M bool: keypoint n (u, v) is inside box m grown by margin_px on every side (edges count)."""
    if len(boxes) == 0 or len(keypoints_px) == 0:
        return np.zeros((len(keypoints_px), len(boxes)), bool)
    u = keypoints_px[:, 0:1]
    v = keypoints_px[:, 1:2]
    x_min, y_min, x_max, y_max = (boxes[None, :, i] for i in range(4))
    return (u >= x_min - margin_px) & (u <= x_max + margin_px) & (v >= y_min - margin_px) & (v <= y_max + margin_px)
