"""bag_recorder as a real process over real DDS (loopback, per-run domain), and bag_player's subscriber wait:
what is published is in the bag, the bag is complete or absent, latched topics stay latched."""

from __future__ import annotations

import select
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import rclpy
from mcap.reader import make_reader
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from test_bag import write_tiny_kitti
from test_bag_player import PLAYER, printed_counts, same_cdr

from yolopoint_ros.data.bag import GROUND_TRUTH_TOPIC, BagReader, deserialize
from yolopoint_ros.ros.executable import message_class
from yolopoint_ros.tools import kitti_to_bag

RECORDER = [sys.executable, "-m", "yolopoint_ros.ros.bag_recorder"]
FRAMES = 20


def wait_until(condition, what: str, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"waited {timeout_s} s for {what}"
        time.sleep(0.05)


class Publisher:
    """A publisher node in its own rclpy context (no spinning needed to publish)."""

    def __init__(self, topic: str, msgtype: str, qos: QoSProfile):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("bag_recorder_test_publisher", context=self.context)
        self.msg_class = message_class(msgtype)
        self.publisher = self.node.create_publisher(self.msg_class, topic, qos)

    def wait_for_subscriber(self) -> None:
        wait_until(lambda: self.publisher.get_subscription_count() > 0, "bag_recorder to subscribe")
        time.sleep(1.0)  # the subscriber has matched us some time after we saw it

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


class Stream(threading.Thread):
    """Publishes make(i) at `hz` until stopped; `sent` counts what was published."""

    def __init__(self, publisher: Publisher, make, hz: float = 50.0):
        super().__init__(daemon=True)
        self.publisher, self.make, self.period = publisher, make, 1.0 / hz
        self.sent = 0
        self.halt = threading.Event()
        self.start()

    def run(self) -> None:
        while not self.halt.wait(self.period):
            self.publisher.publisher.publish(self.make(self.sent))
            self.sent += 1

    def stop(self) -> None:
        """Stop publishing once every subscriber has acknowledged what was sent."""
        self.halt.set()
        self.join(timeout=5)
        assert self.publisher.publisher.wait_for_all_acked(Duration(seconds=10))


def record(out: Path, topics: list[str], *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*RECORDER, str(out), "--topics", *topics, *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def said(proc: subprocess.Popen, timeout_s: float = 15.0) -> str:
    """The next line `proc` writes to stderr; fails the test when it says nothing for timeout_s."""
    ready, _, _ = select.select([proc.stderr], [], [], timeout_s)
    assert ready, f"{proc.args[2]} said nothing for {timeout_s} s"
    return proc.stderr.readline()


def finish(proc: subprocess.Popen, signum: int = signal.SIGINT, timeout_s: float = 20.0) -> tuple[int, str, str]:
    proc.send_signal(signum)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    finally:
        proc.kill()
    return proc.returncode, out, err


def topic_types(bag: Path) -> dict[str, str]:
    with BagReader(bag) as reader:
        return {topic: info.msgtype for topic, info in reader.topics.items()}


def read_back(bag: Path) -> dict[str, list[bytes]]:
    with BagReader(bag) as reader:
        data: dict[str, list[bytes]] = {t: [] for t in reader.topics}
        for msg in reader.messages():
            data[msg.topic].append(msg.data)
        return data


def mcap_counts(bag: Path) -> Counter[str]:
    """Messages per topic as the independent `mcap` reader sees the bag's file."""
    (file,) = bag.glob("*.mcap")
    with file.open("rb") as stream:
        return Counter(channel.topic for _, channel, _ in make_reader(stream).iter_messages())


def string_publisher(topic: str, latched: bool = False) -> Publisher:
    durability = DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=durability)
    return Publisher(topic, "std_msgs/msg/String", qos)


@pytest.fixture(scope="module")
def kitti_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    seq = write_tiny_kitti(tmp_path_factory.mktemp("kitti"), frames=FRAMES)
    out = tmp_path_factory.mktemp("bags") / "seq00"
    assert kitti_to_bag.main([str(seq), str(out), "--cameras", "both"]) == 0
    return out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_records_every_message_bag_player_replays(kitti_bag: Path, tmp_path: Path, storage: str) -> None:
    played = read_back(kitti_bag)
    out = tmp_path / "recorded"
    recorder = record(out, sorted(played), "--storage", storage)
    try:
        player = subprocess.run(
            [*PLAYER, str(kitti_bag), "--wait-for-subscribers", "--rate", "4", "--no-clock"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert player.returncode == 0, player.stderr
        time.sleep(1.0)  # every message was acknowledged before the player exited; let the recorder write them
    finally:
        rc, stdout, stderr = finish(recorder)
    assert rc == 0, stderr
    expected = {topic: len(msgs) for topic, msgs in played.items()}
    assert printed_counts(player.stdout) == expected
    assert printed_counts(stdout) == expected
    assert out.is_dir() and not list(tmp_path.glob(".recorded.*.partial"))
    recorded = read_back(out)
    for topic, msgs in played.items():
        assert same_cdr(recorded[topic], msgs), topic
    odometry = deserialize(recorded[GROUND_TRUTH_TOPIC][-1], "nav_msgs/msg/Odometry")
    assert odometry.header.frame_id == "world" and odometry.pose.pose.position.z > 0
    assert topic_types(out) == topic_types(kitti_bag)
    with BagReader(out) as reader:
        assert not any(info.transient_local for info in reader.topics.values())
    if storage == "mcap":
        assert mcap_counts(out) == expected
    else:
        assert list(out.glob("*.db3")) and not list(out.glob("*.mcap"))


def test_sigterm_completes_the_bag_and_sigkill_leaves_nothing_at_out(tmp_path: Path) -> None:
    chatter = string_publisher("/chatter")
    String = chatter.msg_class
    try:
        out = tmp_path / "talk"
        recorder = record(out, ["/chatter"])
        chatter.wait_for_subscriber()
        stream = Stream(chatter, lambda i: String(data=f"hello {i}"))
        time.sleep(1.0)
        stream.stop()
        rc, stdout, stderr = finish(recorder, signal.SIGTERM)
        assert rc == 0, stderr
        assert printed_counts(stdout) == {"/chatter": stream.sent} and stream.sent > 10
        texts = [deserialize(data, "std_msgs/msg/String").data for data in read_back(out)["/chatter"]]
        assert texts == [f"hello {i}" for i in range(stream.sent)]
        assert mcap_counts(out) == {"/chatter": stream.sent}

        killed = tmp_path / "killed"
        recorder = record(killed, ["/chatter"])
        wait_until(lambda: chatter.publisher.get_subscription_count() == 0, "the first recorder to leave")
        chatter.wait_for_subscriber()
        stream = Stream(chatter, lambda i: String(data=f"again {i}"))
        time.sleep(0.5)
        stream.stop()
        recorder.kill()
        recorder.wait(timeout=10)
        assert not killed.exists()
        (partial,) = tmp_path.glob(".killed.*.partial")  # the killed recorder's bag, out of the way

        rerun = subprocess.run([*RECORDER, str(killed), "--topics", "/chatter", "--duration", "1"],
                               capture_output=True, text=True, timeout=30)  # fmt: skip
        assert rerun.returncode == 0, rerun.stderr
        assert not partial.exists() and not list(tmp_path.glob(".killed.*.partial"))
        with BagReader(killed) as reader:  # a complete bag (whether it saw /chatter within 1 s or not)
            assert reader.message_count == 0
    finally:
        chatter.close()


def test_latched_message_sent_before_recording_is_recorded_and_stored_as_transient_local(tmp_path: Path) -> None:
    latched = string_publisher("/yolopoint_vo/class_names", latched=True)
    try:
        latched.publisher.publish(latched.msg_class(data='["car", "person"]'))
        out = tmp_path / "latched"
        recorder = record(out, ["/yolopoint_vo/class_names"])
        line = said(recorder)
        time.sleep(1.0)  # the latched history comes once the subscription has matched
        rc, stdout, stderr = finish(recorder)
        assert rc == 0, stderr
        assert line == (
            "bag_recorder: recording /yolopoint_vo/class_names (std_msgs/msg/String, reliable, transient_local)\n"
        )
    finally:
        latched.close()
    with BagReader(out) as reader:
        assert reader.topics["/yolopoint_vo/class_names"].transient_local
    (data,) = read_back(out)["/yolopoint_vo/class_names"]
    assert deserialize(data, "std_msgs/msg/String").data == '["car", "person"]'


def test_tf_and_detections_2d_streams_are_recorded_and_read_back(tmp_path: Path) -> None:
    """The types built into the venv (tf2_msgs, vision_msgs) record and read back like the common ones."""
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    tf = Publisher("/tf", "tf2_msgs/msg/TFMessage", qos)
    boxes = Publisher("/yolopoint_vo/detections_2d", "vision_msgs/msg/Detection2DArray", qos)
    TransformStamped = message_class("geometry_msgs/msg/TransformStamped")
    Detection2D = message_class("vision_msgs/msg/Detection2D")

    def transforms(i: int) -> object:
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = "odom", "base_link"
        t.header.stamp.sec = i
        t.transform.translation.x = 0.5 * i
        t.transform.rotation.w = 1.0
        return tf.msg_class(transforms=[t])

    def detections(i: int) -> object:
        box = Detection2D(id=f"car {i}")
        box.bbox.size_x = float(i)
        return boxes.msg_class(detections=[box])

    try:
        out = tmp_path / "tf"
        recorder = record(out, ["/tf", "/yolopoint_vo/detections_2d"])
        tf.wait_for_subscriber()
        boxes.wait_for_subscriber()
        streams = [Stream(tf, transforms), Stream(boxes, detections, hz=20.0)]
        time.sleep(1.0)
        for stream in streams:
            stream.stop()
        rc, stdout, stderr = finish(recorder)
        assert rc == 0, stderr
    finally:
        tf.close()
        boxes.close()
    sent = {"/tf": streams[0].sent, "/yolopoint_vo/detections_2d": streams[1].sent}
    assert printed_counts(stdout) == sent and min(sent.values()) > 5
    assert mcap_counts(out) == sent
    recorded = read_back(out)
    tfs = [deserialize(data, "tf2_msgs/msg/TFMessage").transforms[0] for data in recorded["/tf"]]
    assert [(t.child_frame_id, t.transform.translation.x) for t in tfs] == [
        ("base_link", 0.5 * i) for i in range(sent["/tf"])
    ]
    arrays = [deserialize(d, "vision_msgs/msg/Detection2DArray") for d in recorded["/yolopoint_vo/detections_2d"]]
    assert [(a.detections[0].id, a.detections[0].bbox.size_x) for a in arrays] == [
        (f"car {i}", float(i)) for i in range(sent["/yolopoint_vo/detections_2d"])
    ]


def test_unrecordable_type_is_refused_naming_it_and_nothing_is_written(tmp_path: Path) -> None:
    goals = Publisher("/goals", "nav_msgs/msg/Goals", QoSProfile(depth=10))  # rclpy knows it, rosbags does not
    try:
        out = tmp_path / "goals"
        proc = subprocess.run([*RECORDER, str(out), "--topics", "/goals", "--duration", "20"],
                              capture_output=True, text=True, timeout=30)  # fmt: skip
        assert proc.returncode == 2, proc.stderr
        assert "/goals" in proc.stderr and "nav_msgs/msg/Goals" in proc.stderr and "leave /goals out" in proc.stderr
        assert "was not written" in proc.stderr
        assert not out.exists() and not list(tmp_path.glob(".goals.*.partial"))
    finally:
        goals.close()


def test_unrecordable_type_appearing_later_stops_the_recording_and_keeps_what_was_recorded(tmp_path: Path) -> None:
    chatter = string_publisher("/chatter")
    out = tmp_path / "kept"
    recorder = record(out, ["/chatter", "/goals"])
    try:
        chatter.wait_for_subscriber()
        stream = Stream(chatter, lambda i: chatter.msg_class(data=f"hello {i}"))
        time.sleep(0.5)
        goals = Publisher("/goals", "nav_msgs/msg/Goals", QoSProfile(depth=10))
        try:
            _, stderr = recorder.communicate(timeout=20)
        finally:
            goals.close()
            stream.stop()
    finally:
        recorder.kill()
        chatter.close()
    assert recorder.returncode == 2, stderr
    assert "nav_msgs/msg/Goals" in stderr and f"what was recorded before is in {out}" in stderr
    texts = [deserialize(data, "std_msgs/msg/String").data for data in read_back(out)["/chatter"]]
    assert 0 < len(texts) <= stream.sent and texts == [f"hello {i}" for i in range(len(texts))]


def test_bad_arguments_are_refused_naming_them(tmp_path: Path) -> None:
    for args, needle in [
        ([str(tmp_path / "a"), "--topics", "/camera image"], "'/camera image': not a valid ROS topic name"),
        ([str(tmp_path / "a"), "--topics", "/a", "--storage", "bag"], "--storage"),
        ([str(tmp_path / "a"), "--topics", "/a", "--duration", "0"], "--duration"),
        ([str(tmp_path), "--topics", "/a"], f"{tmp_path} exists"),
    ]:
        proc = subprocess.run([*RECORDER, *args], capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2, (args, proc.stderr)
        assert needle in proc.stderr, proc.stderr
        assert not (tmp_path / "a").exists()
