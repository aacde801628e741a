"""A raw (unrectified, distorted) stereo rig as its camera_info describes it (K, D, R, P from cv2.stereoRectify, the
node's rectified_images:=false path): keypoints projected exactly from known 3D points into both raw images come
out as the right 3D points and the right motion of a known step, stereo and mono."""

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo

from yolopoint_ros.features.base import Features
from yolopoint_ros.geometry import invert_transform, rotation_vector
from yolopoint_ros.ros.conversions import camera_from_info
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.odometry import VisualOdometry
from yolopoint_ros.vo.types import Frame, TrackingState

WIDTH, HEIGHT = 640, 480
# Two wide-angle lenses (about 0.3 px of plumb_bob barrel per 1 px radius at the corners), a 12 cm baseline and a
# slightly rotated right camera: the rectifying rotations R1, R2 are about 0.7 degrees.
K_RAW = (np.array([[480.0, 0.0, 322.0], [0.0, 481.0, 236.0], [0.0, 0.0, 1.0]]),
         np.array([[484.0, 0.0, 317.0], [0.0, 483.0, 243.0], [0.0, 0.0, 1.0]]))
D_RAW = (np.array([-0.28, 0.09, 0.0008, -0.0005, 0.0]), np.array([-0.30, 0.11, -0.0006, 0.0004, 0.0]))
R_RIGHT_LEFT = cv2.Rodrigues(np.array([0.004, -0.012, 0.003]))[0]  # raw left camera -> raw right camera
T_RIGHT_LEFT = np.array([-0.12, 0.002, -0.001])
FRAMES = 4


def step(k: int) -> np.ndarray:
    """T_prev_cam of step k (rectified left camera): 0.8 m forward, a little sideways and down, 1.5 deg of yaw."""
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array([0.002, np.deg2rad(1.5), -0.001 * k]))[0]
    T[:3, 3] = (0.05, -0.02, 0.8)
    return T


def rig() -> tuple[CameraInfo, CameraInfo, list[np.ndarray]]:
    """The left and right camera_info of the rig, and the rectifying rotations R1, R2 (raw -> rectified)."""
    R1, R2, P1, P2, *_ = cv2.stereoRectify(K_RAW[0], D_RAW[0], K_RAW[1], D_RAW[1], (WIDTH, HEIGHT), R_RIGHT_LEFT,
                                           T_RIGHT_LEFT.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=0.0)
    infos = [CameraInfo(width=WIDTH, height=HEIGHT, distortion_model="plumb_bob", d=D.tolist(),
                        k=K.reshape(-1).tolist(), r=R.reshape(-1).tolist(), p=P.reshape(-1).tolist())
             for K, D, R, P in zip(K_RAW, D_RAW, (R1, R2), (P1, P2), strict=True)]
    return infos[0], infos[1], [R1, R2]


class ExactKeypoints:
    """A frontend that finds, in image k of a side (written in its first two pixels), the raw pixels of the world
    points in view, each with its own unit descriptor: what a perfect detector and matcher would give."""

    name = "exact"
    class_names: tuple[str, ...] = ()

    def __init__(self, points_world: np.ndarray, T_world_cams: list[np.ndarray], R_rect_raw: list[np.ndarray]):
        self.points_world, self.T_world_cams, self.R_rect_raw = points_world, T_world_cams, R_rect_raw
        descriptors = np.random.default_rng(3).normal(size=(len(points_world), 64))
        self.descriptors = (descriptors / np.linalg.norm(descriptors, axis=1, keepdims=True)).astype(np.float32)

    def raw_pixels(self, k: int, side: int) -> tuple[np.ndarray, np.ndarray]:
        """(indices of the points in view, their N×2 raw pixels) in image `side` of frame k."""
        T_cam_world = invert_transform(self.T_world_cams[k])
        points_rect = self.points_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
        points_raw = points_rect @ self.R_rect_raw[0]  # rectified left -> raw left camera
        if side == 1:
            points_raw = points_raw @ R_RIGHT_LEFT.T + T_RIGHT_LEFT
        in_front = np.flatnonzero(points_raw[:, 2] > 1.0)
        pixels = cv2.projectPoints(points_raw[in_front], np.zeros(3), np.zeros(3), K_RAW[side], D_RAW[side])[0]
        pixels = pixels.reshape(-1, 2)
        inside = (pixels[:, 0] >= 0) & (pixels[:, 0] < WIDTH) & (pixels[:, 1] >= 0) & (pixels[:, 1] < HEIGHT)
        return in_front[inside], pixels[inside]

    def detect(self, images, boxes=None):
        out = []
        for image in images:
            seen, pixels = self.raw_pixels(int(image[0, 0]), int(image[0, 1]))
            out.append(Features(pixels.astype(np.float32), np.ones(len(seen), np.float32), self.descriptors[seen],
                                np.zeros((0, 6), np.float32)))
        return out


