"""bag_player as a real process over real DDS (loopback, per-run domain): every message arrives, byte for byte."""

from __future__ import annotations

import contextlib
import re
import select
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from test_bag import FRAMES, write_image_bag, write_tiny_kitti

from yolopoint_ros.data.bag import GROUND_TRUTH_TOPIC, TYPESTORE, BagReader, BagWriter, image_topic
from yolopoint_ros.data.kitti import KITTI_EPOCH_S
from yolopoint_ros.ros.executable import message_class
from yolopoint_ros.tools import kitti_to_bag

PLAYER = [sys.executable, "-m", "yolopoint_ros.ros.bag_player"]
COUNT_LINE = re.compile(r"^  (\S+): (\d+)$", re.MULTILINE)


class Recorder:
    """A subscriber node in its own rclpy context, taking raw CDR bytes on the given topics."""

    def __init__(self, topics: dict[str, str]):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("bag_player_test_recorder", context=self.context)
        self.received: dict[str, list[bytes]] = defaultdict(list)
        self.clock_ns: list[int] = []
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, msgtype in topics.items():
            self.node.create_subscription(
                message_class(msgtype),
                topic,
                lambda data, t=topic: self.received[t].append(data),
                qos,
                raw=True,
            )
        self.node.create_subscription(
            Clock, "/clock", lambda m: self.clock_ns.append(m.clock.sec * 10**9 + m.clock.nanosec), qos
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        with contextlib.suppress(ExternalShutdownException):
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)

    def count(self, topic: str) -> int:
        return len(self.received[topic])

    def close(self) -> None:
        rclpy.shutdown(context=self.context)
        self._thread.join(timeout=5)
        self.node.destroy_node()


