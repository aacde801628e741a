"""vo_node as a real process over real DDS: topic API, odometry on a rendered scene, bad input, reset, params."""

import json
import os
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.data.kitti import KittiWriter
from yolopoint_ros.data.poses import read_poses
from yolopoint_ros.features.base import Features
from yolopoint_ros.ros.conversions import image_to_numpy, numpy_to_image, pointcloud2_to_structured
from yolopoint_ros.ros.debug_image import DYNAMIC_BGR, DYNAMIC_BOX_BGR, STATIC_BGR, TRACK_BGR, draw_debug_image
from yolopoint_ros.ros.parameters import ALL_PARAMS
from yolopoint_ros.ros.stereo_sync import StereoPairer
from yolopoint_ros.ros.vo_node import main
from yolopoint_ros.tools import kitti_to_bag, vo_offline
from yolopoint_ros.tools.demo import CAMERA_TOPICS, NODE_INPUTS
from yolopoint_ros.vo.types import FrameResult, TrackingState

CONFIG = Path(__file__).resolve().parents[1] / "config"
TIMEOUT_S = 20.0

# The rendered scene: a textured wall 12 m ahead and a textured ground 1.5 m below a camera driving forward.
FX, CX, CY, WIDTH, HEIGHT, BASELINE = 300.0, 160.0, 120.0, 320, 240, 0.5
WALL_Z, CAMERA_HEIGHT, TEXTURE_EXTENT = 12.0, 1.5, 16.0
STEP_M = 0.4
TEXTURE = cv2.GaussianBlur(cv2.resize(np.random.default_rng(0).integers(0, 256, (64, 64), dtype=np.uint8),
                                      (1024, 1024), interpolation=cv2.INTER_NEAREST), (3, 3), 0)


def render(camera_x: float, camera_z: float) -> np.ndarray:
    """The scene seen from a camera at (camera_x, 0, camera_z) looking along +z (KITTI camera axes)."""
    u, v = np.meshgrid(np.arange(WIDTH, dtype=float), np.arange(HEIGHT, dtype=float))
    ray_x, ray_y = (u - CX) / FX, (v - CY) / FX
    ground_depth = np.where(ray_y > 1e-6, CAMERA_HEIGHT / np.maximum(ray_y, 1e-6), np.inf)
    on_ground = ground_depth < WALL_Z - camera_z
    depth = np.where(on_ground, ground_depth, WALL_Z - camera_z)
    texture_a = ray_x * depth + camera_x
    texture_b = np.where(on_ground, depth + camera_z, ray_y * depth)
    scale = TEXTURE.shape[0] / (2 * TEXTURE_EXTENT)
    return cv2.remap(TEXTURE, ((texture_a + TEXTURE_EXTENT) * scale).astype(np.float32),
                     ((texture_b + TEXTURE_EXTENT) * scale).astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REFLECT)


def camera_info(header: Header, right: bool) -> CameraInfo:
    P = np.array([[FX, 0, CX, -FX * BASELINE if right else 0.0], [0, FX, CY, 0], [0, 0, 1, 0]])
    return CameraInfo(header=header, width=WIDTH, height=HEIGHT, distortion_model="plumb_bob", d=[0.0] * 5,
                      k=[FX, 0, CX, 0, FX, CY, 0, 0, 1], r=[1.0, 0, 0, 0, 1, 0, 0, 0, 1], p=P.reshape(-1).tolist())


def stamp_header(stamp_ns: int, frame_id: str) -> Header:
    header = Header(frame_id=frame_id)
    header.stamp.sec, header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    return header


