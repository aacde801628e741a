"""The `~/debug_image` drawing: static and dynamic keypoints in two colours, tracks, boxes with class and score."""

from __future__ import annotations

import cv2
import numpy as np

from yolopoint_ros.vo.types import FrameResult

STATIC_BGR = (0, 255, 0)
DYNAMIC_BGR = (0, 0, 255)
TRACK_BGR = (255, 200, 0)
STATIC_BOX_BGR = (255, 0, 255)
DYNAMIC_BOX_BGR = (0, 128, 255)

# Pixel offsets of a filled disk of radius 2: markers are stamped for all keypoints at once per offset.
_DISK = np.array([(dv, du) for dv in range(-2, 3) for du in range(-2, 3) if dv * dv + du * du <= 5])


def _stamp_markers(canvas: np.ndarray, keypoints_px: np.ndarray, colour: tuple[int, int, int]) -> None:
    if len(keypoints_px) == 0:
        return
    height, width = canvas.shape[:2]
    centres = np.rint(keypoints_px[:, ::-1]).astype(np.int64)  # (v, u)
    for dv, du in _DISK:
        v = np.clip(centres[:, 0] + dv, 0, height - 1)
        u = np.clip(centres[:, 1] + du, 0, width - 1)
        canvas[v, u] = colour


def draw_debug_image(image: np.ndarray, result: FrameResult, class_names: tuple[str, ...],
                     previous_track_ids: np.ndarray, previous_keypoints_px: np.ndarray) -> np.ndarray:
    """A BGR copy of `image` with the frame's keypoints, the motion of tracked points and the boxes."""
    canvas = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    _, now, before = np.intersect1d(result.track_ids, previous_track_ids, return_indices=True)
    if len(now):
        segments = np.stack([previous_keypoints_px[before], result.features.keypoints_px[now]], axis=1)
        cv2.polylines(canvas, np.rint(segments).astype(np.int32), False, TRACK_BGR, 1, cv2.LINE_8)
    _stamp_markers(canvas, result.features.keypoints_px, STATIC_BGR)
    _stamp_markers(canvas, result.dynamic_keypoints_px, DYNAMIC_BGR)
    for box, dynamic in zip(result.boxes, result.dynamic_box_mask, strict=True):
        x_min, y_min, x_max, y_max = (int(round(float(c))) for c in box[:4])
        class_id = int(box[5])
        name = class_names[class_id] if 0 <= class_id < len(class_names) else str(class_id)
        colour = DYNAMIC_BOX_BGR if dynamic else STATIC_BOX_BGR
        cv2.rectangle(canvas, (x_min, y_min), (x_max, y_max), colour, 2)
        cv2.putText(canvas, f"{name} {float(box[4]):.2f}", (x_min, max(y_min - 4, 10)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    return canvas
