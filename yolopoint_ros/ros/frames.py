"""vo_node's frames (REP-103, REP-105): the camera's optical axes, its mounting on the base, and the camera's
motion expressed as the base's.

The VO engine tracks the camera in its optical axes (x right, y down, z forward; KITTI's camera axes). The node
publishes `odom → base_frame` (x forward, y left, z up) with the mounting T_base_cam = `base_frame → camera`:
odom is the base's pose at the first frame, and T_odom_base = T_base_cam · T_world_cam · T_base_cam⁻¹.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from yolopoint_ros.geometry import adjoint, invert_transform, rotation_from_rpy

# Optical axes (x right, y down, z forward) -> REP-103 body axes (x forward, y left, z up).
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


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
