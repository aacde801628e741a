"""A camera mounted 1.2 m up and pitched 10° on a level robot whose base_link -> camera another process publishes
(as robot_state_publisher): vo_node takes the mounting from TF and its odom -> base_link is the base's motion,
level, not the camera's. The same mounting given as parameters, with planar: true, gives an exactly level odom."""

import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from kitti_replay import NODE, TopicCollector, play_and_wait, start_vo_node, stop, synthetic_bag
from nav_msgs.msg import Odometry

from yolopoint_ros.data.poses import read_poses, write_poses
from yolopoint_ros.geometry import invert_transform, rotation_from_rpy
from yolopoint_ros.ros.conversions import pose_to_matrix
from yolopoint_ros.ros.frames import R_BODY_OPTICAL, mount_transform

FRAMES = 16
PITCH_RAD = np.deg2rad(10.0)
MOUNT = mount_transform((0.0, 0.0, 1.2), (0.0, PITCH_RAD, 0.0))

# Publishes MOUNT as base_link -> camera_gray_left on /tf_static (latched), then spins until killed.
PUBLISHER = textwrap.dedent(f"""
    import rclpy
    from geometry_msgs.msg import TransformStamped
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
    from tf2_msgs.msg import TFMessage
    from yolopoint_ros.ros.conversions import transform_from_matrix
    from yolopoint_ros.ros.frames import mount_transform
    rclpy.init()
    node = rclpy.create_node("robot_state_publisher")
    qos = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.RELIABLE, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    mount = mount_transform((0.0, 0.0, 1.2), (0.0, {float(PITCH_RAD)!r}, 0.0))
    edge = TransformStamped(child_frame_id="camera_gray_left", transform=transform_from_matrix(mount))
    edge.header.frame_id = "base_link"
    node.create_publisher(TFMessage, "/tf_static", qos).publish(TFMessage(transforms=[edge]))
    rclpy.spin(node)
""")


@pytest.fixture(scope="module")
def mounted_run(tmp_path_factory):
    """The base's ground truth in odom, and per run (mounting from TF; from the parameters with planar: true) the
    node's odometry poses and log."""
    folder = tmp_path_factory.mktemp("mounting")
    level_sequence, _ = synthetic_bag(folder / "level", FRAMES, 5)
    level = read_poses(level_sequence.parent.parent / "poses" / "00.txt")
    # The same camera centres, pitched down 10° about the camera's own x axis (the mount's pitch in optical axes).
    pitch = np.eye(4)
    pitch[:3, :3] = R_BODY_OPTICAL.T @ rotation_from_rpy(0.0, PITCH_RAD, 0.0) @ R_BODY_OPTICAL
    cameras = level @ pitch
    write_poses(folder / "pitched.txt", cameras)
    _, bag = synthetic_bag(folder / "pitched", FRAMES, 5, "--trajectory", str(folder / "pitched.txt"))
    bases = cameras @ invert_transform(MOUNT)
    truth = invert_transform(bases[0]) @ bases  # odom = the base at the first frame

    publisher = subprocess.Popen([sys.executable, "-c", PUBLISHER])
    collector = TopicCollector("mounting_test_client")
    collector.collect(f"{NODE}/odometry", Odometry)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and collector.node.count_publishers("/tf_static") == 0:
        time.sleep(0.1)  # the robot's TF is up before the node, as a launch file starts it
    assert publisher.poll() is None, "the TF publisher failed"
    try:
        runs = {"tf": replay(bag, collector, folder / "tf.log")}
    finally:
        publisher.kill()
        publisher.wait(timeout=10)
    try:
        mount = ("camera_mount_xyz:=[0.0, 0.0, 1.2]", f"camera_mount_rpy:=[0.0, {float(PITCH_RAD)}, 0.0]")
        runs["planar"] = replay(bag, collector, folder / "planar.log", "planar:=true", *mount)
    finally:
        collector.close()
    return truth, runs


def replay(bag, collector: TopicCollector, log_path, *params: str) -> tuple[np.ndarray, str]:
    """The node's odometry poses over the bag, and its log."""
    before = collector.count(f"{NODE}/odometry")
    node = start_vo_node(log_path, *params)
    try:
        play_and_wait(bag, collector, before + FRAMES)
    finally:
        code = stop(node)
    log = log_path.read_text()
    assert code == 0, log[-3000:]
    odometry = collector.messages()[f"{NODE}/odometry"][before:]
    assert len(odometry) == FRAMES, log[-3000:]
    return np.array([pose_to_matrix(o.pose.pose) for o in odometry]), log


def test_the_mounting_comes_from_the_robots_tf_else_from_the_parameters(mounted_run):
    _, runs = mounted_run
    assert "camera mounting base_link -> camera_gray_left from TF" in runs["tf"][1]
    assert "camera mounting base_link -> camera_gray_left from the camera_mount_* parameters: xyz [0.0, 0.0, 1.2]" \
        in runs["planar"][1]


def test_planar_odometry_is_exactly_level_and_follows_the_base(mounted_run):
    truth, runs = mounted_run
    estimate = runs["planar"][0]
    assert np.all(estimate[:, 2, 3] == 0.0) and np.allclose(estimate[:, :3, 2], [0.0, 0.0, 1.0], atol=1e-12)
    distance = np.sum(np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1))
    assert np.linalg.norm(estimate[-1, :2, 3] - truth[-1, :2, 3]) < 0.015 * distance


def test_odom_to_base_link_follows_the_base_and_stays_level(mounted_run):
    truth, runs = mounted_run
    estimate = runs["tf"][0]
    distance = np.sum(np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1))
    error = np.linalg.norm(estimate[:, :3, 3] - truth[:, :3, 3], axis=1)
    assert distance > 10.0
    # measured: 0.45 % of the 15.2 m at the last frame, tilt at most 0.53°, z within 0.035 m (without the box motion
    # check 0.74 %, 0.35°, 0.03 m; the level camera of the same route drifts 0.98 %, 0.39°). Taking the base's motion
    # along the pitched optical axis instead would leave it 1 - cos(10°) = 1.5 % short, sinking by sin(10°) = 17 % of
    # the distance, tilted 10°: the tilt bound is that error's tenth, above the VO's own rotation drift.
    assert error[-1] < 0.015 * distance
    up = estimate[:, :3, 2]  # the base's z axis in odom
    tilt_deg = np.rad2deg(np.arccos(np.clip(up[:, 2], -1.0, 1.0)))
    assert tilt_deg.max() < 1.0
    assert np.abs(estimate[:, 2, 3]).max() < 0.05 * distance
