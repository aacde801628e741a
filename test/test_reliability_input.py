"""Bad input never kills vo_node: property tests of the conversion layer, bad frames, stamps, parameters and
weights files given to a real node process, and tracking loss (black frames, a jump) at node level."""

import math
import os
import pickle
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import test_vo_node
import torch
from diagnostic_msgs.msg import DiagnosticArray
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from rcl_interfaces.msg import ParameterType, ParameterValue
from sensor_msgs.msg import CameraInfo, Image
from test_vo_node import (
    BASELINE,
    CONFIG,
    STEP_M,
    TIMEOUT_S,
    Stamps,
    VoNodeProcess,
    camera_info,
    render,
    reset,
    set_parameter,
    stamp_header,
    wait_for,
)

from yolopoint_ros.errors import InputError
from yolopoint_ros.ros.conversions import camera_from_info, image_to_numpy, numpy_to_image
from yolopoint_ros.ros.diagnostics import REJECTION_KINDS
from yolopoint_ros.ros.vo_node import main as vo_node_main

ros_client = test_vo_node.client  # the module-scoped rclpy client node fixture, under its own name here
# Channels and bytes per channel of each encoding the node takes (an independent table, not the module's).
LAYOUTS = {"mono8": (1, 1), "8UC1": (1, 1), "bgr8": (3, 1), "8UC3": (3, 1), "rgb8": (3, 1), "bgra8": (4, 1),
           "8UC4": (4, 1), "rgba8": (4, 1), "mono16": (1, 2), "16UC1": (1, 2)}
ENCODINGS = [*LAYOUTS, "yuv422", "bayer_rggb8", "32FC1", "MONO8", ""]
# Every InputError of an image names one of these fields of sensor_msgs/Image.
IMAGE_FIELDS = ("encoding", "step", "data", "empty")
SIZES = st.one_of(st.integers(0, 6), st.sampled_from([8000, 20000, 2**31, 2**32 - 1]))


@st.composite
def image_messages(draw) -> Image:
    """Images whose header may lie: any encoding, size, step and data length (the data stays small)."""
    encoding = draw(st.one_of(st.sampled_from(ENCODINGS), st.text(max_size=8)))
    height, width = draw(SIZES), draw(SIZES)
    channels, depth = LAYOUTS.get(encoding, (1, 1))
    row_bytes = width * channels * depth
    step = draw(st.one_of(st.just(row_bytes), st.just(row_bytes + draw(st.integers(1, 3))),
                          st.integers(0, 2**32 - 1)))
    consistent = step * height <= 4096 and draw(st.booleans())
    size = step * height if consistent else draw(st.integers(0, 64))
    data = draw(st.binary(min_size=size, max_size=size))
    return Image(height=height, width=width, encoding=encoding, step=min(step, 2**32 - 1), data=data)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(image_messages())
@example(Image(height=1, width=20000, encoding="mono8", step=20000, data=bytes(20000)))  # very wide
@example(Image(height=8000, width=8000, encoding="bgr8", step=24000, data=bytes(12)))  # huge header, tiny data
@example(Image(height=0, width=0, encoding="mono8", step=0, data=b""))
def test_any_image_message_converts_exactly_or_raises_input_error_naming_the_field(msg):
    try:
        image = image_to_numpy(msg)
    except InputError as exc:
        text = str(exc)
        assert any(field in text for field in IMAGE_FIELDS), text
        assert ":" in text  # "<what is wrong>: <what to do>"
        return
    channels, depth = LAYOUTS[msg.encoding]
    assert image.dtype == np.uint8 and image.flags.c_contiguous
    assert image.shape == ((msg.height, msg.width) if channels == 1 else (msg.height, msg.width, 3))
    if depth == 2:
        return  # stretched to 8 bit: test_conversions checks the values
    rows = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.step)[:, :msg.width * channels]
    expected = rows.reshape(msg.height, msg.width, channels)
    expected = expected[:, :, 0] if channels == 1 else expected[:, :, [2, 1, 0] if msg.encoding.startswith("rgb")
                                                                    else [0, 1, 2]]
    np.testing.assert_array_equal(image, expected)


INTRINSIC = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), st.sampled_from([0.0, 300.0]))


