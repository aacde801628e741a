"""vo_node's frames (REP-103, REP-105): the camera's optical axes, its mounting on the base, and the camera's
motion expressed as the base's.

The VO engine tracks the camera in its optical axes (x right, y down, z forward; KITTI's camera axes). The node
publishes `odom → base_frame` (x forward, y left, z up) with the mounting T_base_cam = `base_frame → camera`:
odom is the base's pose at the first frame, and T_odom_base = T_base_cam · T_world_cam · T_base_cam⁻¹.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from yolopoint_ros.geometry import R_BODY_OPTICAL, adjoint, invert_transform, rotation_from_rpy


def mount_transform(xyz: Sequence[float], rpy: Sequence[float]) -> np.ndarray:
    """T_base_cam of a camera at `xyz` (m, base axes) whose body axes (x forward) are turned by roll, pitch, yaw
    (rad) from the base's; the optical rotation is added, so zeros give the camera looking along base +x."""
    T = np.eye(4)
    T[:3, :3] = rotation_from_rpy(*rpy) @ R_BODY_OPTICAL
    T[:3, 3] = xyz
    return T


def base_motion(T_cam: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """A motion of the camera (4×4, between two camera poses) -> the same motion of the base it is mounted on."""
    return T_base_cam @ T_cam @ invert_transform(T_base_cam)


def camera_pose(T_odom_base: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """The inverse of base_motion: the camera's pose in its own first pose's axes (KITTI's camera-0 world)."""
    return invert_transform(T_base_cam) @ T_odom_base @ T_base_cam


def base_covariance(covariance_cam: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """A step's 6×6 (translation, rotation) covariance in camera axes -> in base axes, lever arm included."""
    Ad = adjoint(T_base_cam)
    return Ad @ covariance_cam @ Ad.T


def rotate_covariance(covariance: np.ndarray, R: np.ndarray) -> np.ndarray:
    """A 6×6 (translation, rotation) covariance expressed in frame b -> frame a, with R = R_a_b."""
    block = np.zeros((6, 6))
    block[:3, :3] = R
    block[3:, 3:] = R
    return block @ covariance @ block.T


def planar_motion(T: np.ndarray) -> np.ndarray:
    """The x, y, yaw part of a 4×4 motion in base axes (z up): z, roll and pitch set to zero."""
    yaw = np.arctan2(T[1, 0], T[0, 0])
    planar = np.eye(4)
    planar[:3, :3] = rotation_from_rpy(0.0, 0.0, yaw)
    planar[:2, 3] = T[:2, 3]
    return planar


def planar_covariance(covariance: np.ndarray) -> np.ndarray:
    """A 6×6 covariance restricted to x, y, yaw: z, roll and pitch get PLANAR_VARIANCE and no correlation."""
    kept = np.zeros((6, 6))
    index = np.ix_(_PLANAR_AXES, _PLANAR_AXES)
    kept[index] = covariance[index]
    kept[_FIXED_AXES, _FIXED_AXES] = PLANAR_VARIANCE
    return kept


_PLANAR_AXES, _FIXED_AXES = [0, 1, 5], [2, 3, 4]
PLANAR_VARIANCE = 1e-9  # z, roll and pitch of a planar pose: known (zero), but not singular for a filter


class BaseOdometry:
    """The base's pose in odom, integrated from the camera's steps through the mounting, and its covariance.

    The covariance is propagated, not summed: with right perturbations in base axes,
    Σ_k = Ad(S_k⁻¹) Σ_k-1 Ad(S_k⁻¹)ᵀ + Σ_step, so a heading error grows into position error with distance. It is
    published in odom axes (nav_msgs/Odometry's pose covariance). `planar` keeps x, y and yaw only (ground
    robots, as rtabmap's Force3DoF).
    """

    def __init__(self, T_base_cam: np.ndarray, planar: bool = False):
        self.T_base_cam = T_base_cam
        self.planar = planar
        self.reset()

    def reset(self, T_odom_base: np.ndarray | None = None, covariance_odom: np.ndarray | None = None) -> None:
        """Put the base at a pose (default: the origin, exactly known)."""
        T = np.eye(4) if T_odom_base is None else np.asarray(T_odom_base, float)
        covariance = np.zeros((6, 6)) if covariance_odom is None else np.asarray(covariance_odom, float)
        if self.planar:
            T, covariance = planar_motion(T), planar_covariance(covariance)
        self.T_odom_base = T
        self._covariance_base = rotate_covariance(covariance, T[:3, :3].T)

    def step(self, T_prev_cam: np.ndarray, covariance_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply one camera step (and its covariance, camera axes); returns the base's step and its covariance."""
        T_step = base_motion(T_prev_cam, self.T_base_cam)
        step_cov = base_covariance(covariance_cam, self.T_base_cam)
        if self.planar:
            T_step, step_cov = planar_motion(T_step), planar_covariance(step_cov)
        Ad = adjoint(invert_transform(T_step))
        self._covariance_base = Ad @ self._covariance_base @ Ad.T + step_cov
        if self.planar:
            self._covariance_base = planar_covariance(self._covariance_base)
        self.T_odom_base = self.T_odom_base @ T_step
        return T_step, step_cov

    def add_uncertainty(self, covariance_cam: np.ndarray) -> None:
        """A gap of unknown motion (camera axes): the pose stays, its covariance grows by it."""
        self._covariance_base = self._covariance_base + base_covariance(covariance_cam, self.T_base_cam)
        if self.planar:
            self._covariance_base = planar_covariance(self._covariance_base)

    @property
    def covariance_odom(self) -> np.ndarray:
        return rotate_covariance(self._covariance_base, self.T_odom_base[:3, :3])
