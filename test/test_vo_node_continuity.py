"""vo_node's odom is continuous (REP-105) through tracking loss, a camera_info change and pause/resume; ~/set_pose
and ~/reset are taken without waiting for a frame; SIGINT during a frame exits cleanly. Real processes over DDS."""

import time

import numpy as np
import pytest
import test_vo_node
from geometry_msgs.msg import PoseWithCovarianceStamped
from std_srvs.srv import Trigger
from test_vo_node import (
    STEP_M,
    TIMEOUT_S,
    Stamps,
    VoNodeProcess,
    camera_info,
    render,
    reset,
    stamp_header,
    wait_for,
)

from yolopoint_ros.geometry import rotation_vector, transform_from_quaternion
from yolopoint_ros.ros.conversions import numpy_to_image, pose_from_matrix

ros_client = test_vo_node.client  # the module-scoped rclpy client node fixture, under its own name here


@pytest.fixture(scope="module")
def node(ros_client, tmp_path_factory):
    process = VoNodeProcess(ros_client, "cont", tmp_path_factory.mktemp("continuity") / "cont.log", [])
    process.stamps = Stamps()
    process.wait_until_connected(("image", "camera_info", "right/image", "right/camera_info"))
    yield process
    assert process.stop() == 0, process.log_text()[-3000:]


def call(client, node: VoNodeProcess, service_name: str) -> Trigger.Response:
    service = client.create_client(Trigger, node.topic(service_name))
    assert service.wait_for_service(timeout_sec=TIMEOUT_S)
    future = service.call_async(Trigger.Request())
    wait_for(future.done, what=f"~/{service_name} to answer")
    client.destroy_client(service)
    return future.result()


def send_black_and_wait(node: VoNodeProcess, stamp: int):
    left, right = stamp_header(stamp, "cam_left"), stamp_header(stamp, "cam_right")
    node.publishers["camera_info"].publish(camera_info(left, right=False))
    node.publishers["right/camera_info"].publish(camera_info(right, right=True))
    black = np.zeros_like(render(0.0, 0.0))
    node.publishers["image"].publish(numpy_to_image(black, left, "mono8"))
    node.publishers["right/image"].publish(numpy_to_image(black, right, "mono8"))
    wait_for(lambda: node.outputs_for("odometry", stamp), what=f"odometry of black frame {stamp}")
    return node.outputs_for("odometry", stamp)[0]


def x_and_variance(odometry) -> tuple[float, float]:
    return odometry.pose.pose.position.x, np.asarray(odometry.pose.covariance).reshape(6, 6)[0, 0]


def test_a_black_burst_keeps_odom_continuous_and_its_covariance_bounded(ros_client, node):
    assert reset(ros_client, node).success
    before = [node.send_and_wait(node.stamps(), STEP_M * i) for i in range(5)]
    burst = [send_black_and_wait(node, node.stamps()) for _ in range(3)]
    after = [node.send_and_wait(node.stamps(), STEP_M * (8 + i)) for i in range(6)]
    x, variance = np.array([x_and_variance(o) for o in before + burst + after]).T
    # No jump to the origin: the LOST frames carry the constant-velocity guess (the car does go on at 0.4 m).
    assert np.all(np.diff(x) > 0.5 * STEP_M) and x[-1] == pytest.approx(STEP_M * 13, rel=0.1)
    assert np.all(np.isfinite(variance)) and np.all(np.diff(variance) > 0)
    # The burst adds a bounded amount (a LOST step's sigma is its own length, 0.4 m: not hundreds of m²) ...
    jump = variance[len(before) + len(burst) + 1] - variance[len(before) - 1]
    assert 3 * STEP_M**2 < jump < 10.0
    # ... and afterwards the variance follows the distance at the rate it had before.
    rate_before, rate_after = np.diff(variance[1:len(before)]).mean(), np.diff(variance[-3:]).mean()
    assert rate_after < 20 * rate_before