@st.composite
def camera_infos(draw) -> tuple[CameraInfo, CameraInfo | None]:
    """Left (and maybe right) camera_info with any intrinsics in P or only in K, zeros, NaN and inf."""
    fx, fy, cx, cy = (draw(INTRINSIC) for _ in range(4))
    width, height = draw(st.sampled_from([0, 1, 320])), draw(st.sampled_from([0, 1, 240]))
    K = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    in_p = draw(st.booleans())
    P = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0] if in_p else [0.0] * 12
    left = CameraInfo(width=width, height=height, k=K, p=P)
    if not draw(st.booleans()):
        return left, None
    P_right = list(P)
    P_right[3] = draw(st.one_of(st.just(-fx * 0.5), INTRINSIC))
    right_size = draw(st.sampled_from([(width, height), (320, 240)]))
    return left, CameraInfo(width=right_size[0], height=right_size[1], k=K, p=P_right)


@settings(max_examples=300, deadline=None)
@given(camera_infos())
@example((CameraInfo(width=320, height=240), None))  # all zeros, as an uncalibrated driver sends
@example((camera_info(stamp_header(0, "l"), right=False), camera_info(stamp_header(0, "r"), right=True)))
def test_any_camera_info_gives_a_usable_camera_or_input_error_naming_camera_info(infos):
    left, right = infos
    try:
        camera = camera_from_info(left, right)
    except InputError as exc:
        assert "camera_info" in str(exc), str(exc)
        return
    values = [camera.fx, camera.fy, camera.cx, camera.cy, camera.baseline_m]
    assert all(math.isfinite(v) for v in values) and camera.fx > 0 and camera.fy > 0
    assert (camera.width, camera.height) == (left.width, left.height) and camera.width * camera.height > 0
    assert camera.is_stereo == (right is not None)


# ------------------------------------------------------------------------------------------ node level


class Diagnostics:
    """Collects the /diagnostics status of one node; `values()` is the newest key/value table."""

    def __init__(self, client, node_name: str):
        self.prefix, self.lock, self.tables = node_name, threading.Lock(), []
        self.subscription = client.create_subscription(DiagnosticArray, "/diagnostics", self._collect, 10)

    def _collect(self, array: DiagnosticArray) -> None:
        for status in array.status:
            if status.name.startswith(self.prefix):
                with self.lock:
                    self.tables.append({kv.key: kv.value for kv in status.values})

    def values(self) -> dict[str, str]:
        with self.lock:
            return dict(self.tables[-1]) if self.tables else {}

    def count(self, key: str) -> int:
        return int(self.values().get(key, 0))

    def states_since(self, start: int) -> set[str]:
        with self.lock:
            return {table["state"] for table in self.tables[start:]}


@pytest.fixture(scope="module")
def node(ros_client, tmp_path_factory):
    folder = tmp_path_factory.mktemp("reliability")
    process = VoNodeProcess(ros_client, "rel", folder / "rel.log", [])
    process.diagnostics = Diagnostics(ros_client, "/rel/yolopoint_vo")
    process.stamps = Stamps()
    process.wait_until_connected(("image", "camera_info", "right/image", "right/camera_info"))
    yield process
    assert process.stop() == 0, process.log_text()[-3000:]
    # No NaN was ever published, whatever the tests fed it.
    assert process.received["odometry"] and all(odometry_is_finite(msg) for msg in process.received["odometry"])


def send_pair(node: VoNodeProcess, stamp_ns: int, left: Image, right: Image | None = None,
              info: CameraInfo | None = None) -> None:
    """camera_info (good unless given) then a stereo pair whose left image is `left`."""
    left_header, right_header = stamp_header(stamp_ns, "cam_left"), stamp_header(stamp_ns, "cam_right")
    left_info = info or camera_info(left_header, right=False)
    node.publishers["camera_info"].publish(left_info)
    node.publishers["right/camera_info"].publish(camera_info(right_header, right=True))
    left.header = left_header
    node.publishers["image"].publish(left)
    right = right or numpy_to_image(render(BASELINE, 0.0), right_header, "mono8")
    right.header = right_header
    node.publishers["right/image"].publish(right)


