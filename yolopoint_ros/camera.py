"""Pinhole camera (rectified, optionally stereo) built from a KITTI projection matrix or intrinsics, and the
distortion of raw (unrectified) images: keypoints found on them are rectified point by point."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from yolopoint_ros.errors import InputError

# camera_info distortion models (ROS's names) that OpenCV undistorts: the polynomial ones and the fisheye one.
POLYNOMIAL_MODELS = ("plumb_bob", "rational_polynomial")
FISHEYE_MODEL = "equidistant"
# Undistortion iterates to a fixed point; cv2.undistortPoints' default stops after 5 iterations, which leaves up to
# 0.1-0.3 px at the corners of a wide-angle lens (k1 = -0.3), a disparity error of metres at 30 m. This converges.
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-9)
# A rectified pair shares fx, fy, cx and cy; P matrices written with fewer digits may differ in the last ones.
RECTIFIED_INTRINSICS_TOLERANCE_PX = 0.01


@dataclass(frozen=True)
class Distortion:
    """A raw camera as camera_info describes it: intrinsics K and distortion D (of `model`), and the rectifying
    rotation R and rectified intrinsics P (3×3 part of P) that map its pixels into the rectified camera."""

    K: tuple[float, ...]
    D: tuple[float, ...]
    R: tuple[float, ...]
    P: tuple[float, ...]
    model: str = "plumb_bob"

    def __post_init__(self) -> None:
        if self.model not in (*POLYNOMIAL_MODELS, FISHEYE_MODEL):
            raise InputError(f"camera_info distortion_model {self.model!r} is not supported: use "
                             f"{', '.join(POLYNOMIAL_MODELS)} or {FISHEYE_MODEL}, or rectify the images "
                             "(image_proc) and set rectified_images:=true")
        if self.model == FISHEYE_MODEL and len(self.D) != 4:
            raise InputError(f"camera_info D has {len(self.D)} values: the {FISHEYE_MODEL} model takes 4")
        values = np.array(self.K + self.D + self.R + self.P, dtype=float)
        if not np.all(np.isfinite(values)) or self.K[0] <= 0 or self.K[4] <= 0:
            raise InputError(f"camera_info K, D, R of a raw camera hold NaN, inf or a zero focal length "
                             f"(K = {list(self.K)}, D = {list(self.D)}): publish the camera's calibration")

    def rectify(self, points_px: np.ndarray) -> np.ndarray:
        """N×2 raw pixels -> N×2 pixels of the rectified camera (float32, as keypoints)."""
        if len(points_px) == 0:
            return np.zeros((0, 2), np.float32)
        points = np.ascontiguousarray(points_px, np.float64).reshape(-1, 1, 2)
        K, R, P = (np.array(m, float).reshape(3, 3) for m in (self.K, self.R, self.P))
        undistort = cv2.fisheye.undistortPoints if self.model == FISHEYE_MODEL else cv2.undistortPoints
        return undistort(points, K, np.array(self.D, float), R=R, P=P,
                         criteria=UNDISTORT_CRITERIA).reshape(-1, 2).astype(np.float32)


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
    # Raw images: the left and right cameras' distortion (None: the images are rectified).
    distortion: tuple[Distortion | None, Distortion | None] = (None, None)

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

    @property
    def is_rectified(self) -> bool:
        return self.distortion == (None, None)

    def rectify(self, points_px: np.ndarray, side: int) -> np.ndarray:
        """N×2 keypoints of the left (side 0) or right (1) image -> the same points in the rectified camera."""
        distortion = self.distortion[side]
        return points_px if distortion is None else distortion.rectify(points_px)

    @staticmethod
    def from_projections(P_left: np.ndarray, P_right: np.ndarray | None, width: int, height: int) -> Camera:
        """From 3×4 rectified projections (calib.txt, CameraInfo.p); baseline = (P_left[0,3] - P_right[0,3]) / fx.

        Raises InputError when the right projection's fx, fy, cx or cy differ from the left's: disparities would
        then be offset (by the cx difference) or the rows misaligned, and every depth wrong.
        """
        P_left = np.asarray(P_left, dtype=float).reshape(3, 4)
        fx = P_left[0, 0]
        baseline = 0.0
        if P_right is not None:
            P_right = np.asarray(P_right, dtype=float).reshape(3, 4)
            left_intrinsics, right_intrinsics = P_left[[0, 1, 0, 1], [0, 1, 2, 2]], P_right[[0, 1, 0, 1], [0, 1, 2, 2]]
            if not np.allclose(left_intrinsics, right_intrinsics, rtol=0.0, atol=RECTIFIED_INTRINSICS_TOLERANCE_PX):
                raise InputError(f"the right projection's fx, fy, cx, cy = {right_intrinsics.tolist()} differ from the "
                                 f"left's {left_intrinsics.tolist()}: the pair is not rectified to one image plane; "
                                 "rectify it with zero disparity at infinity (cv2.stereoRectify with "
                                 "CALIB_ZERO_DISPARITY, as ROS's camera_calibration does) and give both P matrices")
            if fx != 0:
                baseline = (P_left[0, 3] - P_right[0, 3]) / fx
        return Camera(fx, P_left[1, 1], P_left[0, 2], P_left[1, 2], int(width), int(height), float(baseline))

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """N×3 points in the camera frame (z forward) -> N×2 pixels (u, v)."""
        z = points_cam[:, 2:3]
        return np.hstack([self.fx * points_cam[:, 0:1] / z + self.cx, self.fy * points_cam[:, 1:2] / z + self.cy])
