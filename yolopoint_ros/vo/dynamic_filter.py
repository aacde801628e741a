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


def boxes_in_right_image(boxes: np.ndarray, disparity_ranges_px: np.ndarray, image_width: int,
                         margin_px: float) -> np.ndarray:
    """Where a rectified pair's left-image boxes (M×6) lie in the right image, without detecting there.

    A left point at u is at u - d in the right image (d > 0), so each box is swept over its object's disparity
    range (M×2: d_min, d_max) to [x_min - d_max, x_max - d_min]. A box that reaches the left image's right border
    (within margin_px) continues to the right image's: the right camera sees more of an object leaving there.
    """
    right = np.array(boxes, np.float32).reshape(-1, 6)
    ranges = np.asarray(disparity_ranges_px, np.float32).reshape(-1, 2)
    leaving = right[:, 2] >= image_width - 1 - margin_px
    right[:, 0] -= ranges[:, 1]
    right[:, 2] = np.where(leaving, image_width - 1, right[:, 2] - ranges[:, 0])
    return right