def good_left() -> Image:
    return numpy_to_image(render(0.0, 0.0), None, "mono8")


def reject_and_count(node: VoNodeProcess, kind: str, send) -> None:
    """Send a bad frame (again, until /diagnostics has counted one more of `kind`, as camera_info and image
    are separate topics whose order of arrival is not guaranteed)."""
    key = f"rejected_{kind}"
    wait_for(lambda: key in node.diagnostics.values(), what="/diagnostics of /rel")
    before = node.diagnostics.count(key)
    sent_at = [0.0]

    def counted() -> bool:
        if time.monotonic() - sent_at[0] > 3.0:
            send(node.stamps())
            sent_at[0] = time.monotonic()
        return node.diagnostics.count(key) > before

    wait_for(counted, what=f"a {key} count (log: {node.log_text()[-1500:]})", timeout_s=2 * TIMEOUT_S)


def process_good_frame(node: VoNodeProcess) -> None:
    """A good frame is processed: resent with a new stamp until its odometry comes back."""
    stamp, sent_at = [0], [0.0]

    def processed() -> bool:
        if time.monotonic() - sent_at[0] > 3.0:
            stamp[0] = node.stamps()
            node.send(stamp[0], 0.0)
            sent_at[0] = time.monotonic()
        return bool(node.outputs_for("odometry", stamp[0]))

    wait_for(processed, what=f"a good frame after bad input (log: {node.log_text()[-1500:]})")


