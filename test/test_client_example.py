"""The README's subscriber example, run as its own process, decodes messages this process publishes over DDS."""

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from yolopoint_ros.ros.client import Keypoints, Landmarks, keypoints_to_msg, landmarks_to_msg

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_example() -> str:
    match = re.search(r"<!-- subscriber-example -->\n```python\n(.*?)```", README.read_text(), re.S)
    assert match, "README.md lost its subscriber example"
    return match.group(1)


def test_readme_subscriber_example_prints_what_was_published(tmp_path):
    script = tmp_path / "backend.py"
    script.write_text(readme_example())
    backend = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("example_publisher", context=context)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(backend.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        keypoints_pub = node.create_publisher(PointCloud2, "/yolopoint_vo/keypoints", 10)
        landmarks_pub = node.create_publisher(PointCloud2, "/yolopoint_vo/landmarks", 10)
        rng = np.random.default_rng(0)
        keypoints = Keypoints(rng.uniform(0, 600, (40, 2)).astype(np.float32), np.ones(40, np.float32),
                              np.arange(40, dtype=np.int32), rng.normal(size=(40, 64)).astype(np.float32))
        points = np.column_stack([rng.normal(size=(25, 2)), np.full(25, 12.0)]).astype(np.float32)
        landmarks = Landmarks(points, np.arange(25, dtype=np.int32), np.arange(25) < 20, keypoints.descriptors[:25])
        header = Header(frame_id="camera")
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (keypoints_pub.get_subscription_count()
                                                   and landmarks_pub.get_subscription_count()):
            time.sleep(0.05)
        keypoints_pub.publish(keypoints_to_msg(keypoints, header))
        landmarks_pub.publish(landmarks_to_msg(landmarks, header))
        while time.monotonic() < deadline and len(lines) < 2:
            time.sleep(0.05)
    finally:
        backend.send_signal(signal.SIGINT)
        code = backend.wait(timeout=15)
        reader.join(timeout=5)
        node.destroy_node()
        rclpy.shutdown(context=context)
    assert "keypoints: 40 with D = 64\n" in lines, lines
    assert "landmarks: 25, 20 inliers, median depth 12.0 m\n" in lines, lines
    assert code == 0, lines