def test_a_camera_info_change_restarts_the_engine_but_not_the_odometry(ros_client, node):
    assert reset(ros_client, node).success
    before = [node.send_and_wait(node.stamps(), STEP_M * i) for i in range(4)]
    original = test_vo_node.FX
    test_vo_node.FX = original * 1.001  # a recalibration: the node's camera changes
    try:
        after = [node.send_and_wait(node.stamps(), STEP_M * (4 + i)) for i in range(3)]
    finally:
        test_vo_node.FX = original
    x = [o.pose.pose.position.x for o in before + after]
    assert "camera_info changed: the VO restarts, the odometry goes on from its last pose" in node.log_text()
    # The restart frame stands still at the last pose (its motion unseen), then the steps go on.
    assert x[4] == pytest.approx(x[3], abs=1e-9)
    assert x[6] - x[5] == pytest.approx(STEP_M, rel=0.15)


def test_set_pose_then_pause_and_resume_continue_from_the_given_and_the_last_pose(ros_client, node):
    assert reset(ros_client, node).success
    node.send_and_wait(node.stamps(), 0.0)
    T_given = transform_from_quaternion((10.0, 5.0, 0.0), (0.0, 0.0, np.sin(0.25), np.cos(0.25)))  # yaw 0.5
    set_pose = ros_client.create_publisher(PoseWithCovarianceStamped, node.topic("set_pose"), 10)
    wait_for(lambda: set_pose.get_subscription_count() > 0, what="~/set_pose to be subscribed")
    message = PoseWithCovarianceStamped()
    message.header.frame_id = "odom"
    message.pose.pose = pose_from_matrix(T_given)
    message.pose.covariance = (np.eye(6) * 0.25).reshape(-1).tolist()
    set_pose.publish(message)
    wait_for(lambda: "odometry set to x=10.000 y=5.000" in node.log_text(), what="the set_pose log")
    at_given = node.send_and_wait(node.stamps(), 0.0)
    moved = node.send_and_wait(node.stamps(), STEP_M)
    assert (at_given.pose.pose.position.x, at_given.pose.pose.position.y) == pytest.approx((10.0, 5.0), abs=1e-6)
    assert np.asarray(at_given.pose.covariance).reshape(6, 6)[0, 0] == pytest.approx(0.25, rel=0.01)
    step = np.array([moved.pose.pose.position.x - 10.0, moved.pose.pose.position.y - 5.0])
    assert np.linalg.norm(step) == pytest.approx(STEP_M, rel=0.15)
    assert np.arctan2(step[1], step[0]) == pytest.approx(0.5, abs=0.05)  # forward along the given heading

    assert call(ros_client, node, "pause").success
    paused = [node.stamps() for _ in range(3)]
    for i, stamp in enumerate(paused):
        node.send(stamp, STEP_M * (2 + i))
    time.sleep(1.0)
    assert not any(node.outputs_for("odometry", stamp) for stamp in paused)
    assert call(ros_client, node, "resume").success
    resumed = node.send_and_wait(node.stamps(), STEP_M * 5)
    assert (resumed.pose.pose.position.x, resumed.pose.pose.position.y) == pytest.approx(
        (moved.pose.pose.position.x, moved.pose.pose.position.y), abs=1e-6)  # the last pose, not the origin
    q = resumed.pose.pose.orientation
    yaw = rotation_vector(transform_from_quaternion((0, 0, 0), (q.x, q.y, q.z, q.w))[:3, :3])[2]
    assert yaw == pytest.approx(0.5, abs=0.05)


@pytest.mark.parametrize("delay_s", [0.0, 0.08])
def test_sigint_during_a_frame_exits_0_without_error_lines(ros_client, tmp_path, delay_s):
    process = VoNodeProcess(ros_client, f"sigint{int(delay_s * 100)}", tmp_path / "node.log",
                            ["frontend:=yolopoint", "yolopoint.backend:=eager", "mode:=mono"])
    process.wait_until_connected(("image", "camera_info"))
    stamps = Stamps()
    process.send_and_wait(stamps(), 0.0, stereo=False)
    process.send(stamps(), STEP_M, stereo=False)
    time.sleep(delay_s)
    code = process.stop()  # SIGINT, as Ctrl-C or a launch file
    log = process.log_text()
    assert code == 0, log[-3000:]
    for bad in ("ERROR", "Traceback", "unexpected error", "Exception"):
        assert bad not in log, log[-3000:]
