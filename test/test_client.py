"""The subscriber client: every output message of vo_node -> numpy -> message, with the topic API's layout."""

import numpy as np
import pytest
from sensor_msgs.msg import PointField
from std_msgs.msg import Header
from vision_msgs.msg import Detection2D, Detection2DArray

from yolopoint_ros.errors import InputError
from yolopoint_ros.features.base import Features
from yolopoint_ros.ros.client import (
    Detections,
    Keypoints,
    Landmarks,
    detections_from_detection2d_array,
    detections_from_msg,
    detections_to_detection2d_array,
    detections_to_msg,
    keypoints_from_msg,
    keypoints_to_msg,
    landmarks_from_msg,
    landmarks_to_msg,
)
from yolopoint_ros.ros.conversions import structured_to_pointcloud2

CLASS_NAMES = ("Pedestrian", "Car", "Truck")
RNG = np.random.default_rng(0)


def header() -> Header:
    h = Header(frame_id="camera_optical_frame")
    h.stamp.sec, h.stamp.nanosec = 12, 345
    return h


def detections() -> Detections:
    return Detections(np.array([[1.5, 2.0, 30.25, 40.0], [5.0, 6.0, 7.0, 8.0]], np.float32),
                      np.array([0.9, 0.5], np.float32), np.array([1, 0], np.int32), np.array([True, False]))


def assert_same(a, b) -> None:
    for name in a.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_keypoints_round_trip_with_the_topic_api_fields():
    keypoints = Keypoints(RNG.uniform(0, 100, (5, 2)).astype(np.float32), RNG.uniform(size=5).astype(np.float32),
                          np.arange(5, dtype=np.int32), RNG.normal(size=(5, 64)).astype(np.float32))
    msg = keypoints_to_msg(keypoints, header())
    assert [(f.name, f.datatype, f.count) for f in msg.fields] == [
        ("u", PointField.FLOAT32, 1), ("v", PointField.FLOAT32, 1), ("score", PointField.FLOAT32, 1),
        ("track_id", PointField.INT32, 1), ("descriptor", PointField.FLOAT32, 64)]
    assert msg.header.frame_id == "camera_optical_frame" and msg.width == 5
    assert_same(keypoints_from_msg(msg), keypoints)


def test_binary_descriptors_become_bits_whose_squared_distance_is_the_hamming_distance():
    features = Features(RNG.uniform(0, 100, (5, 2)).astype(np.float32), RNG.uniform(size=5).astype(np.float32),
                        RNG.integers(0, 256, (5, 32), dtype=np.uint8), np.zeros((0, 6), np.float32), binary=True)
    back = keypoints_from_msg(keypoints_to_msg(Keypoints.from_features(features, np.arange(5, dtype=np.int32)),
                                               header()))
    assert back.descriptors.shape == (5, 256)
    hamming = int(np.unpackbits(features.descriptors[0] ^ features.descriptors[1]).sum())
    assert np.sum((back.descriptors[0] - back.descriptors[1]) ** 2) == hamming


def test_landmarks_round_trip_with_the_topic_api_fields():
    landmarks = Landmarks(RNG.normal(size=(4, 3)).astype(np.float32), np.array([3, 9, 11, 12], np.int32),
                          np.array([True, False, True, True]), RNG.normal(size=(4, 256)).astype(np.float32))
    msg = landmarks_to_msg(landmarks, header())
    assert [(f.name, f.datatype, f.count) for f in msg.fields] == [
        ("x", PointField.FLOAT32, 1), ("y", PointField.FLOAT32, 1), ("z", PointField.FLOAT32, 1),
        ("track_id", PointField.INT32, 1), ("inlier", PointField.UINT8, 1), ("descriptor", PointField.FLOAT32, 256)]
    assert_same(landmarks_from_msg(msg), landmarks)
    empty = Landmarks(np.zeros((0, 3), np.float32), np.zeros(0, np.int32), np.zeros(0, bool),
                      np.zeros((0, 64), np.float32))
    assert_same(landmarks_from_msg(landmarks_to_msg(empty, header())), empty)


def test_detections_table_round_trips():
    msg = detections_to_msg(detections(), header())
    assert [f.name for f in msg.fields] == ["x_min", "y_min", "x_max", "y_max", "score", "class_id", "dynamic"]
    assert_same(detections_from_msg(msg), detections())


def test_detection2d_array_holds_class_names_scores_and_pixel_boxes_and_round_trips():
    msg = detections_to_detection2d_array(detections(), CLASS_NAMES, header())
    assert isinstance(msg, Detection2DArray) and len(msg.detections) == 2
    first = msg.detections[0]
    assert first.header.stamp.sec == 12 and first.header.frame_id == "camera_optical_frame"
    assert first.results[0].hypothesis.class_id == "Car"
    assert first.results[0].hypothesis.score == pytest.approx(0.9)
    assert (first.bbox.center.position.x, first.bbox.center.position.y) == (15.875, 21.0)
    assert (first.bbox.size_x, first.bbox.size_y) == (28.75, 38.0)
    back = detections_from_detection2d_array(msg, CLASS_NAMES, dynamic_classes=("Car",))
    assert_same(back, detections())


def test_messages_that_are_not_ours_are_refused_naming_the_missing_fields():
    other = np.zeros(3, [("x", "<f4"), ("y", "<f4")])
    with pytest.raises(InputError, match=r"lacking \['z', 'track_id', 'inlier', 'descriptor'\].*~/landmarks"):
        landmarks_from_msg(structured_to_pointcloud2(other))
    with pytest.raises(InputError, match="u.*~/keypoints"):
        keypoints_from_msg(structured_to_pointcloud2(other))
    unknown = detections_to_detection2d_array(detections(), ("Dog", "Cat"), header())
    with pytest.raises(InputError, match="'Cat' is not in class_names"):
        detections_from_detection2d_array(unknown, CLASS_NAMES)
    with pytest.raises(InputError, match="no results"):
        detections_from_detection2d_array(Detection2DArray(detections=[Detection2D()]), CLASS_NAMES)
