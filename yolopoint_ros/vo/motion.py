"""Motion estimation: PnP RANSAC on 3D points (stereo's, or the mono map's), and the step covariance."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from yolopoint_ros.camera import Camera
from yolopoint_ros.geometry import invert_transform, rotation_vector
from yolopoint_ros.vo.config import VOConfig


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


def estimate_pnp(points_prev: np.ndarray, keypoints_cur_px: np.ndarray, camera: Camera, config: VOConfig,
                 initial_T_prev_cam: np.ndarray | None = None, regrow_consensus: bool = False,
                 ) -> MotionEstimate | None:
    """Metric step from 3D points of the previous frame (N×3, previous camera frame) seen at pixels of
    the current frame (N×2), by cv2.solvePnPRansac then, optionally, cv2.solvePnPRefineLM on the inliers.
    With initial_T_prev_cam, no RANSAC: that step is refined (always) on the correspondences it reprojects within
    the threshold.
    regrow_consensus (stereo): RANSAC with the AP3P 4-point solver and its consensus regrown (_regrow_consensus);
    otherwise the EPnP-kernel RANSAC (SOLVEPNP_ITERATIVE), which the mono map keeps until it is measured there.

    Returns None when RANSAC fails or the result is not finite.
    """
    if len(points_prev) < 6:
        return None
    object_points = np.ascontiguousarray(points_prev, np.float64)
    image_points = np.ascontiguousarray(keypoints_cur_px, np.float64)
    K = camera.K
    if initial_T_prev_cam is None:
        try:
            ok, rvec, tvec, inliers = cv2.solvePnPRansac(
                object_points, image_points, K, None, iterationsCount=config.pnp_iterations,
                reprojectionError=config.pnp_reprojection_px, confidence=config.pnp_confidence,
                flags=cv2.SOLVEPNP_AP3P if regrow_consensus else cv2.SOLVEPNP_ITERATIVE)
        except cv2.error:
            return None
        if not ok or inliers is None or len(inliers) < 6:
            return None
        inliers = inliers.reshape(-1)
        if regrow_consensus:
            rvec, tvec, inliers = _regrow_consensus(object_points, image_points, K, rvec, tvec, inliers,
                                                    config.pnp_reprojection_px)
    else:
        T_cam_prev = invert_transform(initial_T_prev_cam)
        rvec, tvec = cv2.Rodrigues(T_cam_prev[:3, :3])[0], T_cam_prev[:3, 3:4].copy()
        inliers = _inliers(object_points, image_points, K, rvec, tvec, config.pnp_reprojection_px)
        if len(inliers) < 6:
            return None
    if config.pnp_refine or initial_T_prev_cam is not None:
        rvec, tvec = cv2.solvePnPRefineLM(object_points[inliers], image_points[inliers], K, None, rvec, tvec)
        # The refined pose defines the inliers that are reported and used downstream.
        inliers = _inliers(object_points, image_points, K, rvec, tvec, config.pnp_reprojection_px)
    T_prev_cam = invert_transform(transform_from_rvec(rvec, tvec))
    if not np.all(np.isfinite(T_prev_cam)):
        return None
    return MotionEstimate(T_prev_cam, inliers.astype(np.int64))


# A RANSAC pose is fitted to 4 noisy points, so at a threshold near the keypoints' own error (1 px against ~0.7 px)
# its consensus misses many true inliers, and LM on that consensus keeps the sample's bias. LM on the inliers, then
# the inliers again at 3, 2 and 1 × the threshold, regrows it (LO-RANSAC's local optimisation): half of the
# per-step error at less than half the CPU of the EPnP-kernel RANSAC (bench/README.md, "PnP RANSAC's minimal solver").
CONSENSUS_SCALES = (3.0, 2.0, 1.0)


def _regrow_consensus(object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray, rvec: np.ndarray,
                      tvec: np.ndarray, inliers: np.ndarray, threshold_px: float,
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rvec, tvec, inliers at threshold_px) after LM on the consensus and its re-selection at each of
    CONSENSUS_SCALES × threshold_px in turn; a step that would leave fewer than 6 inliers is not taken."""
    for scale in CONSENSUS_SCALES:
        refined = cv2.solvePnPRefineLM(object_points[inliers], image_points[inliers], K, None, rvec, tvec)
        regrown = _inliers(object_points, image_points, K, *refined, scale * threshold_px)
        if len(regrown) < 6:
            break
        (rvec, tvec), inliers = refined, regrown
    return rvec, tvec, inliers


def _inliers(object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray, rvec: np.ndarray,
             tvec: np.ndarray, threshold_px: float) -> np.ndarray:
    """Indices of the points in front of the camera (rvec, tvec) that reproject within threshold_px."""
    projected = cv2.projectPoints(object_points, rvec, tvec, K, None)[0].reshape(-1, 2)
    in_front = (object_points @ cv2.Rodrigues(rvec)[0][2] + tvec[2, 0]) > 0
    errors = np.linalg.norm(projected - image_points, axis=1)
    return np.flatnonzero((errors <= threshold_px) & in_front)


def step_covariance(num_inliers: int, config: VOConfig) -> np.ndarray:
    """6×6 diagonal covariance (x, y, z m², rot_x, rot_y, rot_z rad²) of an estimated step.

    A heuristic, not a propagated estimate: variances scale with reference_inliers / inliers, so they
    grow as inliers drop.
    """
    scale = config.reference_inliers / max(num_inliers, 1)
    return np.diag(_reference_variances(config) * scale)


def unknown_scale_covariance(T_step: np.ndarray) -> np.ndarray:
    """6×6 covariance a mono step adds because its metric scale is unknown: the translation is uncertain by its
    own length along every axis (sigma = |t|), the rotation is not affected."""
    variance = float(np.dot(T_step[:3, 3], T_step[:3, 3]))
    return np.diag([variance] * 3 + [0.0] * 3)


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
