"""Per-frame object labels: each actor's 3D box projected into image_0, kept when the z-buffer shows it."""

from __future__ import annotations

import numpy as np

from yolopoint_ros.data.kitti import ObjectLabel
from yolopoint_ros.data.synth.geometry import box_corners, clip_box_near
from yolopoint_ros.data.synth.scene import Actor

MIN_VISIBLE_PX = 6  # fewer owned pixels than this = hidden (behind a building, a bus, ...)
MOVING_M_PER_FRAME = 0.005


def actor_moving(actor: Actor, k: int) -> bool:
    """True when the actor's centre moves by more than 5 mm between this frame and its neighbour."""
    n = len(actor.poses)
    other = k + 1 if k + 1 < n else k - 1
    if other < 0:
        return False
    return bool(np.linalg.norm(actor.poses[other][:3, 3] - actor.poses[k][:3, 3]) > MOVING_M_PER_FRAME)


def project_box(K: np.ndarray, T_cam_obj: np.ndarray, size_whl: tuple[float, float, float], width: int,
                height: int) -> tuple[float, float, float, float] | None:
    """2D box of a 3D box's projection clipped to the image, or None when nothing of it is in view."""
    corners = box_corners(size_whl) @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    points = clip_box_near(corners)
    if len(points) == 0:
        return None
    u = K[0, 0] * points[:, 0] / points[:, 2] + K[0, 2]
    v = K[1, 1] * points[:, 1] / points[:, 2] + K[1, 2]
    x0, x1 = max(float(u.min()), 0.0), min(float(u.max()), width - 1.0)
    y0, y1 = max(float(v.min()), 0.0), min(float(v.max()), height - 1.0)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def frame_labels(K: np.ndarray, T_cam_scene: np.ndarray, actors: list[Actor], k: int,
                 owner: np.ndarray) -> list[ObjectLabel]:
    """Labels of frame k from the left view's owner buffer (actor index per pixel, -1 = static world)."""
    height, width = owner.shape
    labels = []
    for index, actor in enumerate(actors):
        box = project_box(K, T_cam_scene @ actor.poses[k], actor.size_whl, width, height)
        if box is None:
            continue
        x0, y0, x1, y1 = int(box[0]), int(box[1]), int(np.ceil(box[2])) + 1, int(np.ceil(box[3])) + 1
        if np.count_nonzero(owner[y0:y1, x0:x1] == index) < MIN_VISIBLE_PX:
            continue
        labels.append(ObjectLabel(actor.track_id, actor.class_name, actor_moving(actor, k), box))
    return labels
