"""tf2_msgs and vision_msgs, whether built by the install step or from a ROS install: the type hashes a real
ROS peer expects, rclpy's CDR byte-identical to our bags', and a Detection2DArray between two processes."""

import importlib
import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message

from yolopoint_ros.data.bag import STORAGES, TYPESTORE, BagReader, BagWriter
from yolopoint_ros.interfaces import INTERFACE_PACKAGES, msg_definitions

# The RIHS01 hashes of the unmodified upstream packages (tf2_msgs 0.36, vision_msgs 4.1.1).
UPSTREAM_RIHS01 = {
    "tf2_msgs/msg/TFMessage": "e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "vision_msgs/msg/Detection2DArray": "214274120007f4a683866481336b70310268cfa107aebe9d594a6acf75bda968",
    "vision_msgs/msg/Detection2D": "0d12b69df5c593b3455b7346fac8205437a7d4bcb09b9e0e0b2dde787ded38ea",
    "vision_msgs/msg/BoundingBox2D": "008eacbb0cf8f26e83795547bed013eec3675485ef386ec056d80eaaf1c1ce2f",
    "vision_msgs/msg/Pose2D": "b0b5d1d7b4c20dd4fcde3ed1d4b289a919290572007d67a97043814db25d3648",
    "vision_msgs/msg/Point2D": "eab0e83f44ab4de92ceaf76dd7d0e7638f2bdd1d16ffbe16c7a136c48e407247",
    "vision_msgs/msg/ObjectHypothesis": "51da43cec11c01957a64d1e05a24acd18aae7745ec30b74348ad5f6d634f7f90",
    "vision_msgs/msg/ObjectHypothesisWithPose": "41c12344c0396c48b81df12467c192d99b2a0eb1463c5c37194e4223251c80bc",
}
TIMEOUT_S = 20.0

# Publishes the Detection2DArray whose CDR bytes come on stdin, every 50 ms, until terminated.
PUBLISHER = """
import sys
import rclpy
from rclpy.serialization import deserialize_message
from vision_msgs.msg import Detection2DArray
msg = deserialize_message(sys.stdin.buffer.read(), Detection2DArray)
rclpy.init()
node = rclpy.create_node("detections_publisher")
publisher = node.create_publisher(Detection2DArray, "detections_2d", 10)
node.create_timer(0.05, lambda: publisher.publish(msg))
rclpy.spin(node)
"""


def rclpy_type(msgtype: str) -> type:
    """'vision_msgs/msg/Detection2D' -> the rclpy message class."""
    module, name = msgtype.rsplit("/", 1)
    return getattr(importlib.import_module(module.replace("/", ".")), name)


def install_prefix(package: str) -> Path:
    """The install prefix of an interface package: <prefix>/lib/python3.X/site-packages/<package>/__init__.py."""
    return Path(importlib.import_module(package).__file__).parents[4]


def header(msg: Callable[[str], type], frame_id: str) -> object:
    time_ = msg("builtin_interfaces/msg/Time")(sec=1_700_000_000, nanosec=123_456_789)
    return msg("std_msgs/msg/Header")(stamp=time_, frame_id=frame_id)