def truncated(msg: Image) -> Image:
    msg.data = bytes(msg.data)[: len(msg.data) // 2]
    return msg


def nan_info(stamp_ns: int) -> CameraInfo:
    info = camera_info(stamp_header(stamp_ns, "cam_left"), right=False)
    info.p = [float("nan")] + list(info.p)[1:]
    return info


def small_image() -> Image:
    return numpy_to_image(render(0.0, 0.0)[::2, ::2].copy(), None, "mono8")


def with_encoding(msg: Image, encoding: str) -> Image:
    msg.encoding = encoding
    return msg


BAD_FRAMES = {
    "encoding": lambda node, s: send_pair(node, s, with_encoding(good_left(), "yuv422")),
    "image_size": lambda node, s: send_pair(node, s, truncated(good_left())),
    "camera_info": lambda node, s: send_pair(node, s, good_left(), info=nan_info(s)),
}


def test_each_bad_frame_is_counted_by_kind_logged_with_the_fix_and_the_next_frame_is_processed(node):
    process_good_frame(node)
    for kind, send in BAD_FRAMES.items():
        reject_and_count(node, kind, lambda stamp, send=send: send(node, stamp))
        process_good_frame(node)
    # An image of another size than camera_info says (counted; its log line falls in the throttle interval).
    reject_and_count(node, "image_size", lambda stamp: send_pair(node, stamp, small_image()))
    process_good_frame(node)
    log = node.log_text()
    assert "rejected (encoding): left image: image encoding 'yuv422' is not supported: publish one of 16UC1" in log
    assert "rejected (image_size): left image: image data has" in log and "step is wrong" in log
    assert "rejected (camera_info): left camera_info P = [nan" in log and "publish the calibrated" in log
    assert set(node.diagnostics.values()) >= {f"rejected_{kind}" for kind in REJECTION_KINDS}


def test_duplicate_and_out_of_order_stamps_are_rejected_and_later_frames_go_on(node):
    process_good_frame(node)
    last = node.stamps.next_ns
    # The same stamp again, then one 50 ms older: neither is processed, odometry carries on.
    reject_and_count(node, "duplicate_stamp", lambda _: node.send(last, 0.0))
    reject_and_count(node, "old_stamp", lambda _: node.send(last - 50_000_000, 0.0))
    assert len(node.outputs_for("odometry", last)) == 1
    assert not node.outputs_for("odometry", last - 50_000_000)
    process_good_frame(node)
    assert "repeats the last processed frame's" in node.log_text()
    assert "is older than the last processed frame's" in node.log_text()
    assert "time jumped back" not in node.log_text()  # a small step back is not a bag loop


def test_unpaired_stereo_images_are_counted_and_the_next_pair_is_processed(node):
    def lonely_left(stamp: int) -> None:
        node.send(stamp, 0.0, right=False)
        node.send(node.stamps(), 0.0)  # a complete newer pair makes the lonely image stale

    reject_and_count(node, "unpaired", lonely_left)
    process_good_frame(node)
    assert "rejected (unpaired): stereo: an image without a partner" in node.log_text()


def test_right_stamps_3ms_off_give_no_odometry_with_exact_pairing_and_full_odometry_within_5ms(ros_client, node,
                                                                                             tmp_path):
    process_good_frame(node)
    before = node.diagnostics.count("rejected_unpaired")
    offset = [node.stamps() for _ in range(3)]
    for i, stamp in enumerate(offset):
        node.send(stamp, STEP_M * i, right_offset_ns=3_000_000)
    # Exact pairing (the default): the offset images wait for a partner of their stamp until a newer pair makes
    # them stale; then all six are counted.
    process_good_frame(node)
    wait_for(lambda: node.diagnostics.count("rejected_unpaired") >= before + 6, what="the unpaired counter")
    assert not any(node.outputs_for("odometry", stamp) for stamp in offset)
    loose = VoNodeProcess(ros_client, "loose", tmp_path / "loose.log", ["stereo_max_interval_s:=0.005"])
    try:
        loose.wait_until_connected(("image", "camera_info", "right/image", "right/camera_info"))
        stamps = [node.stamps() for _ in range(4)]
        odometries = [loose.send_and_wait(stamp, STEP_M * i, right_offset_ns=3_000_000)
                      for i, stamp in enumerate(stamps)]
        np.testing.assert_allclose(np.diff([o.pose.pose.position.x for o in odometries]), STEP_M, rtol=0.15)
    finally:
        assert loose.stop() == 0, loose.log_text()[-3000:]


def test_a_burst_of_one_kind_is_logged_once_per_interval_and_counted_in_full(node):
    process_good_frame(node)
    started = time.monotonic()
    lines_before = node.log_text().count("rejected (encoding)")
    count_before = node.diagnostics.count("rejected_encoding")
    for _ in range(3):
        reject_and_count(node, "encoding", lambda s: send_pair(node, s, with_encoding(good_left(), "yuv422")))
    elapsed = time.monotonic() - started
    lines = node.log_text().count("rejected (encoding)") - lines_before
    # _THROTTLE_S = 5 s: at most one line per started interval (the first may fall in the last test's).
    assert lines <= 1 + int(elapsed / 5.0), (lines, elapsed)
    assert node.diagnostics.count("rejected_encoding") - count_before >= 3


def test_runtime_parameter_changes_with_bad_values_are_refused_with_a_reason(ros_client, node):
    refused = {
        "path_length": ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=-3),
        "odom_frame": ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=""),
    }
    for name, value in refused.items():
        result = set_parameter(ros_client, node, name, value)
        assert not result.successful and name in result.reason, result.reason
    wrong_type = set_parameter(ros_client, node, "path_length",
                               ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="many"))
    # rclpy checks the type before our callback; its reason names the expected type.
    assert not wrong_type.successful and "expected 'Type.INTEGER'" in wrong_type.reason, wrong_type.reason
    process_good_frame(node)  # still running, with its old values
    assert node.outputs_for("odometry", node.stamps.next_ns)[0].header.frame_id == "odom"


# --------------------------------------------------------------------------------------- tracking loss


def odometry_is_finite(msg) -> bool:
    pose, twist = msg.pose.pose, msg.twist.twist
    numbers = [pose.position.x, pose.position.y, pose.position.z, pose.orientation.x, pose.orientation.y,
               pose.orientation.z, pose.orientation.w, twist.linear.x, twist.linear.y, twist.linear.z,
               twist.angular.x, twist.angular.y, twist.angular.z, *msg.pose.covariance, *msg.twist.covariance]
    return all(math.isfinite(v) for v in numbers)


def black() -> Image:
    return numpy_to_image(np.zeros_like(render(0.0, 0.0)), None, "mono8")