def stamp_of(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


class VoNodeProcess:
    """One vo_node subprocess in its own namespace, and the publishers/subscribers talking to it."""

    OUTPUTS = {"keypoints": PointCloud2, "detections": PointCloud2, "odometry": Odometry, "path": PathMsg}

    def __init__(self, client: Node, namespace: str, log_path: Path, params: list[str]):
        self.client, self.ns, self.log_path = client, namespace, log_path
        command = [sys.executable, "-m", "yolopoint_ros.ros.vo_node", "--ros-args", "--params-file",
                   str(CONFIG / "vo.yaml"), "-r", f"__ns:=/{namespace}", "-p", "input_qos:=reliable",
                   "-p", "frontend:=orb", "-p", "num_features:=500", *[arg for p in params for arg in ("-p", p)]]
        env = dict(os.environ, PYTHONUNBUFFERED="1")  # keeps conftest's ROS_DOMAIN_ID / LOCALHOST
        self._log = open(log_path, "w")  # noqa: SIM115 (closed in stop)
        self.process = subprocess.Popen(command, stdout=self._log, stderr=subprocess.STDOUT, env=env)
        reliable = QoSProfile(depth=50)
        # The tests' names for the inputs -> the node's topics (stereo ones as rtabmap names them).
        names = {"image": "image", "camera_info": "camera_info"} if "mode:=mono" in params else {
            "image": "left/image_rect", "camera_info": "left/camera_info", "right/image": "right/image_rect",
            "right/camera_info": "right/camera_info"}
        kinds = {"image": Image, "camera_info": CameraInfo, "right/image": Image, "right/camera_info": CameraInfo}
        self.publishers = {name: client.create_publisher(kinds[name], f"/{namespace}/{topic}", reliable)
                           for name, topic in names.items()}
        self.received: dict[str, list] = defaultdict(list)
        self.lock = threading.Lock()
        for name, kind in self.OUTPUTS.items():
            client.create_subscription(kind, f"/{namespace}/yolopoint_vo/{name}", self._collector(name), reliable)

    def _collector(self, name: str):
        def collect(msg) -> None:
            with self.lock:
                self.received[name].append(msg)
        return collect

    def topic(self, name: str) -> str:
        return f"/{self.ns}/yolopoint_vo/{name}"

    def wait_until_connected(self, topics: tuple[str, ...]) -> None:
        def connected() -> bool:
            inputs = all(self.publishers[t].get_subscription_count() > 0 for t in topics)
            return inputs and self.client.count_publishers(self.topic("odometry")) > 0
        wait_for(connected, what=f"vo_node in /{self.ns} to connect (log: {self.log_text()[-2000:]})")

    def log_text(self) -> str:
        return self.log_path.read_text()

    def outputs_for(self, name: str, stamp_ns: int) -> list:
        with self.lock:
            return [m for m in self.received[name] if stamp_of(m) == stamp_ns]

    def send(self, stamp_ns: int, camera_z: float, stereo: bool = True, encoding: str = "mono8",
             info: bool = True, right: bool = True, right_offset_ns: int = 0, black: bool = False) -> None:
        left_header = stamp_header(stamp_ns, "cam_left")
        right_header = stamp_header(stamp_ns + right_offset_ns, "cam_right")
        if info:
            self.publishers["camera_info"].publish(camera_info(left_header, right=False))
            if stereo:
                self.publishers["right/camera_info"].publish(camera_info(right_header, right=True))
        left = render(0.0, camera_z)
        left_image = numpy_to_image(np.zeros_like(left) if black else left, left_header, "mono8")
        left_image.encoding = encoding  # a wrong label on the same bytes
        self.publishers["image"].publish(left_image)
        if stereo and right:
            self.publishers["right/image"].publish(numpy_to_image(render(BASELINE, camera_z), right_header, "mono8"))

    def send_and_wait(self, stamp_ns: int, camera_z: float, **kwargs) -> Odometry:
        self.send(stamp_ns, camera_z, **kwargs)
        wait_for(lambda: all(self.outputs_for(n, stamp_ns) for n in self.OUTPUTS),
                 what=f"outputs of frame {stamp_ns} from /{self.ns} (log: {self.log_text()[-2000:]})")
        return self.outputs_for("odometry", stamp_ns)[0]

    def stop(self) -> int:
        self.process.send_signal(2)  # SIGINT, as Ctrl-C
        try:
            code = self.process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.process.kill()
            code = self.process.wait()
        self._log.close()
        return code


def wait_for(predicate, what: str, timeout_s: float = TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


class Stamps:
    """Increasing stamps shared by the tests of one node (10 Hz), so each test's frames are new."""

    def __init__(self, start_s: int = 1000):
        self.next_ns = start_s * 1_000_000_000

    def __call__(self) -> int:
        self.next_ns += 100_000_000
        return self.next_ns


@pytest.fixture(scope="module")
def client():
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("vo_node_test_client", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    yield node
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=context)
    thread.join(timeout=5)


@pytest.fixture(scope="module")
def nodes(client, tmp_path_factory):
    """A stereo node and a mono node, started together so their start-up overlaps."""
    folder = tmp_path_factory.mktemp("vo_node")
    stereo = VoNodeProcess(client, "stereo", folder / "stereo.log",
                           [f"trajectory_file:={folder / 'trajectory.txt'}", "path_length:=4"])
    # The mono node keeps the default sensor-data (best effort) input QoS and runs on sim time.
    mono = VoNodeProcess(client, "mono", folder / "mono.log",
                         ["mode:=mono", "use_sim_time:=true", "input_qos:=sensor_data"])
    stereo.trajectory_path = folder / "trajectory.txt"
    stereo.wait_until_connected(("image", "camera_info", "right/image", "right/camera_info"))
    mono.wait_until_connected(("image", "camera_info"))
    yield {"stereo": stereo, "mono": mono, "stamps": Stamps()}
    for node in (stereo, mono):
        assert node.stop() == 0, node.log_text()[-3000:]


def test_a_camera_that_sees_no_ground_is_told_once_and_the_mono_node_goes_on(client, tmp_path):
    # scale_source camera_height measures heights along the mounting's up axis; a camera looking straight down at the
    # floor sees no ground ahead: one error naming the fix, and the frames are still processed.
    node = VoNodeProcess(client, "floor", tmp_path / "floor.log",
                         ["mode:=mono", "scale_source:=camera_height", "camera_mount_rpy:=[0.0, 1.5707963, 0.0]"])
    try:
        node.wait_until_connected(("image", "camera_info"))
        for i in range(3):
            node.send_and_wait(1_000_000_000 + 100_000_000 * i, 0.1 * i, stereo=False)
        assert node.log_text().count("sees no ground ahead to take the scale from: use scale_source map") == 1
    finally:
        assert node.stop() == 0, node.log_text()[-3000:]


def reset(client: Node, node: VoNodeProcess) -> Trigger.Response:
    service = client.create_client(Trigger, node.topic("reset"))
    assert service.wait_for_service(timeout_sec=TIMEOUT_S)
    future = service.call_async(Trigger.Request())
    wait_for(future.done, what="~/reset to answer")
    client.destroy_client(service)
    return future.result()


def test_mono_frame_waits_for_camera_info_then_bad_encoding_is_skipped_and_good_frames_processed(client, nodes):
    # Runs on the mono node, which has seen no camera_info yet, over best-effort (sensor data) QoS.
    mono, stamps = nodes["mono"], nodes["stamps"]
    (endpoint,) = client.get_subscriptions_info_by_topic("/mono/image")
    assert endpoint.qos_profile.reliability == QoSReliabilityPolicy.BEST_EFFORT
    skipped = []

    def send_without_camera_info() -> bool:
        # Best effort loses what is sent before discovery has finished on both sides: send until heard.
        skipped.append(stamps())
        mono.send(skipped[-1], 0.0, stereo=False, info=False)
        time.sleep(0.1)
        return "no camera_info received yet on /mono/camera_info" in mono.log_text()

    wait_for(send_without_camera_info, what="the missing camera_info log")
    held = stamps()
    mono.send(held, 0.0, stereo=False, info=False)

    def send_camera_info() -> bool:
        mono.publishers["camera_info"].publish(camera_info(stamp_header(held, "cam_left"), right=False))
        time.sleep(0.1)
        return bool(mono.outputs_for("odometry", held))

    # The newest frame without camera_info is processed as soon as camera_info arrives.
    wait_for(send_camera_info, what="the held frame's odometry")
    wrong = []

    def send_wrong_encoding() -> bool:
        wrong.append(stamps())
        mono.send(wrong[-1], 0.0, stereo=False, encoding="mono16")
        time.sleep(0.1)
        return "mono16" in mono.log_text()

    wait_for(send_wrong_encoding, what="the wrong-encoding log")
    odometries = [mono.send_and_wait(stamps(), STEP_M * i, stereo=False) for i in range(1, 5)]
    assert not any(mono.outputs_for("keypoints", stamp) for stamp in skipped + wrong)
    assert all(np.isfinite(o.pose.pose.position.x) for o in odometries)
    # Mono initialises once it has the parallax (the first baseline then has length 1), and drives forward:
    # +x in REP-103.
    x = [o.pose.pose.position.x for o in odometries]
    assert x[-1] > x[-2] > 0.5


def test_mono_odometry_goes_on_through_a_lost_frame_and_diagnostics_report_the_scale_restart(client, nodes):
    mono, stamps = nodes["mono"], nodes["stamps"]
    assert reset(client, mono).success
    diagnostics = []
    subscription = client.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)

    def mono_status() -> dict:
        for array in reversed(diagnostics):
            for status in array.status:
                if status.name.startswith("/mono/yolopoint_vo"):
                    return {kv.key: kv.value for kv in status.values}
        return {}

    before = [mono.send_and_wait(stamps(), STEP_M * i, stereo=False) for i in range(3)]
    wait_for(lambda: mono_status().get("initialized") == "true", what="the mono map's initialisation")
    assert int(mono_status()["map_points"]) > 30
    restarts = int(mono_status()["scale_restarts"])
    lost = mono.send_and_wait(stamps(), STEP_M * 3, stereo=False, black=True)
    # A wall and the ground: mono waits until the motion since the black frame is unambiguous (measured: 7
    # frames), the odometry going on at constant velocity meanwhile.
    after = []
    while "the scale restarted" not in mono.log_text() and len(after) < 15:
        after.append(mono.send_and_wait(stamps(), STEP_M * (4 + len(after)), stereo=False))
    for _ in range(2):  # two more frames, each a step on (a comprehension would send one position twice)
        after.append(mono.send_and_wait(stamps(), STEP_M * (4 + len(after)), stereo=False))
    wait_for(lambda: int(mono_status().get("scale_restarts", 0)) == restarts + 1, what="the scale restart")
    wait_for(lambda: mono_status().get("initialized") == "true", what="the re-initialised map")
    client.destroy_subscription(subscription)
    assert int(mono_status()["map_points"]) > 30
    x = np.array([o.pose.pose.position.x for o in before + [lost] + after])
    # Forward all along, through the gap at the last speed (measured: 0.499 per frame before and while lost,
    # 0.46, 0.52 and 0.49 for the first steps of the new scale).
    assert np.all(np.isfinite(x)) and np.all(np.diff(x[1:]) >= 0) and x[-1] > x[4] + 2.0


def test_stereo_frames_give_the_topic_api_and_forward_odometry(client, nodes):
    stereo, stamps = nodes["stereo"], nodes["stamps"]
    assert reset(client, stereo).success
    frame_stamps = [stamps() for _ in range(6)]
    odometries = [stereo.send_and_wait(stamp, STEP_M * i) for i, stamp in enumerate(frame_stamps)]

    for stamp in frame_stamps:
        (keypoints,), (detections,) = stereo.outputs_for("keypoints", stamp), stereo.outputs_for("detections", stamp)
        assert keypoints.header.frame_id == detections.header.frame_id == "cam_left"
        assert [(f.name, f.datatype, f.count) for f in keypoints.fields] == [
            ("u", PointField.FLOAT32, 1), ("v", PointField.FLOAT32, 1), ("score", PointField.FLOAT32, 1),
            ("track_id", PointField.INT32, 1), ("descriptor", PointField.FLOAT32, 256)]  # ORB: 256 bits
        assert [(f.name, f.datatype) for f in detections.fields] == [
            ("x_min", PointField.FLOAT32), ("y_min", PointField.FLOAT32), ("x_max", PointField.FLOAT32),
            ("y_max", PointField.FLOAT32), ("score", PointField.FLOAT32), ("class_id", PointField.INT32),
            ("dynamic", PointField.UINT8)]
        points = pointcloud2_to_structured(keypoints)
        assert len(points) > 100
        assert points["u"].min() >= 0 and points["u"].max() < WIDTH and points["v"].max() < HEIGHT

    # Tracks persist: most keypoints of the last frame carry ids seen in the frame before.
    last, before = (pointcloud2_to_structured(stereo.outputs_for("keypoints", s)[0]) for s in frame_stamps[:-3:-1])
    assert np.isin(last["track_id"], before["track_id"]).mean() > 0.3

    x = np.array([o.pose.pose.position.x for o in odometries])
    # Measured: steps within 5 % of 0.4 m, |y| + |z| < 0.16 m after 10 frames; asserted with margin.
    np.testing.assert_allclose(np.diff(x), STEP_M, rtol=0.15)
    assert max(abs(o.pose.pose.position.y) + abs(o.pose.pose.position.z) for o in odometries) < 0.3
    final = odometries[-1]
    assert final.header.frame_id == "odom" and final.child_frame_id == "base_link"
    assert final.twist.twist.linear.x == pytest.approx(STEP_M / 0.1, rel=0.15)
    covariance = np.array(final.pose.covariance)
    assert np.all(np.isfinite(covariance)) and np.all(np.diag(covariance.reshape(6, 6)) > 0)

    (path,) = stereo.outputs_for("path", frame_stamps[-1])
    assert len(path.poses) == 4  # path_length
    assert path.poses[-1].pose.position.x == pytest.approx(x[-1])

    # The trajectory file holds T_world_cam in KITTI camera axes: forward is +z there.
    poses = read_poses(stereo.trajectory_path)
    assert len(poses) == len(frame_stamps)
    np.testing.assert_allclose(poses[:, 2, 3], x, atol=1e-6)


def test_unpaired_stereo_image_and_wrong_encoding_are_logged_and_next_frame_processed(nodes):
    stereo, stamps = nodes["stereo"], nodes["stamps"]
    lonely = stamps()
    stereo.send(lonely, 0.0, right=False)
    wrong = stamps()
    stereo.send(wrong, 0.0, encoding="yuv422")
    # Waited for before the good frame: sent right behind it, the good frame could replace the bad one while
    # the worker is busy (newest frame wins), and the bad one would be counted as dropped, not rejected.
    wait_for(lambda: "yuv422" in stereo.log_text(), what="the wrong-encoding log")
    good = stamps()
    stereo.send_and_wait(good, 0.0)
    wait_for(lambda: "without a partner" in stereo.log_text(), what="the unpaired-image log")
    assert not stereo.outputs_for("keypoints", lonely) and not stereo.outputs_for("keypoints", wrong)


def test_newest_frame_wins_and_drops_are_counted_in_diagnostics(client, nodes):
    stereo, stamps = nodes["stereo"], nodes["stamps"]
    diagnostics = []
    subscription = client.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)
    burst = [stamps() for _ in range(8)]
    for i, stamp in enumerate(burst):
        stereo.send(stamp, 0.05 * i)
    wait_for(lambda: stereo.outputs_for("keypoints", burst[-1]), what="the newest frame of the burst")
    processed = sum(bool(stereo.outputs_for("keypoints", s)) for s in burst)

    def stereo_status():
        for array in reversed(diagnostics):
            for status in array.status:
                if status.name.startswith("/stereo/yolopoint_vo"):
                    return {kv.key: kv.value for kv in status.values}
        return None

    wait_for(lambda: (stereo_status() or {}).get("frames_processed") is not None, what="/diagnostics")
    time.sleep(1.2)  # one more period, after the burst
    values = stereo_status()
    client.destroy_subscription(subscription)
    assert set(values) >= {"rate_hz", "latency_p50_ms", "latency_p95_ms", "frames_dropped", "keypoints",
                           "matches", "inliers", "state"}
    # Measured: about half of a back-to-back burst is dropped on this machine; the count must add up.
    assert int(values["frames_dropped"]) >= len(burst) - processed
    assert float(values["latency_p95_ms"]) >= float(values["latency_p50_ms"]) > 0


