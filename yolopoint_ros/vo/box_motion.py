"""The motion check of dynamic boxes (stereo): a box whose keypoints move with the static world (a parked car) is
static for the frame; a moving object's points miss the estimated motion by about f·v/Z pixels, and one that moves
with the camera misses it by the camera's own motion."""

from __future__ import annotations

import numpy as np

from yolopoint_ros.camera import Camera
from yolopoint_ros.geometry import invert_transform

# A box is judged on its keypoints that have a temporal match and a stereo point in both frames: it needs at least
# as many as PnP itself needs (fewer say nothing about the box), and more than half of them must fit the motion.
MIN_TESTED_POINTS = 6
MIN_FITTING_SHARE = 0.5


def stereo_reprojection_errors_px(camera: Camera, T_prev_cam: np.ndarray, points_prev: np.ndarray,
                                  points_cur: np.ndarray) -> np.ndarray:
    """Per point: how far (px, the larger of the left and right image distances in the rectified pair) the previous
    frame's point, moved into the current camera by the step T_prev_cam, lands from the current frame's point.

    Both images count because a motion along the line of sight hardly moves the left pixel but changes the
    disparity; a point that ends up behind the camera gets inf.
    """
    T_cam_prev = invert_transform(T_prev_cam)
    predicted = points_prev @ T_cam_prev[:3, :3].T + T_cam_prev[:3, 3]
    errors = np.full(len(points_prev), np.inf)
    in_front = predicted[:, 2] > 0
    left = camera.project(predicted[in_front]) - camera.project(points_cur[in_front])
    focal_baseline = camera.fx * camera.baseline_m
    right = left.copy()
    right[:, 0] -= focal_baseline / predicted[in_front, 2] - focal_baseline / points_cur[in_front, 2]
    errors[in_front] = np.maximum(np.linalg.norm(left, axis=1), np.linalg.norm(right, axis=1))
    return errors


def static_boxes(in_box: np.ndarray, tested: np.ndarray, fitting: np.ndarray) -> np.ndarray:
    """Bool per box: of the keypoints inside it (in_box N×M), at least MIN_TESTED_POINTS are tested (N bools) and
    more than MIN_FITTING_SHARE of those fit the motion (N bools)."""
    num_tested = (in_box & tested[:, None]).sum(axis=0)
    num_fitting = (in_box & (tested & fitting)[:, None]).sum(axis=0)
    return (num_tested >= MIN_TESTED_POINTS) & (num_fitting > MIN_FITTING_SHARE * num_tested)
