"""For the end-to-end replay tests: a synthetic KITTI bag, a client process-side collector of topics, and vo_node
fed by bag_player (KITTI settings, bundled YOLOPoint), as separate processes over DDS."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy

from yolopoint_ros.tools.demo import CAMERA_TOPICS, NODE_INPUTS

CONFIG = Path(__file__).resolve().parents[1] / "config"
NODE = "/yolopoint_vo"
TOOL = [sys.executable, "-m"]
RELIABLE = QoSProfile(depth=100)
LATCHED = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.RELIABLE, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)


def synthetic_bag(folder: Path, frames: int, seed: int, *synth_args: str) -> tuple[Path, Path]:
    """(the sequence folder, its bag): kitti_synth urban at 640×192 (plus `synth_args`), then kitti_to_bag."""
    world = folder / "kitti"
    subprocess.run([*TOOL, "yolopoint_ros.tools.kitti_synth", str(world), "--frames", str(frames), "--seed", str(seed),
                    "--scenario", "urban", "--size", "640x192", *synth_args], check=True, capture_output=True)
    return world / "sequences" / "00", to_bag(world / "sequences" / "00", folder / "bag")


def to_bag(sequence: Path, bag: Path, *args: str) -> Path:
    subprocess.run([*TOOL, "yolopoint_ros.tools.kitti_to_bag", str(sequence), str(bag), *args], check=True,
                   capture_output=True)
    return bag


class TopicCollector:
    """An rclpy node of its own context, spinning in a thread, that keeps every message of the topics asked."""

    def __init__(self, name: str):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.received: dict[str, list] = defaultdict(list)
        self.lock = threading.Lock()
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._spinner = threading.Thread(target=self.executor.spin, daemon=True)
        self._spinner.start()

    def collect(self, topic: str, kind, qos: QoSProfile = RELIABLE) -> None:
        def store(msg) -> None:
            with self.lock:
                self.received[topic].append(msg)
        self.node.create_subscription(kind, topic, store, qos)

    def messages(self) -> dict[str, list]:
        with self.lock:
            return {topic: list(messages) for topic, messages in self.received.items()}

    def count(self, topic: str) -> int:
        with self.lock:
            return len(self.received[topic])

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
        self._spinner.join(timeout=5)


def start_vo_node(log_path: Path, *params: str) -> subprocess.Popen:
    """vo_node with config/vo.yaml + kitti.yaml, the KITTI topics remapped, and `params` (name:=value)."""
    remaps = [a for name, topic in zip(NODE_INPUTS, CAMERA_TOPICS, strict=True) for a in ("-r", f"{name}:={topic}")]
    command = [*TOOL, "yolopoint_ros.ros.vo_node", "--ros-args", "--params-file", str(CONFIG / "vo.yaml"),
               "--params-file", str(CONFIG / "kitti.yaml"), "-p", "yolopoint.backend:=eager",
               *[a for p in params for a in ("-p", p)], *remaps]
    with open(log_path, "w") as log:
        return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"))


def play_and_wait(bag: Path, collector: TopicCollector, frames: int, topics: tuple[str, ...] = CAMERA_TOPICS) -> None:
    """bag_player of `topics` (waits for vo_node's subscriptions, then at 0.3× speed, 3.3 frames/s: the node takes
    about 140 ms a frame at 640×192 on 2 cores, so none is dropped) and the wait for its `frames` odometry."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and collector.node.count_publishers(f"{NODE}/odometry") == 0:
        time.sleep(0.1)  # the collector hears the node before the first frame is sent
    subprocess.run([*TOOL, "yolopoint_ros.ros.bag_player", str(bag), "--rate", "0.3", "--topics", *topics,
                    "--wait-for-subscribers"], check=True, timeout=180)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and collector.count(f"{NODE}/odometry") < frames:
        time.sleep(0.2)
    time.sleep(0.5)  # the last frame's other topics


def stop(process: subprocess.Popen) -> int:
    process.send_signal(signal.SIGINT)
    return process.wait(timeout=30)