def image(k: int, side: int) -> np.ndarray:
    marked = np.zeros((HEIGHT, WIDTH), np.uint8)
    marked[0, :2] = k, side
    return marked


@pytest.fixture(scope="module")
def world():
    left, right, R_rect_raw = rig()
    T_world_cams = [np.eye(4)]
    for k in range(1, FRAMES):
        T_world_cams.append(T_world_cams[-1] @ step(k))
    rng = np.random.default_rng(5)
    # 3 to 40 m ahead of the first camera, spread over its view.
    depth = rng.uniform(3.0, 40.0, 1500)
    points = np.stack([rng.uniform(-0.7, 0.7, 1500) * depth, rng.uniform(-0.5, 0.5, 1500) * depth, depth], axis=1)
    return left, right, ExactKeypoints(points, T_world_cams, R_rect_raw)


def angle_deg(T: np.ndarray, T_true: np.ndarray) -> float:
    return float(np.rad2deg(np.linalg.norm(rotation_vector(T[:3, :3].T @ T_true[:3, :3]))))


def test_a_raw_stereo_rig_triangulates_exact_keypoints_to_their_points_and_follows_a_known_step(world):
    left, right, frontend = world
    camera = camera_from_info(left, right, rectified=False)
    assert not camera.is_rectified and camera.baseline_m == pytest.approx(0.12, abs=1e-4)
    vo = VisualOdometry(frontend, camera, VOConfig())
    for k in range(FRAMES):
        result = vo.process(Frame(0.1 * k, image(k, 0), image(k, 1), index=k))
        # ~the image's own pixels in ~/keypoints, the rectified camera's 3D points in ~/landmarks
        seen, pixels = frontend.raw_pixels(k, 0)
        np.testing.assert_array_equal(result.features.keypoints_px, pixels.astype(np.float32))
        T_cam_world = invert_transform(frontend.T_world_cams[k])
        truth = frontend.points_world[seen] @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
        has_point = np.isfinite(result.points_cam[:, 0])
        assert has_point.mean() > 0.9  # measured: 0.96-1.0
        # A float32 keypoint is within 3e-5 px of its projection, and depth error grows with depth squared.
        # measured: median 0.06 mm, at most 0.0025 mm per m² of depth (3 mm at 40 m); with cv2.undistortPoints'
        # default 5 iterations, 1.3 mm per m² (0.74 m at 30 m); with the left keypoints rectified twice, metres.
        error_m = np.linalg.norm(result.points_cam[has_point] - truth[has_point], axis=1)
        assert np.median(error_m) < 2e-4 and np.all(error_m < 1e-5 * truth[has_point, 2] ** 2)
        if k == 0:
            continue
        assert result.state is TrackingState.OK
        # measured: 0.2 µm and 5e-7 deg
        np.testing.assert_allclose(result.T_prev_cam[:3, 3], step(k)[:3, 3], atol=1e-3)
        assert angle_deg(result.T_prev_cam, step(k)) < 0.01


def test_a_raw_mono_camera_follows_known_steps_once_initialised(world):
    left, _, frontend = world
    camera = camera_from_info(left, rectified=False)
    vo = VisualOdometry(frontend, camera, VOConfig(mode="mono", scale_source="gt"))
    for k in range(FRAMES):
        length = 0.0 if k == 0 else float(np.linalg.norm(step(k)[:3, 3]))
        result = vo.process(Frame(0.1 * k, image(k, 0), index=k), gt_step_length_m=length)
        if k > 0:  # measured: OK from the first step on, within 0.1 µm and 3e-7 deg
            assert result.state is TrackingState.OK
            np.testing.assert_allclose(result.T_prev_cam[:3, 3], step(k)[:3, 3], atol=1e-3)
            assert angle_deg(result.T_prev_cam, step(k)) < 0.01