def detection_array(msg: Callable[[str], type]) -> object:
    """A Detection2DArray of two detections, built from `msg`'s classes (rclpy's or the bag typestore's)."""
    def hypothesis(class_id: str, score: float, x: float) -> object:
        point = msg("geometry_msgs/msg/Point")(x=x, y=-0.5, z=12.25)
        orientation = msg("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0)
        pose = msg("geometry_msgs/msg/PoseWithCovariance")(
            pose=msg("geometry_msgs/msg/Pose")(position=point, orientation=orientation),
            covariance=np.arange(36, dtype=np.float64) / 8)
        return msg("vision_msgs/msg/ObjectHypothesisWithPose")(
            hypothesis=msg("vision_msgs/msg/ObjectHypothesis")(class_id=class_id, score=score), pose=pose)

    def detection(results: list, u: float, id_: str) -> object:
        center = msg("vision_msgs/msg/Pose2D")(position=msg("vision_msgs/msg/Point2D")(x=u, y=87.5), theta=0.125)
        bbox = msg("vision_msgs/msg/BoundingBox2D")(center=center, size_x=41.0, size_y=23.5)
        return msg("vision_msgs/msg/Detection2D")(header=header(msg, "camera_color_left"), results=results,
                                                  bbox=bbox, id=id_)

    detections = [detection([hypothesis("car", 0.875, 1.5), hypothesis("van", 0.0625, 1.75)], 312.5, "7"),
                  detection([hypothesis("pedestrian", 0.5, -3.0)], 40.0, "")]
    return msg("vision_msgs/msg/Detection2DArray")(header=header(msg, "camera_color_left"), detections=detections)


def tf_message(msg: Callable[[str], type]) -> object:
    """A TFMessage of odom -> base_link and base_link -> camera, built from `msg`'s classes."""
    def transform(parent: str, child: str, x: float) -> object:
        transform_ = msg("geometry_msgs/msg/Transform")(
            translation=msg("geometry_msgs/msg/Vector3")(x=x, y=0.25, z=-1.5),
            rotation=msg("geometry_msgs/msg/Quaternion")(x=0.5, y=-0.5, z=0.5, w=-0.5))
        return msg("geometry_msgs/msg/TransformStamped")(header=header(msg, parent), child_frame_id=child,
                                                         transform=transform_)

    return msg("tf2_msgs/msg/TFMessage")(transforms=[transform("odom", "base_link", 3.5),
                                                     transform("base_link", "camera_gray_left", 0.0)])


def test_every_defined_type_has_the_upstream_type_hash_in_the_install_and_in_the_bag_typestore():
    defined = {msgtype for package in INTERFACE_PACKAGES for msgtype in msg_definitions(package)}
    assert defined == set(UPSTREAM_RIHS01)
    for msgtype, expected in UPSTREAM_RIHS01.items():
        package, _, name = msgtype.split("/")
        description = install_prefix(package) / "share" / package / "msg" / f"{name}.json"
        assert json.loads(description.read_text())["type_hashes"][0]["hash_string"] == f"RIHS01_{expected}", (
            f"{description}: {msgtype} would not match a real ROS peer")
        assert TYPESTORE.hash_rihs01(msgtype) == f"RIHS01_{expected}", msgtype


@pytest.mark.parametrize("build", [detection_array, tf_message])
def test_rclpy_and_the_bag_typestore_serialize_the_same_cdr(build):
    wire_msg, bag_msg = build(rclpy_type), build(TYPESTORE.types.__getitem__)
    msgtype = bag_msg.__msgtype__
    wire, bag = bytes(serialize_message(wire_msg)), bytes(TYPESTORE.serialize_cdr(bag_msg, msgtype))
    # Byte for byte, except the alignment padding: Fast CDR leaves it uninitialised, rosbags writes zeros.
    assert len(wire) == len(bag)
    assert all(w == b or b == 0 for w, b in zip(wire, bag, strict=True))
    assert bytes(TYPESTORE.serialize_cdr(TYPESTORE.deserialize_cdr(wire, msgtype), msgtype)) == bag
    assert deserialize_message(bag, type(wire_msg)) == wire_msg


@pytest.mark.parametrize("storage", STORAGES)
def test_a_bag_of_detection_arrays_and_tf_is_written_and_read_back(tmp_path, storage):
    builders = {"/yolopoint_vo/detections_2d": detection_array, "/tf": tf_message}
    with BagWriter(tmp_path / "bag", storage) as writer:
        for topic, build in builders.items():
            writer.write(topic, 1_000, build(TYPESTORE.types.__getitem__))
    with BagReader(tmp_path / "bag") as reader:
        stored = list(reader.messages())
    assert sorted(m.topic for m in stored) == sorted(builders)
    for record in stored:  # what `ros2 bag play` would publish, read by rclpy as the type the bag names
        assert deserialize_message(record.data, rclpy_type(record.msgtype)) == builders[record.topic](rclpy_type)


def test_a_detection_array_published_by_another_process_arrives_intact():
    sent = detection_array(rclpy_type)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("detections_subscriber", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    received = []
    node.create_subscription(type(sent), "detections_2d", received.append, 10)
    publisher = subprocess.Popen([sys.executable, "-c", PUBLISHER], stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        publisher.stdin.write(serialize_message(sent))
        publisher.stdin.close()
        deadline = time.monotonic() + TIMEOUT_S
        while not received and time.monotonic() < deadline and publisher.poll() is None:
            executor.spin_once(timeout_sec=0.1)
        exited = "" if publisher.poll() is None else f"; the publisher exited: {publisher.stderr.read().decode()}"
        assert received, f"no Detection2DArray within {TIMEOUT_S} s{exited}"
        assert received[0] == sent
    finally:
        publisher.terminate()
        publisher.wait(timeout=10)
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