def covered_lens() -> Image:
    """A hand over the lens: the scene blurred away, dark, with sensor noise (seeded)."""
    scene = cv2.GaussianBlur(render(0.0, 0.0).astype(np.float32), (0, 0), 25.0) * 0.15
    noisy = scene + np.random.default_rng(7).normal(0.0, 1.5, scene.shape)
    return numpy_to_image(np.clip(noisy, 0, 255).astype(np.uint8), None, "mono8")


def drive(node: VoNodeProcess, frames: list) -> list:
    """Send (left, right, camera_z) frames one by one, each waited for; their odometry messages."""
    odometries = []
    for left, right in frames:
        stamp = node.stamps()
        send_pair(node, stamp, left, right)
        wait_for(lambda stamp=stamp: node.outputs_for("odometry", stamp),
                 what=f"odometry of {stamp} (log: {node.log_text()[-1500:]})")
        odometries.append(node.outputs_for("odometry", stamp)[0])
    return odometries


def wall(camera_x: float, camera_z: float) -> tuple[Image, Image]:
    return (numpy_to_image(render(camera_x, camera_z), None, "mono8"),
            numpy_to_image(render(camera_x + BASELINE, camera_z), None, "mono8"))


def wait_for_state(node: VoNodeProcess, state: str, since: int) -> None:
    wait_for(lambda: state in node.diagnostics.states_since(since), what=f"state {state} in /diagnostics")


def position_x(msg) -> float:
    return msg.pose.pose.position.x


def covariance_trace(msg) -> float:
    return float(np.trace(np.array(msg.pose.covariance).reshape(6, 6)))


@pytest.mark.parametrize("blind", [black, covered_lens], ids=["black_frames", "covered_lens"])
def test_blind_frames_are_lost_then_odometry_reinitialises_and_continues_from_the_last_pose(ros_client, node, blind):
    assert reset(ros_client, node).success
    tracked = drive(node, [wall(0.0, STEP_M * i) for i in range(4)])
    since, lost_before = len(node.diagnostics.tables), node.diagnostics.count("frames_lost")
    lost = drive(node, [(blind(), blind()), (blind(), blind())])
    wait_for_state(node, "lost", since)
    wait_for(lambda: node.diagnostics.count("frames_lost") >= lost_before + 2, what="frames_lost to count both")
    since = len(node.diagnostics.tables)
    recovered = drive(node, [wall(0.0, STEP_M * i) for i in range(6, 11)])
    wait_for_state(node, "ok", since)
    everything = tracked + lost + recovered
    assert all(odometry_is_finite(msg) for msg in everything)
    # The covariance grows while lost (measured: 1e4 × per step) and never shrinks (it is the pose's).
    traces = [covariance_trace(msg) for msg in everything]
    assert traces[5] > 100 * traces[3] and all(b >= a for a, b in zip(traces, traces[1:], strict=False))
    # No restart from the origin: the last tracked pose carries on (constant velocity while lost), and after
    # re-initialising the steps are STEP_M again (measured: within 2 %).
    x = np.array([position_x(msg) for msg in everything])
    assert np.all(np.diff(x) > 0) and x[-1] > x[3] + STEP_M
    np.testing.assert_allclose(np.diff(x[-3:]), STEP_M, rtol=0.15)


def test_a_sudden_jump_is_lost_then_tracking_resumes_at_the_new_place_without_nan(ros_client, node):
    assert reset(ros_client, node).success
    tracked = drive(node, [wall(0.0, STEP_M * i) for i in range(3)])
    since, lost_before = len(node.diagnostics.tables), node.diagnostics.count("frames_lost")
    jumped = drive(node, [wall(6.0, 2.0 + STEP_M * i) for i in range(6)])  # 6 m sideways, 1.2 m ahead at once
    wait_for_state(node, "ok", since)
    wait_for(lambda: node.diagnostics.count("frames_lost") > lost_before, what="the jump to count as lost")
    assert covariance_trace(jumped[0]) > 100 * covariance_trace(tracked[-1])
    assert all(odometry_is_finite(msg) for msg in tracked + jumped)
    x = np.array([position_x(msg) for msg in jumped])
    np.testing.assert_allclose(np.diff(x[-3:]), STEP_M, rtol=0.15)


# --------------------------------------------------------------------------------- start-up refusals