def test_backward_time_jump_resets_to_the_origin(nodes):
    stereo, stamps = nodes["stereo"], nodes["stamps"]
    for i in range(2):
        stereo.send_and_wait(stamps(), STEP_M * i)
    back = stamps() - 10_000_000_000
    odometry = stereo.send_and_wait(back, 0.0)
    assert "time jumped back" in stereo.log_text()
    assert odometry.pose.pose.position.x == 0.0
    assert len(read_poses(stereo.trajectory_path)) == 1  # the file restarts with the new origin


def test_class_names_are_latched_json_and_debug_image_is_drawn_on_demand(client, nodes):
    stereo, stamps = nodes["stereo"], nodes["stamps"]
    latched = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    names, images = [], []
    client.create_subscription(String, stereo.topic("class_names"), names.append, latched)
    client.create_subscription(Image, stereo.topic("debug_image"), images.append, 5)
    wait_for(lambda: names, what="the latched ~/class_names")
    assert json.loads(names[0].data) == []  # ORB has no classes
    wait_for(lambda: stereo.client.count_subscribers(stereo.topic("debug_image")) > 0, what="debug subscriber")
    time.sleep(0.5)  # discovery reaches the node's publisher too
    stamp = stamps()
    stereo.send_and_wait(stamp, 0.0)
    wait_for(lambda: any(stamp_of(m) == stamp for m in images), what="~/debug_image")
    drawn = image_to_numpy(next(m for m in images if stamp_of(m) == stamp))
    assert drawn.shape == (HEIGHT, WIDTH, 3)
    # Static keypoints are drawn in green on a gray image.
    assert np.count_nonzero((drawn[:, :, 1] == 255) & (drawn[:, :, 0] == 0)) > 100


