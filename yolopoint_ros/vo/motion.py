"""Motion estimation: PnP RANSAC on stereo points, essential matrix (mono), and the step covariance."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from yolopoint_ros.camera import Camera
from yolopoint_ros.geometry import invert_transform, rotation_vector
from yolopoint_ros.vo.config import VOConfig

_ESSENTIAL_METHODS = {"ransac": cv2.RANSAC, "usac": cv2.USAC_MAGSAC}


@dataclass(frozen=True)
class MotionEstimate:
    """One step: T_prev_cam (4×4, pose of the current camera in the previous camera frame) and the
    indices, into the correspondences given to the estimator, of its inliers."""

    T_prev_cam: np.ndarray
    inliers: np.ndarray

    @property
    def num_inliers(self) -> int:
        return len(self.inliers)


def transform_from_rvec(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))[0]
    T[:3, 3] = np.asarray(tvec, np.float64).reshape(3)
    return T


def estimate_pnp(points_prev: np.ndarray, keypoints_cur_px: np.ndarray, camera: Camera,
                 config: VOConfig) -> MotionEstimate | None:
    """Metric step from 3D points of the previous frame (N×3, previous camera frame) seen at pixels of
    the current frame (N×2), by cv2.solvePnPRansac then, optionally, cv2.solvePnPRefineLM on the inliers.

    Returns None when RANSAC fails or the result is not finite.
    """
    if len(points_prev) < 6:
        return None
    object_points = np.ascontiguousarray(points_prev, np.float64)
    image_points = np.ascontiguousarray(keypoints_cur_px, np.float64)
    K = camera.K
    try:
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            object_points, image_points, K, None, iterationsCount=config.pnp_iterations,
            reprojectionError=config.pnp_reprojection_px, confidence=config.pnp_confidence,
            flags=cv2.SOLVEPNP_ITERATIVE)
    except cv2.error:
        return None
    if not ok or inliers is None or len(inliers) < 6:
        return None
    inliers = inliers.reshape(-1)
    if config.pnp_refine:
        rvec, tvec = cv2.solvePnPRefineLM(object_points[inliers], image_points[inliers], K, None, rvec, tvec)
        # The refined pose defines the inliers that are reported and used downstream.
        projected = cv2.projectPoints(object_points, rvec, tvec, K, None)[0].reshape(-1, 2)
        in_front = (object_points @ cv2.Rodrigues(rvec)[0][2] + tvec[2, 0]) > 0
        errors = np.linalg.norm(projected - image_points, axis=1)
        inliers = np.flatnonzero((errors <= config.pnp_reprojection_px) & in_front)
    T_prev_cam = invert_transform(transform_from_rvec(rvec, tvec))
    if not np.all(np.isfinite(T_prev_cam)):
        return None
    return MotionEstimate(T_prev_cam, inliers.astype(np.int64))


def estimate_essential(keypoints_prev_px: np.ndarray, keypoints_cur_px: np.ndarray, camera: Camera,
                       config: VOConfig) -> MotionEstimate | None:
    """Up-to-scale step from 2D-2D matches: cv2.findEssentialMat + cv2.recoverPose (chirality check).

    The translation of the returned T_prev_cam has unit length; the caller scales it.
    """
    if len(keypoints_prev_px) < 8:
        return None
    points_prev = np.ascontiguousarray(keypoints_prev_px, np.float64)
    points_cur = np.ascontiguousarray(keypoints_cur_px, np.float64)
    K = camera.K
    try:
        E, mask = cv2.findEssentialMat(points_prev, points_cur, K, _ESSENTIAL_METHODS[config.essential_method],
                                       config.essential_confidence, config.essential_threshold_px)
        if E is None or E.shape != (3, 3):
            return None  # several solutions (degenerate motion) or none
        _, R, t, pose_mask = cv2.recoverPose(E, points_prev, points_cur, K, mask=mask.copy())
    except cv2.error:
        return None
    inliers = np.flatnonzero(pose_mask.reshape(-1) > 0)
    T_cur_prev = np.eye(4)
    T_cur_prev[:3, :3] = R
    T_cur_prev[:3, 3] = t.reshape(3) / max(float(np.linalg.norm(t)), 1e-12)
    T_prev_cam = invert_transform(T_cur_prev)
    if not np.all(np.isfinite(T_prev_cam)):
        return None
    return MotionEstimate(T_prev_cam, inliers.astype(np.int64))


def step_covariance(num_inliers: int, config: VOConfig) -> np.ndarray:
    """6×6 diagonal covariance (x, y, z m², rot_x, rot_y, rot_z rad²) of an estimated step.

    A heuristic, not a propagated estimate: variances scale with reference_inliers / inliers, so they
    grow as inliers drop.
    """
    scale = config.reference_inliers / max(num_inliers, 1)
    return np.diag(_reference_variances(config) * scale)


def lost_step_covariance(T_guess: np.ndarray, config: VOConfig) -> np.ndarray:
    """6×6 diagonal covariance of a LOST step, whose motion is a guess (the last good step, or standing still):
    its sigmas are the guess's own length and angle on top of those of a step with a single inlier, times
    lost_covariance_scale. A bounded term that the pose then carries, as a dead-reckoning gap should."""
    guess = np.array([float(np.linalg.norm(T_guess[:3, 3]))] * 3
                     + [float(np.linalg.norm(rotation_vector(T_guess[:3, :3])))] * 3)
    variances = guess**2 + _reference_variances(config) * config.reference_inliers
    return np.diag(variances * config.lost_covariance_scale)


def _reference_variances(config: VOConfig) -> np.ndarray:
    return np.array([config.sigma_translation_m**2] * 3 + [np.deg2rad(config.sigma_rotation_deg) ** 2] * 3)
