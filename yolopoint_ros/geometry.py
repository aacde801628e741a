"""Geometry shared by every layer: 4×4 transforms (their inverse, the nearest rigid one), the pose of a 3×4
projection, cross-product matrices, rotation <-> quaternion / rotation vector / roll-pitch-yaw, a motion scaled at
constant velocity, slerp, the adjoint, homography warps."""

from __future__ import annotations

import numpy as np

# Optical axes (x right, y down, z forward: KITTI's camera axes) -> REP-103 body axes (x forward, y left, z up).
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4×4 rigid transform T_a_b, i.e. T_b_a."""
    R = T[:3, :3]
    inverse = np.eye(4)
    inverse[:3, :3] = R.T
    inverse[:3, 3] = -R.T @ T[:3, 3]
    return inverse


def nearest_rigid(T: np.ndarray) -> np.ndarray:
    """T with its rotation replaced by the nearest rotation matrix (SVD): a pose composed of many steps drifts off
    SO(3) by rounding, and a step recovered from such poses carries that drift on (mono's lost frames doubled it)."""
    u, _, vt = np.linalg.svd(T[:3, :3])
    rigid = T.copy()
    rigid[:3, :3] = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    return rigid


def pose_from_projection(P: np.ndarray) -> np.ndarray:
    """The 4×4 pose T_world_cam of a camera whose normalised 3×4 projection [R|t] maps world points into it."""
    T_cam_world = np.eye(4)
    T_cam_world[:3, :] = P
    return invert_transform(T_cam_world)


def skew(v: np.ndarray) -> np.ndarray:
    """The cross-product matrix [v]x (…×3×3) of each 3-vector of v (…×3): [v]x w = v × w."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a 3×3 rotation (Shepperd's method: stable near 180°)."""
    R = np.asarray(R, dtype=float)
    trace = np.trace(R)
    i = int(np.argmax([R[0, 0], R[1, 1], R[2, 2], trace]))
    if i == 3:
        w = np.sqrt(1.0 + trace) / 2.0
        q = np.array([(R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w), w])
    else:
        j, k = (i + 1) % 3, (i + 2) % 3
        s = np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k]) * 2.0
        q = np.zeros(4)
        q[i] = s / 4.0
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
        q[3] = (R[k, j] - R[j, k]) / s
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rotation_from_quaternion(q_xyzw) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> 3×3 rotation (the quaternion is normalised first)."""
    x, y, z, w = np.asarray(q_xyzw, dtype=float) / np.linalg.norm(q_xyzw)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def transform_from_quaternion(translation, q_xyzw) -> np.ndarray:
    """Translation (3) and unit quaternion (x, y, z, w) -> 4×4 rigid transform."""
    T = np.eye(4)
    T[:3, :3] = rotation_from_quaternion(q_xyzw)
    T[:3, 3] = translation
    return T


def slerp(q0, q1, fraction: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (x, y, z, w) along the shorter arc; fraction 0 -> q0."""
    q0, q1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    dot = float(np.dot(q0, q1))
    if dot < 0.0:  # q and -q are the same rotation: take the short way round
        q1, dot = -q1, -dot
    if dot > 1.0 - 1e-12:  # (nearly) the same rotation: sin(angle) -> 0, the linear blend is exact to rounding
        q = q0 + fraction * (q1 - q0)
    else:
        angle = np.arccos(dot)
        q = (np.sin((1.0 - fraction) * angle) * q0 + np.sin(fraction * angle) * q1) / np.sin(angle)
    return q / np.linalg.norm(q)


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """3×3 rotation -> axis · angle (rad), from the quaternion: exact for small angles too (cv2.Rodrigues returns
    zero below about 1e-5 rad)."""
    q = quaternion_xyzw(R)
    sin_half = float(np.linalg.norm(q[:3]))
    angle = 2.0 * np.arctan2(sin_half, q[3])
    # angle / sin(angle / 2) -> 2 as the angle -> 0
    return q[:3] * (angle / sin_half if sin_half > 1e-12 else 2.0 / q[3])


def rotation_from_vector(rotation_vector_rad: np.ndarray) -> np.ndarray:
    """Axis · angle (rad) -> 3×3 rotation, through the quaternion (the inverse of rotation_vector)."""
    v = np.asarray(rotation_vector_rad, dtype=float)
    angle = float(np.linalg.norm(v))
    # sin(angle / 2) / angle -> 1 / 2 as the angle -> 0
    return rotation_from_quaternion([*(v * (np.sin(angle / 2.0) / angle if angle > 1e-12 else 0.5)),
                                     np.cos(angle / 2.0)])


def scaled_motion(T: np.ndarray, fraction: float) -> np.ndarray:
    """The motion `fraction` of the rigid motion T at constant velocity: its rotation vector and translation scaled
    (a copy of T for fraction 1)."""
    if fraction == 1.0:
        return T.copy()
    out = np.eye(4)
    out[:3, :3] = rotation_from_vector(rotation_vector(T[:3, :3]) * fraction)
    out[:3, 3] = T[:3, 3] * fraction
    return out


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """3×3 rotation of roll, pitch, yaw (rad) about the fixed x, y, z axes: Rz(yaw) Ry(pitch) Rx(roll), as ROS."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def adjoint(T: np.ndarray) -> np.ndarray:
    """6×6 adjoint of a 4×4 transform T_a_b for (translation, rotation) twists: a perturbation ξ_b of a pose on
    the b side is Ad(T_a_b) ξ_b on the a side, so a covariance moves as Ad Σ Adᵀ."""
    R, t = T[:3, :3], T[:3, 3]
    t_cross = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = Ad[3:, 3:] = R
    Ad[:3, 3:] = t_cross @ R
    return Ad


def warp_points(points_px, H):
    """N×2 (u, v) points (numpy or torch, any leading batch dims matching H's) -> their images under H."""
    def h(r: int, c: int):
        return H[..., r, c][..., None]

    u, v = points_px[..., 0], points_px[..., 1]
    w = h(2, 0) * u + h(2, 1) * v + h(2, 2)
    x = (h(0, 0) * u + h(0, 1) * v + h(0, 2)) / w
    y = (h(1, 0) * u + h(1, 1) * v + h(1, 2)) / w
    if isinstance(points_px, np.ndarray):
        return np.stack((x, y), axis=-1)
    import torch  # only torch callers get here; the ROS and data layers do not need torch for geometry

    return torch.stack((x, y), dim=-1)
