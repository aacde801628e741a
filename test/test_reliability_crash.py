"""Crashes and damaged files lose nothing that was finished: SIGKILL of vo_node and kitti_to_bag, a truncated
bag replayed by bag_player, a truncated PNG under vo_offline."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import test_vo_node
from test_bag import write_truncated_image_bag
from test_bag_player import Recorder, printed_counts, run_player, same_cdr
from test_vo_node import STEP_M, Stamps, VoNodeProcess, render, wait_for
from wall_world import write_wall_sequence

from yolopoint_ros.data.bag import BagReader
from yolopoint_ros.data.kitti import KittiWriter
from yolopoint_ros.data.poses import read_poses
from yolopoint_ros.errors import BagError
from yolopoint_ros.tools import vo_offline

ros_client = test_vo_node.client  # the module-scoped rclpy client node fixture, under its own name here


def test_sigkill_of_vo_node_keeps_a_valid_trajectory_line_for_every_published_frame(ros_client, tmp_path):
    trajectory = tmp_path / "trajectory.txt"
    node = VoNodeProcess(ros_client, "killed", tmp_path / "killed.log", [f"trajectory_file:={trajectory}"])
    node.wait_until_connected(("image", "camera_info", "right/image", "right/camera_info"))
    stamps, stop = Stamps(), threading.Event()
    images = [(render(0.0, STEP_M * i), render(test_vo_node.BASELINE, STEP_M * i)) for i in range(40)]

    def stream() -> None:
        # 20 Hz, faster than a loaded machine processes stereo: the kill lands mid-frame at some point.
        for i in range(len(images)):
            if stop.is_set():
                return
            node.send(stamps(), STEP_M * i)
            time.sleep(0.05)

    sender = threading.Thread(target=stream, daemon=True)
    sender.start()
    try:
        wait_for(lambda: len(node.received["odometry"]) >= 10, what=f"10 odometry messages ({node.log_text()})")
    finally:
        node.process.send_signal(signal.SIGKILL)
        node.process.wait(timeout=30)
        stop.set()
        sender.join(timeout=10)
        node._log.close()
    assert node.process.returncode == -signal.SIGKILL
    time.sleep(0.5)  # messages already on the wire may still be delivered
    with node.lock:
        received = list(node.received["odometry"])
    poses = read_poses(trajectory)  # every line is a complete, finite KITTI pose
    # The pose is on disk before ~/odometry announces the frame: at least one line per message received.
    assert len(poses) >= len(received) >= 10
    # ... and line i is the pose of message i (KITTI camera z = REP-103 x).
    np.testing.assert_allclose(poses[: len(received), 2, 3], [m.pose.pose.position.x for m in received],
                               atol=1e-6)


def write_large_sequence(root: Path, frames: int) -> Path:
    """A long gray stereo sequence made fast: one pair of PNGs, hard-linked for every frame."""
    writer = KittiWriter(root, "00")
    P0 = np.array([[300.0, 0, 160, 0], [0, 300.0, 120, 0], [0, 0, 1, 0]])
    P1 = P0.copy()
    P1[0, 3] = -150.0
    writer.write_calib({"P0": P0, "P1": P1})
    writer.write_times(np.arange(frames) * 0.1)
    first = [writer.write_image(0, cam, render(0.5 * cam, 0.0)) for cam in (0, 1)]
    for source in first:
        for i in range(1, frames):
            os.link(source, source.with_name(f"{i:06d}.png"))
    return writer.path


def test_sigkill_of_kitti_to_bag_mid_write_leaves_no_bag_at_the_target(tmp_path):
    sequence = write_large_sequence(tmp_path / "kitti", 3000)
    out = tmp_path / "out.bag"
    process = subprocess.Popen([sys.executable, "-m", "yolopoint_ros.tools.kitti_to_bag", str(sequence), str(out)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=dict(os.environ))

    def writing() -> bool:
        assert process.poll() is None, process.communicate()
        return any(f.stat().st_size > 2**20 for f in tmp_path.glob(".out.bag.*.partial/*/*.mcap"))

    try:
        wait_for(writing, what="kitti_to_bag to have written 1 MiB", timeout_s=60)
    finally:
        process.send_signal(signal.SIGKILL)
        process.communicate(timeout=30)
    assert process.returncode == -signal.SIGKILL
    assert not out.exists()  # the partial bag sits under a hidden temporary name only
    # A new run is not disturbed by the leftover and writes a complete bag.
    rerun = subprocess.run([sys.executable, "-m", "yolopoint_ros.tools.kitti_to_bag", str(sequence), str(out),
                            "--frames", "0:20"], capture_output=True, text=True, timeout=120, env=dict(os.environ))
    assert rerun.returncode == 0, rerun.stderr
    with BagReader(out) as reader:
        assert reader.topics["/kitti/camera_gray_left/image_raw"].message_count == 20
    assert not list(tmp_path.glob(".out.bag.*.partial"))  # the killed writer's leftover is cleaned up


def test_truncated_bag_player_publishes_every_readable_message_then_fails_naming_the_bag(tmp_path):
    bag = tmp_path / "cut"
    written = write_truncated_image_bag(bag)
    readable = []
    with BagReader(bag) as reader, pytest.raises(BagError):
        readable.extend(msg.data for msg in reader.messages())
    assert 0 < len(readable) < len(written)
    recorder = Recorder({"/camera/image_raw": "sensor_msgs/msg/Image"})
    try:
        rc, out, err = run_player([str(bag), "--wait-for-subscribers", "--rate", "20"], recorder)
        wait_for(lambda: recorder.count("/camera/image_raw") >= len(readable), what="every readable image")
        assert rc == 1
        assert f"bag_player: error: {bag}: bag is truncated or corrupt" in err
        assert printed_counts(out)["/camera/image_raw"] == len(readable)
        assert same_cdr(recorder.received["/camera/image_raw"], readable)
    finally:
        recorder.close()


@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_vo_offline_stops_at_a_damaged_png_with_a_dataset_error_and_a_valid_trajectory(tmp_path, capsys, damage):
    sequence = write_wall_sequence(tmp_path / "kitti", 10)
    png = sequence / "image_0" / "000006.png"
    data = png.read_bytes()
    png.write_bytes(data[: len(data) // 2] if damage == "truncated" else b"\x89PNG\r\n\x1a\n" + bytes(200))
    output = tmp_path / "trajectory.txt"
    code = vo_offline.main([str(sequence), "--output", str(output), "--frontend", "orb", "--num-features", "300",
                            "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and f"vo_offline: error: {png}" in err, err
    poses = read_poses(output)  # complete lines only
    assert len(poses) == 6  # frames 0..5, finished before the damaged one
    np.testing.assert_allclose(poses[:, 0, 3], 0.1 * np.arange(6), atol=0.02)  # the wall world's 0.1 m steps

