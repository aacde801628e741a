"""Pinhole camera (rectified, optionally stereo) built from a KITTI projection matrix or intrinsics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from yolopoint_ros.errors import InputError


@dataclass(frozen=True)
class Camera:
    """Rectified pinhole camera. baseline_m > 0 for a stereo rig (right camera at +baseline along x)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    baseline_m: float = 0.0

    def __post_init__(self) -> None:
        values = np.array([self.fx, self.fy, self.cx, self.cy, self.baseline_m], dtype=float)
        if not np.all(np.isfinite(values)) or self.fx <= 0 or self.fy <= 0:
            raise InputError(
                f"camera intrinsics fx={self.fx} fy={self.fy} cx={self.cx} cy={self.cy} are not usable: "
                "fx and fy must be finite and positive (check camera_info K/P or calib.txt)"
            )
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"camera size {self.width}x{self.height} must be positive")

    @property
    def K(self) -> np.ndarray:  # noqa: N802  (the conventional name)
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def is_stereo(self) -> bool:
        return self.baseline_m > 0.0

    @staticmethod
    def from_projections(P_left: np.ndarray, P_right: np.ndarray | None, width: int, height: int) -> Camera:
        """From 3×4 rectified projections (calib.txt, CameraInfo.p); baseline = (P_left[0,3] - P_right[0,3]) / fx."""
        P_left = np.asarray(P_left, dtype=float).reshape(3, 4)
        fx = P_left[0, 0]
        baseline = 0.0
        if P_right is not None:
            P_right = np.asarray(P_right, dtype=float).reshape(3, 4)
            if fx != 0:
                baseline = (P_left[0, 3] - P_right[0, 3]) / fx
        return Camera(fx, P_left[1, 1], P_left[0, 2], P_left[1, 2], int(width), int(height), float(baseline))

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """N×3 points in the camera frame (z forward) -> N×2 pixels (u, v)."""
        z = points_cam[:, 2:3]
        return np.hstack([self.fx * points_cam[:, 0:1] / z + self.cx, self.fy * points_cam[:, 1:2] / z + self.cy])
