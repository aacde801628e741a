"""The client for subscribers: vo_node's output messages <-> numpy, in both directions.

A SLAM backend that subscribes to `~/keypoints`, `~/landmarks`, `~/detections` or `~/detections_2d` calls
`keypoints_from_msg`, `landmarks_from_msg`, `detections_from_msg` or `detections_from_detection2d_array` and
gets arrays; the node builds its messages with the `*_to_msg` functions, so both sides share one layout.
Descriptors are float32 rows: the YOLOPoint frontend's unit-norm vectors, or the bits of a binary
descriptor (ORB) unpacked to 0/1, so that the squared L2 distance of two of them is their Hamming distance.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header
from vision_msgs.msg import BoundingBox2D, Detection2D, Detection2DArray, ObjectHypothesisWithPose

from yolopoint_ros.errors import InputError
from yolopoint_ros.features.base import BOX_COLUMNS, Features
from yolopoint_ros.ros.conversions import copy_header, pointcloud2_to_structured, structured_to_pointcloud2


@dataclass(frozen=True)
class Keypoints:
    """`~/keypoints`: N static keypoints of one image."""

    uv: np.ndarray  # N×2 float32, pixels of the original image
    scores: np.ndarray  # N float32
    track_ids: np.ndarray  # N int32, stable while the keypoint is tracked
    descriptors: np.ndarray  # N×D float32

    @staticmethod
    def from_features(features: Features, track_ids: np.ndarray) -> Keypoints:
        return Keypoints(features.keypoints_px, features.scores, track_ids, float_descriptors(features))


@dataclass(frozen=True)
class Landmarks:
    """`~/landmarks`: N static keypoints triangulated this frame, in the camera (optical) frame."""

    points: np.ndarray  # N×3 float32, metres, camera frame (z forward, x right, y down)
    track_ids: np.ndarray  # N int32, the same ids as ~/keypoints
    inlier: np.ndarray  # N bool: used by this frame's pose
    descriptors: np.ndarray  # N×D float32


@dataclass(frozen=True)
class Detections:
    """`~/detections` and `~/detections_2d`: M object boxes of one image."""

    boxes_px: np.ndarray  # M×4 float32 x_min, y_min, x_max, y_max in original-image pixels
    scores: np.ndarray  # M float32
    class_ids: np.ndarray  # M int32, index into the node's class_names
    dynamic: np.ndarray  # M bool: its keypoints were removed (a dynamic class, not found static by box_motion_check)

    @staticmethod
    def from_boxes(boxes: np.ndarray, dynamic: np.ndarray) -> Detections:
        """From Features.boxes columns (M×6) and the dynamic flag of each box."""
        return Detections(boxes[:, :4], boxes[:, 4], boxes[:, 5].astype(np.int32), np.asarray(dynamic, bool))


def float_descriptors(features: Features) -> np.ndarray:
    """N×D float32 descriptors; binary ones are unpacked to 0/1 bits (D = 8 × bytes)."""
    descriptors = np.unpackbits(features.descriptors, axis=1) if features.binary else features.descriptors
    return descriptors.reshape(len(features), features.descriptor_dim * (8 if features.binary else 1))


def keypoints_dtype(descriptor_dim: int) -> np.dtype:
    """One `~/keypoints` point: u, v, score (float32), track_id (int32), descriptor (float32 × D)."""
    return np.dtype([("u", "<f4"), ("v", "<f4"), ("score", "<f4"), ("track_id", "<i4"),
                     ("descriptor", "<f4", (descriptor_dim,))])


def landmarks_dtype(descriptor_dim: int) -> np.dtype:
    """One `~/landmarks` point: x, y, z (float32 m), track_id (int32), inlier (uint8), descriptor (float32 × D)."""
    return np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("track_id", "<i4"), ("inlier", "u1"),
                     ("descriptor", "<f4", (descriptor_dim,))])


DETECTIONS_DTYPE = np.dtype([("x_min", "<f4"), ("y_min", "<f4"), ("x_max", "<f4"), ("y_max", "<f4"),
                             ("score", "<f4"), ("class_id", "<i4"), ("dynamic", "u1")])


def keypoints_to_msg(keypoints: Keypoints, header: Header) -> PointCloud2:
    table = np.empty(len(keypoints.uv), keypoints_dtype(keypoints.descriptors.shape[1]))
    table["u"], table["v"] = keypoints.uv[:, 0], keypoints.uv[:, 1]
    table["score"], table["track_id"] = keypoints.scores, keypoints.track_ids
    table["descriptor"] = keypoints.descriptors
    return structured_to_pointcloud2(table, header)


def keypoints_from_msg(msg: PointCloud2) -> Keypoints:
    table = _table(msg, ("u", "v", "score", "track_id", "descriptor"), "~/keypoints")
    return Keypoints(np.stack([table["u"], table["v"]], axis=1), table["score"].copy(), table["track_id"].copy(),
                     _descriptors(table))


def landmarks_to_msg(landmarks: Landmarks, header: Header) -> PointCloud2:
    table = np.empty(len(landmarks.points), landmarks_dtype(landmarks.descriptors.shape[1]))
    table["x"], table["y"], table["z"] = landmarks.points.T
    table["track_id"], table["inlier"], table["descriptor"] = (landmarks.track_ids, landmarks.inlier,
                                                               landmarks.descriptors)
    return structured_to_pointcloud2(table, header)


def landmarks_from_msg(msg: PointCloud2) -> Landmarks:
    table = _table(msg, ("x", "y", "z", "track_id", "inlier", "descriptor"), "~/landmarks")
    return Landmarks(np.stack([table["x"], table["y"], table["z"]], axis=1), table["track_id"].copy(),
                     table["inlier"] != 0, _descriptors(table))


def detections_to_msg(detections: Detections, header: Header) -> PointCloud2:
    table = np.empty(len(detections.scores), DETECTIONS_DTYPE)
    for column, name in enumerate(BOX_COLUMNS[:4]):
        table[name] = detections.boxes_px[:, column]
    table["score"], table["class_id"], table["dynamic"] = detections.scores, detections.class_ids, detections.dynamic
    return structured_to_pointcloud2(table, header)


def detections_from_msg(msg: PointCloud2) -> Detections:
    table = _table(msg, DETECTIONS_DTYPE.names, "~/detections")
    boxes = np.stack([table[name] for name in BOX_COLUMNS[:4]], axis=1)
    return Detections(boxes, table["score"].copy(), table["class_id"].copy(), table["dynamic"] != 0)


def detections_to_detection2d_array(detections: Detections, class_names: Sequence[str],
                                    header: Header) -> Detection2DArray:
    """One Detection2D per box: results[0].hypothesis = (class name, score), bbox centre and size in pixels."""
    array = Detection2DArray(header=copy_header(header))
    for (x_min, y_min, x_max, y_max), score, class_id in zip(detections.boxes_px.tolist(), detections.scores.tolist(),
                                                             detections.class_ids.tolist(), strict=True):
        bbox = BoundingBox2D(size_x=x_max - x_min, size_y=y_max - y_min)
        bbox.center.position.x, bbox.center.position.y = (x_min + x_max) / 2.0, (y_min + y_max) / 2.0
        result = ObjectHypothesisWithPose()
        result.hypothesis.class_id = _class_name(class_id, class_names)
        result.hypothesis.score = score
        array.detections.append(Detection2D(header=copy_header(header), results=[result], bbox=bbox))
    return array


def detections_from_detection2d_array(msg: Detection2DArray, class_names: Sequence[str],
                                      dynamic_classes: Sequence[str] = ()) -> Detections:
    """The boxes of a Detection2DArray; class ids index `class_names` (the node's `~/class_names`), and a box is
    dynamic when its class is in `dynamic_classes` (the message has no flag: a box the node's box_motion_check
    found static is dynamic here but not in `~/detections`). Only each detection's first hypothesis is read."""
    index = {name: i for i, name in enumerate(class_names)}
    boxes, scores, class_ids, dynamic = [], [], [], []
    for detection in msg.detections:
        if not detection.results:
            raise InputError("a Detection2D has no results: each box needs results[0].hypothesis (class, score)")
        hypothesis = detection.results[0].hypothesis
        if hypothesis.class_id not in index:
            raise InputError(f"detection class {hypothesis.class_id!r} is not in class_names {list(class_names)}: "
                             "pass the publishing node's ~/class_names")
        center, half_x, half_y = detection.bbox.center.position, detection.bbox.size_x / 2, detection.bbox.size_y / 2
        boxes.append((center.x - half_x, center.y - half_y, center.x + half_x, center.y + half_y))
        scores.append(hypothesis.score)
        class_ids.append(index[hypothesis.class_id])
        dynamic.append(hypothesis.class_id in dynamic_classes)
    return Detections(np.asarray(boxes, np.float32).reshape(-1, 4), np.asarray(scores, np.float32),
                      np.asarray(class_ids, np.int32), np.asarray(dynamic, bool))


def _class_name(class_id: int, class_names: Sequence[str]) -> str:
    return class_names[class_id] if 0 <= class_id < len(class_names) else str(class_id)


def _table(msg: PointCloud2, names: Sequence[str], topic: str) -> np.ndarray:
    table = pointcloud2_to_structured(msg)
    missing = [name for name in names if name not in table.dtype.names]
    if missing:
        raise InputError(f"PointCloud2 has fields {list(table.dtype.names)}, lacking {missing}: it is not a "
                         f"yolopoint_ros {topic} message")
    return table


def _descriptors(table: np.ndarray) -> np.ndarray:
    dim = int(np.prod(table.dtype["descriptor"].shape, dtype=int))  # the field's count
    return np.asarray(table["descriptor"], np.float32).reshape(len(table), dim)