def run_player(args: list[str], recorder: Recorder, timeout_s: float = 30.0) -> tuple[int, str, str]:
    """Run bag_player to its end, then let the recorder drain; returns (rc, stdout, stderr)."""
    proc = subprocess.Popen([*PLAYER, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    finally:
        proc.kill()
    time.sleep(0.3)  # the last messages were acknowledged before exit; let the executor hand them over
    return proc.returncode, out, err


def same_cdr(received: list[bytes], stored: list[bytes]) -> bool:
    """Received bytes are the stored ones, up to the zero padding DDS adds to a 4-byte boundary."""
    return len(received) == len(stored) and all(
        r[: len(s)] == s and r[len(s) :] == bytes(len(r) - len(s)) and len(r) - len(s) < 4
        for r, s in zip(received, stored, strict=False)
    )


def printed_counts(stdout: str) -> dict[str, int]:
    return {topic: int(n) for topic, n in COUNT_LINE.findall(stdout)}


@pytest.fixture(scope="module")
def kitti_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    seq = write_tiny_kitti(tmp_path_factory.mktemp("kitti"))
    out = tmp_path_factory.mktemp("bags") / "seq00"
    assert kitti_to_bag.main([str(seq), str(out), "--cameras", "both"]) == 0
    return out


def bag_contents(bag: Path) -> tuple[dict[str, str], dict[str, list[bytes]]]:
    with BagReader(bag) as reader:
        data: dict[str, list[bytes]] = defaultdict(list)
        for msg in reader.messages():
            data[msg.topic].append(msg.data)
        return {t: info.msgtype for t, info in reader.topics.items()}, data


def test_every_message_of_the_bag_is_published_byte_identical_with_clock(kitti_bag: Path) -> None:
    types, data = bag_contents(kitti_bag)
    recorder = Recorder(types)
    try:
        rc, out, err = run_player([str(kitti_bag), "--wait-for-subscribers", "--rate", "2"], recorder)
        assert rc == 0, err
        assert printed_counts(out) == {t: len(msgs) for t, msgs in data.items()}
        for topic, msgs in data.items():
            assert same_cdr(recorder.received[topic], msgs), topic
        # /clock runs from the bag start to its last message (0.3 s of bag time), never backwards
        assert recorder.clock_ns and recorder.clock_ns == sorted(recorder.clock_ns)
        start_ns = round(KITTI_EPOCH_S * 1e9)  # kitti_to_bag's default epoch
        assert start_ns <= min(recorder.clock_ns) <= max(recorder.clock_ns) <= start_ns + 300_000_000
    finally:
        recorder.close()


def test_topics_selection_remap_ros_args_and_start_offset(kitti_bag: Path) -> None:
    types, data = bag_contents(kitti_bag)
    left = image_topic(0)
    recorder = Recorder({**types, "/remapped/image": types[left], "/gt": types[GROUND_TRUTH_TOPIC]})
    try:
        args = [str(kitti_bag), "--topics", left, GROUND_TRUTH_TOPIC, "--remap", f"{left}:=/remapped/image",
                "--start-offset", "0.15", "--wait-for-subscribers", "1", "--no-clock",
                "--ros-args", "-r", f"{GROUND_TRUTH_TOPIC}:=/gt"]  # fmt: skip
        rc, out, err = run_player(args, recorder)
        assert rc == 0, err
        # frames at 0.2 s and 0.3 s are at or after the offset
        assert printed_counts(out) == {left: 2, GROUND_TRUTH_TOPIC: 2}
        assert same_cdr(recorder.received["/remapped/image"], data[left][2:])
        assert same_cdr(recorder.received["/gt"], data[GROUND_TRUTH_TOPIC][2:])
        assert all(recorder.count(t) == 0 for t in types), "unselected or original names must stay silent"
        assert recorder.clock_ns == []
    finally:
        recorder.close()


def test_unknown_message_type_is_named_and_other_topics_still_play(tmp_path: Path) -> None:
    bag = tmp_path / "foreign"
    String = TYPESTORE.types["std_msgs/msg/String"]
    # in the bag typestore, but not among the Python message packages (the pip wheels lack rosbag2_interfaces)
    SplitEvent = TYPESTORE.types["rosbag2_interfaces/msg/WriteSplitEvent"]
    with BagWriter(bag, storage="sqlite3") as writer:
        for i in range(3):
            writer.write("/chatter", i * 10_000_000, String(data=f"hello {i}"))
            writer.write("/split", i * 10_000_000, SplitEvent(closed_file="a", opened_file="b", node_name="c"))
    recorder = Recorder({"/chatter": "std_msgs/msg/String"})
    try:
        rc, out, err = run_player([str(bag), "--wait-for-subscribers"], recorder)
        assert rc == 0, err
        assert "/split" in err and "rosbag2_interfaces/msg/WriteSplitEvent" in err
        assert printed_counts(out) == {"/chatter": 3}
        assert recorder.count("/chatter") == 3
    finally:
        recorder.close()


def test_sigint_stops_a_looping_player_cleanly_with_the_counts(kitti_bag: Path) -> None:
    left = image_topic(0)
    recorder = Recorder({left: "sensor_msgs/msg/Image"})
    proc = subprocess.Popen(
        [*PLAYER, str(kitti_bag), "--loop", "--rate", "4", "--topics", left, "--wait-for-subscribers"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 20
        while recorder.count(left) < 2 * FRAMES and time.monotonic() < deadline:  # at least one loop done
            time.sleep(0.05)
        assert recorder.count(left) >= 2 * FRAMES
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=15)
        assert proc.returncode == 0, err
        published = printed_counts(out)[left]
        time.sleep(0.3)
        assert published >= 2 * FRAMES
        assert recorder.count(left) == published
    finally:
        proc.kill()
        recorder.close()


def test_bad_arguments_are_refused_with_the_option_named(kitti_bag: Path) -> None:
    for args, needle in [
        (["--rate", "0"], "--rate"),
        (["--topics", "/nope"], "/nope"),
        (["--start-offset", "5"], "--start-offset"),
        (["--remap", "broken"], "FROM:=TO"),
        (["--ros-args", "-r", "broken"], "ROS arguments"),
    ]:
        proc = subprocess.run([*PLAYER, str(kitti_bag), *args], capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2, (args, proc.stderr)
        assert needle in proc.stderr


def test_truncated_bag_plays_what_is_readable_then_fails_naming_it(tmp_path: Path) -> None:
    bag = tmp_path / "cut"
    written = write_image_bag(bag, count=10, shape=(500, 1000))
    (mcap_file,) = bag.glob("*.mcap")
    with mcap_file.open("r+b") as stream:
        stream.truncate(mcap_file.stat().st_size * 2 // 3)
    proc = subprocess.run([*PLAYER, str(bag), "--rate", "50"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert str(bag) in proc.stderr and "truncated" in proc.stderr
    assert 0 < printed_counts(proc.stdout)["/camera/image_raw"] < len(written)


def test_wait_for_subscribers_names_the_topics_lacking_them_and_gives_up_after_wait_timeout(kitti_bag: Path) -> None:
    left = image_topic(0)
    recorder = Recorder({left: "sensor_msgs/msg/Image"})  # nobody listens to the ground truth
    args = [*PLAYER, str(kitti_bag), "--topics", left, GROUND_TRUTH_TOPIC, "--wait-for-subscribers"]
    try:
        started = time.monotonic()
        proc = subprocess.run([*args, "--wait-timeout", "2"], capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2, proc.stderr
        assert time.monotonic() - started < 15
        # (the image topic is named too when the player has not yet seen our subscriber: a loaded machine)
        assert "--wait-timeout 2: still no subscribers for" in proc.stderr
        assert f"{GROUND_TRUTH_TOPIC} (0 of 1 subscribers)" in proc.stderr
        assert "start their subscribers, or leave those topics out with --topics" in proc.stderr
        assert recorder.count(left) == 0

        waiting = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            lines = []
            deadline = time.monotonic() + 15
            while f"bag_player: waiting for subscribers: {GROUND_TRUTH_TOPIC} (0 of 1 subscribers)\n" not in lines:
                said_something, _, _ = select.select([waiting.stderr], [], [], max(0.0, deadline - time.monotonic()))
                assert said_something, f"bag_player waited silently (said {lines})"
                lines.append(waiting.stderr.readline())
            waiting.send_signal(signal.SIGINT)
            waiting.communicate(timeout=20)
            assert waiting.returncode == 0
            assert recorder.count(left) == 0
        finally:
            waiting.kill()
    finally:
        recorder.close()
