"""vo_node's frames: the camera mounting, the camera's motion as the base's (lever arm included), covariances."""

import cv2
import numpy as np
import pytest

from yolopoint_ros.geometry import invert_transform, rotation_from_rpy, rotation_vector
from yolopoint_ros.ros.frames import PLANAR_VARIANCE, BaseOdometry, base_covariance, base_motion, mount_transform


def transform(rvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, float))[0]
    T[:3, 3] = t
    return T


def test_rotation_from_rpy_is_yaw_about_z_after_pitch_after_roll():
    R = rotation_from_rpy(0.1, 0.2, 0.3)
    expected = (cv2.Rodrigues(np.array([0, 0, 0.3]))[0] @ cv2.Rodrigues(np.array([0, 0.2, 0]))[0]
                @ cv2.Rodrigues(np.array([0.1, 0, 0]))[0])
    np.testing.assert_allclose(R, expected, atol=1e-12)


def test_default_mount_looks_along_base_x_with_image_x_to_the_right():
    T_base_cam = mount_transform((0, 0, 0), (0, 0, 0))
    np.testing.assert_allclose(T_base_cam[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-12)  # optical z = forward
    np.testing.assert_allclose(T_base_cam[:3, :3] @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # image x = right
    np.testing.assert_allclose(T_base_cam[:3, :3] @ [0, 1, 0], [0, 0, -1], atol=1e-12)  # image y = down


def test_pitched_camera_looks_down():
    T_base_cam = mount_transform((0.5, 0, 1.2), (0, np.deg2rad(10), 0))
    forward = T_base_cam[:3, :3] @ [0, 0, 1]
    assert forward[2] == pytest.approx(-np.sin(np.deg2rad(10))) and forward[0] == pytest.approx(np.cos(np.deg2rad(10)))


def test_base_motion_recovers_the_base_trajectory_from_a_mounted_cameras():
    """A base drives a curve; a camera 1.2 m up, 0.8 m forward and pitched 10° sees its own motion (the
    first camera pose is its world). base_motion gives back the base's poses, the lever arm included."""
    T_base_cam = mount_transform((0.8, 0.1, 1.2), (0.0, np.deg2rad(10), 0.05))
    for k in range(1, 6):
        T_odom_base = transform([0, 0, 0.1 * k], [1.5 * k, 0.2 * k**2, 0.0])
        T_world_cam = invert_transform(T_base_cam) @ T_odom_base @ T_base_cam
        np.testing.assert_allclose(base_motion(T_world_cam, T_base_cam), T_odom_base, atol=1e-12)
    # Without the lever arm the same camera motion would put the base elsewhere when the robot turns.
    assert not np.allclose(base_motion(T_world_cam, mount_transform((0, 0, 0), (0.0, np.deg2rad(10), 0.05))),
                           T_odom_base, atol=1e-3)


def test_base_covariance_is_the_first_order_image_of_a_camera_perturbation():
    """A small perturbation ξ of the camera step (right side, camera axes) moves the base step by Ad ξ, so the
    covariance moves by Ad Σ Adᵀ: checked against finite differences for each of the six directions."""
    T_base_cam = mount_transform((0.8, 0.1, 1.2), (0.0, np.deg2rad(10), 0.05))
    T_step = transform([0.01, 0.02, 0.03], [0.1, -0.05, 1.0])
    eps = 1e-6
    jacobian = np.zeros((6, 6))
    for i in range(6):
        xi = np.zeros(6)
        xi[i] = eps
        moved = base_motion(T_step @ transform(xi[3:], xi[:3]), T_base_cam)
        delta = invert_transform(base_motion(T_step, T_base_cam)) @ moved
        jacobian[:, i] = np.concatenate([delta[:3, 3], rotation_vector(delta[:3, :3])]) / eps
    covariance = np.diag([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(base_covariance(covariance, T_base_cam), jacobian @ covariance @ jacobian.T,
                               rtol=1e-4, atol=1e-6)


def test_propagated_covariance_turns_heading_error_into_sideways_position_error_with_distance():
    """Driving straight 1 m per step with a yaw sigma per step: the lateral (y) variance grows faster than linearly
    with distance, as a heading error times the distance travelled; summing step covariances would keep it flat."""
    odometry = BaseOdometry(mount_transform((0, 0, 0), (0, 0, 0)))
    step_cam = transform([0, 0, 0], [0, 0, 1.0])  # camera z forward = base x forward
    yaw_sigma = 0.01
    covariance_cam = np.diag([1e-8, 1e-8, 1e-8, 1e-8, yaw_sigma**2, 1e-8])  # camera -y axis = base yaw
    lateral = []
    for _ in range(20):
        odometry.step(step_cam, covariance_cam)
        lateral.append(odometry.covariance_odom[1, 1])
    np.testing.assert_allclose(odometry.T_odom_base[:3, 3], [20.0, 0, 0], atol=1e-12)
    # sum_k (k·σ)² over k = 1..19: the heading errors of the earlier steps, carried over the later metres
    expected = yaw_sigma**2 * sum(k**2 for k in range(20))
    assert lateral[-1] == pytest.approx(expected, rel=1e-3)
    assert lateral[-1] / lateral[9] > 6  # cubic, not linear, growth
    assert odometry.covariance_odom[5, 5] == pytest.approx(20 * yaw_sigma**2, rel=1e-6)


def test_reset_puts_the_base_at_a_pose_and_a_gap_adds_its_uncertainty():
    odometry = BaseOdometry(mount_transform((0, 0, 0), (0, 0, 0)))
    pose = transform([0, 0, np.pi / 2], [3.0, 4.0, 0.0])
    odometry.reset(pose, np.diag([0.5, 0.1, 0.0, 0.0, 0.0, 0.01]))
    np.testing.assert_allclose(odometry.covariance_odom, np.diag([0.5, 0.1, 0.0, 0.0, 0.0, 0.01]), atol=1e-12)
    odometry.step(transform([0, 0, 0], [0, 0, 1.0]), np.zeros((6, 6)))
    np.testing.assert_allclose(odometry.T_odom_base[:3, 3], [3.0, 5.0, 0.0], atol=1e-12)  # forward = +y after 90°
    before = odometry.covariance_odom.copy()
    odometry.add_uncertainty(np.diag([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))  # 1 m² along the camera's z = base x
    np.testing.assert_allclose(odometry.T_odom_base[:3, 3], [3.0, 5.0, 0.0], atol=1e-12)  # the pose stays
    assert odometry.covariance_odom[1, 1] == pytest.approx(before[1, 1] + 1.0)  # base x points along odom y


def test_planar_odometry_keeps_x_y_yaw_of_a_pitched_bumpy_camera():
    T_base_cam = mount_transform((0.5, 0, 1.2), (0, np.deg2rad(10), 0))
    odometry = BaseOdometry(T_base_cam, planar=True)
    rng = np.random.default_rng(0)
    for k in range(30):
        bump = transform(rng.normal(0, 0.01, 3), [0.0, 0.0, 0.0])
        T_step_base = transform([0, 0, 0.02], [1.0, 0, 0.05 * (-1) ** k]) @ bump
        odometry.step(invert_transform(T_base_cam) @ T_step_base @ T_base_cam, np.eye(6) * 1e-4)
    T = odometry.T_odom_base
    assert T[2, 3] == 0.0 and np.allclose(T[2, :3], [0, 0, 1]) and np.allclose(T[:3, 2], [0, 0, 1])
    assert T[0, 3] > 20 and abs(np.arctan2(T[1, 0], T[0, 0])) > 0.3  # it drove and turned
    covariance = odometry.covariance_odom
    np.testing.assert_allclose(np.diag(covariance)[[2, 3, 4]], PLANAR_VARIANCE)
    assert np.all(covariance[[2, 3, 4]][:, [0, 1, 5]] == 0)