def set_parameter(client: Node, node: VoNodeProcess, name: str, value: ParameterValue):
    service = client.create_client(SetParameters, node.topic("set_parameters"))
    assert service.wait_for_service(timeout_sec=TIMEOUT_S)
    future = service.call_async(SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)]))
    wait_for(future.done, what=f"set_parameters {name}")
    client.destroy_client(service)
    return future.result().results[0]


def test_read_only_and_out_of_range_changes_are_refused_and_odom_frame_changes(client, nodes):
    stereo, stamps = nodes["stereo"], nodes["stamps"]
    mode = set_parameter(client, stereo, "mode", ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                                 string_value="mono"))
    assert not mode.successful and "read-only" in mode.reason
    length = set_parameter(client, stereo, "path_length", ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                                                          integer_value=0))
    assert not length.successful
    frame = set_parameter(client, stereo, "odom_frame", ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                                        string_value="map"))
    assert frame.successful
    assert stereo.send_and_wait(stamps(), 0.0).header.frame_id == "map"


@pytest.mark.parametrize("param,message", [
    ("frontend:=surf", "frontend='surf' is not one of yolopoint, orb, sift"),
    ("yolopoint.detection_threshold:=1.5", "yolopoint.detection_threshold out of range Min: -1.0, Max: 1.0"),
    ("yolopoint.detection_threshold:=-0.5", "yolopoint.detection_threshold=-0.5 is out of range: use -1 (from the "
                                            "weights) or a value in [0, 1.0]"),
    ("yolopoint.backend:=tensorrt", "yolopoint.backend='tensorrt' is not one of auto, eager"),
])
def test_bad_parameter_value_stops_the_node_with_a_message_naming_it(param, message):
    result = subprocess.run([sys.executable, "-m", "yolopoint_ros.ros.vo_node", "--ros-args", "-p", param],
                            capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert result.returncode == 2
    assert message in result.stderr


def test_help_lists_every_parameter_without_starting_ros(capsys):
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    assert all(spec.name in text for spec in ALL_PARAMS) and "class_names" in text


def flatten(params: dict, prefix: str = "") -> dict:
    """Nested YAML sections are parameter namespaces, as ROS reads them: {'a': {'b': 1}} -> {'a.b': 1}."""
    flat = {}
    for key, value in params.items():
        flat.update(flatten(value, f"{prefix}{key}.") if isinstance(value, dict) else {prefix + key: value})
    return flat


def test_vo_yaml_holds_every_parameter_with_its_default_and_description(capsys):
    import yaml

    assert main(["--params-yaml"]) == 0
    assert (CONFIG / "vo.yaml").read_text() == capsys.readouterr().out, (
        "config/vo.yaml differs from the node's declarations: rewrite it with `vo_node --params-yaml > config/vo.yaml`")
    values = flatten(yaml.safe_load((CONFIG / "vo.yaml").read_text())["yolopoint_vo"]["ros__parameters"])
    defaults = {spec.name: list(spec.default) if isinstance(spec.default, tuple) else spec.default
                for spec in ALL_PARAMS}
    assert values == defaults
    kitti = flatten(yaml.safe_load((CONFIG / "kitti.yaml").read_text())["yolopoint_vo"]["ros__parameters"])
    assert kitti["mode"] == "stereo" and set(kitti) <= set(defaults)


def write_kitti_sequence(root: Path, frames: int) -> Path:
    """The rendered scene as a KITTI odometry folder (gray stereo pair), driving STEP_M per frame."""
    writer = KittiWriter(root, "00")
    P0 = np.array([[FX, 0, CX, 0], [0, FX, CY, 0], [0, 0, 1, 0]])
    P1 = P0.copy()
    P1[0, 3] = -FX * BASELINE
    writer.write_calib({"P0": P0, "P1": P1})
    writer.write_times(np.arange(frames) * 0.1)
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 2, 3] = STEP_M * np.arange(frames)
    writer.write_poses(poses)
    for i in range(frames):
        writer.write_image(i, 0, render(0.0, STEP_M * i))
        writer.write_image(i, 1, render(BASELINE, STEP_M * i))
    return writer.path