def start_node(*params: str) -> subprocess.Popen:
    command = [sys.executable, "-m", "yolopoint_ros.ros.vo_node", "--ros-args", "--params-file",
               str(CONFIG / "vo.yaml"), "-p", "frontend:=orb", *[arg for p in params for arg in ("-p", p)]]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ))


def finish(process: subprocess.Popen) -> tuple[int, str]:
    try:
        _, stderr = process.communicate(timeout=90)
    except subprocess.TimeoutExpired:
        process.kill()
        _, stderr = process.communicate()
    return process.returncode, stderr


def test_bad_parameter_values_at_start_stop_the_node_naming_the_parameter():
    cases = {
        "num_features:=0": ("Parameter num_features out of range. Min: 1, Max: 100000, value: 0",),
        "num_features:=many": ("parameter 'num_features' to 'many' of type 'STRING', expecting type 'INTEGER'",),
        # An integer where a float is declared.
        "box_margin_px:=5": ("'box_margin_px' to '5' of type 'INTEGER'", "floating-point parameters need a decimal"),
        "lost_inliers:=50": ("lost_inliers=50 is out of range [5, 30]",),  # above min_inliers (30)
        "odom_frame:=''": ("parameter odom_frame must not be empty: give a name such as 'odom'",),
    }
    processes = {param: start_node(param) for param in cases}  # started together: start-up overlaps
    for param, needles in cases.items():
        code, stderr = finish(processes[param])
        assert code == 2 and all(needle in stderr for needle in needles), (param, code, stderr[-2000:])
        assert "decimal point" not in stderr or param.startswith("box_margin_px")


class _WritesMarker:
    """Unpickling this calls open(marker, 'w'): a stand-in for a payload that runs code."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return open, (str(self.marker), "w")


def test_corrupt_truncated_and_code_running_weights_are_refused_and_nothing_runs(tmp_path, capsys):
    from yolopoint_ros.model import build_model, save_checkpoint

    good = tmp_path / "good.pth.tar"
    save_checkpoint(good, build_model("n", num_classes=2).eval(), ["Car", "Pedestrian"])
    marker = tmp_path / "payload_ran"
    files = {
        "truncated": (tmp_path / "truncated.pth.tar", good.read_bytes()[: good.stat().st_size // 2]),
        "corrupt": (tmp_path / "corrupt.pth.tar", bytes(np.random.default_rng(0).integers(0, 256, 4096, np.uint8))),
        "empty": (tmp_path / "empty.pth.tar", b""),
        "pickle": (tmp_path / "evil.pkl", pickle.dumps({"model_state_dict": _WritesMarker(marker)})),
    }
    for path, data in files.values():
        path.write_bytes(data)
    evil_zip = tmp_path / "evil.pth.tar"
    torch.save({"model_state_dict": _WritesMarker(marker)}, evil_zip)
    files["torch_zip"] = (evil_zip, b"")
    # The payload is live: full unpickling would create the marker.
    pickle.loads(files["pickle"][1])
    assert marker.exists()
    marker.unlink()

    for name, (path, _) in files.items():
        # The node's own main, in this process: the same code path as `vo_node`, without a new interpreter.
        code = vo_node_main(["--ros-args", "-p", "frontend:=yolopoint", "-p", f"weights:={path}",
                             "-p", "device:=cpu", "-p", "mode:=mono"])
        stderr = capsys.readouterr().err
        assert code == 2 and f"vo_node: error: {path}: " in stderr, (name, stderr[-2000:])
        unsafe, unreadable = "refused, the file needs arbitrary unpickling", "not a readable torch checkpoint"
        # Random bytes are no pickle: corrupt, not unsafe.
        expected = {"pickle": unsafe, "torch_zip": unsafe, "empty": "empty file"}.get(name, unreadable)
        assert expected in stderr, (name, stderr[-2000:])
    assert not marker.exists()


def test_no_module_of_the_package_passes_anything_through_a_shell():
    package = Path(__file__).resolve().parents[1] / "yolopoint_ros"
    offenders = [f"{path}:{number}" for path in package.rglob("*.py")
                 for number, line in enumerate(path.read_text().splitlines(), start=1)
                 if any(call in line for call in ("shell=True", "os.system(", "os.popen(", "commands.getoutput"))]
    assert offenders == []