def test_bag_replay_through_vo_node_gives_the_vo_offline_trajectory(tmp_path):
    frames = 10
    sequence = write_kitti_sequence(tmp_path / "kitti", frames)
    bag = tmp_path / "seq00.bag"
    assert kitti_to_bag.main([str(sequence), str(bag), "--cameras", "gray"]) == 0
    offline = tmp_path / "offline.txt"
    assert vo_offline.main([str(sequence), "--output", str(offline), "--frontend", "orb", "--num-features", "500",
                            "--no-progress"]) == 0

    live = tmp_path / "live.txt"
    remaps = [arg for name, topic in zip(NODE_INPUTS, CAMERA_TOPICS, strict=True) for arg in ("-r", f"{name}:={topic}")]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    node = subprocess.Popen([sys.executable, "-m", "yolopoint_ros.ros.vo_node", "--ros-args", "--params-file",
                             str(CONFIG / "vo.yaml"), "--params-file", str(CONFIG / "kitti.yaml"),
                             "-p", f"trajectory_file:={live}", "-p", "frontend:=orb", "-p", "num_features:=500",
                             *remaps],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        # Slow replay (2 Hz) so the node never has to drop a frame (newest-frame-wins would skip some):
        # measured up to 120 ms per frame on a loaded 2-core machine.
        player = subprocess.run([sys.executable, "-m", "yolopoint_ros.ros.bag_player", str(bag), "--rate", "0.2",
                                 "--wait-for-subscribers", "--no-clock", "--topics", *CAMERA_TOPICS],
                                capture_output=True, text=True, timeout=120, env=env)
        assert player.returncode == 0, player.stderr
        wait_for(lambda: live.is_file() and len(live.read_text().splitlines()) == frames,
                 what=f"{frames} rows in {live}")
    finally:
        node.send_signal(2)
        log, _ = node.communicate(timeout=30)
    assert node.returncode == 0, log
    np.testing.assert_allclose(read_poses(live), read_poses(offline), atol=1e-6)
    # And it drove forward about STEP_M per frame (KITTI camera z).
    assert read_poses(live)[-1, 2, 3] == pytest.approx(STEP_M * (frames - 1), rel=0.1)


def test_stereo_pairer_pairs_by_exact_stamp_and_bounds_its_queue():
    pairer = StereoPairer(queue_size=2)
    assert pairer.add("left", 1, "L1") is None
    assert pairer.add("right", 1, "R1") == ("L1", "R1")
    for stamp in (2, 3, 4):  # no right images: the queue keeps the newest two
        assert pairer.add("left", stamp, f"L{stamp}") is None
    assert pairer.unpaired == 1
    assert pairer.add("right", 2, "R2") is None  # L2 was dropped
    assert pairer.add("right", 4, "R4") == ("L4", "R4")
    assert pairer.unpaired == 3  # L2 (queue bound), then L3 and R2, older than the pair of stamp 4


def test_approximate_pairing_takes_the_closest_image_within_the_interval_and_drops_older_ones():
    ms = 1_000_000
    pairer = StereoPairer(queue_size=5, max_interval_ns=5 * ms)
    assert pairer.add("right", 96 * ms, "R96") is None
    assert pairer.add("right", 103 * ms, "R103") is None
    assert pairer.add("left", 100 * ms, "L100") == ("L100", "R103")  # 3 ms beats 4 ms
    assert pairer.unpaired == 1  # R96, older than the pair
    assert pairer.add("left", 200 * ms, "L200") is None
    assert pairer.add("right", 206 * ms, "R206") is None  # 6 ms: too far apart
    assert StereoPairer(queue_size=5).add("left", 100 * ms, "L") is None  # exact pairing by default


def test_debug_image_draws_keypoints_tracks_and_labelled_boxes():
    image = np.full((60, 80), 128, np.uint8)
    features = Features(np.array([[10.0, 10.0], [40.0, 30.0]], np.float32), np.ones(2, np.float32),
                        np.zeros((2, 32), np.uint8), np.zeros((0, 6), np.float32), binary=True)
    result = FrameResult(
        stamp_s=0.0, index=0, T_world_cam=np.eye(4), T_prev_cam=np.eye(4), state=TrackingState.OK,
        features=features, track_ids=np.array([7, 8], np.int32), dynamic_keypoints_px=np.array([[60.0, 50.0]]),
        boxes=np.array([[50, 40, 70, 58, 0.9, 1]], np.float32), dynamic_box_mask=np.array([True]), num_matches=1,
        num_inliers=1, covariance=np.eye(6), points_cam=np.full((2, 3), np.nan), inlier_mask=np.ones(2, bool))
    drawn = draw_debug_image(image, result, ("Pedestrian", "Car"), np.array([7]), np.array([[20.0, 10.0]]))
    assert drawn.shape == (60, 80, 3) and image.max() == 128  # the input is not drawn on
    assert tuple(drawn[10, 10]) == STATIC_BGR and tuple(drawn[50, 60]) == DYNAMIC_BGR
    assert tuple(drawn[10, 15]) == TRACK_BGR  # on the segment from (20, 10) to (10, 10)
    assert tuple(drawn[48, 50]) == DYNAMIC_BOX_BGR  # left edge of the dynamic box


def test_yolopoint_frontend_publishes_its_classes_descriptors_and_the_settings_it_uses(client, tmp_path):
    """Official-layout weights: the official keypoint settings, except the one a parameter sets."""
    torch = pytest.importorskip("torch")
    from official_checkpoint import write_official_checkpoint

    from yolopoint_ros.model import build_model

    torch.manual_seed(0)
    weights = write_official_checkpoint(tmp_path / "yolopoint_n_random.pth.tar",
                                        build_model("n", num_classes=len(KITTI_CLASSES)).eval(), KITTI_CLASSES)
    diagnostics = []
    client.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)
    node = VoNodeProcess(client, "yolopoint", tmp_path / "yolopoint.log",
                         ["frontend:=yolopoint", f"weights:={weights}", "device:=cpu", "mode:=mono",
                          "yolopoint.nms_radius:=6", "yolopoint.backend:=eager"])  # no ONNX export at start
    try:
        node.wait_until_connected(("image", "camera_info"))
        wait_for(lambda: any(status.name.startswith("/yolopoint/yolopoint_vo") for array in list(diagnostics)
                             for status in array.status), what="the node's /diagnostics")
        ours = next({kv.key: kv.value for kv in status.values} for array in list(diagnostics)
                    for status in array.status if status.name.startswith("/yolopoint/yolopoint_vo"))
        assert (ours["yolopoint.detection_threshold"], ours["yolopoint.nms_radius"],
                ours["yolopoint.conf_thres_box"]) == ("0.12 (official defaults)", "6 (parameter)",
                                                      "0.4 (official defaults)")
        assert ours["yolopoint.backend"] == "eager"  # what runs the network, as set
        assert "yolopoint.nms_radius 6 (parameter)" in node.log_text()
        latched = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.RELIABLE,
                             durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
        names = []
        client.create_subscription(String, node.topic("class_names"), names.append, latched)
        wait_for(lambda: names, what="the latched ~/class_names")
        assert json.loads(names[0].data) == list(KITTI_CLASSES)
        stamp = 1_000_000_000
        node.send_and_wait(stamp, 0.0, stereo=False)
        (keypoints,) = node.outputs_for("keypoints", stamp)
        assert [(f.name, f.count) for f in keypoints.fields][-1] == ("descriptor", 64)  # YOLOPoint-n: D = 64
        assert pointcloud2_to_structured(node.outputs_for("detections", stamp)[0]).dtype.names[-1] == "dynamic"
    finally:
        assert node.stop() == 0, node.log_text()[-3000:]
