"""The dynamic-box filter: exactly the keypoints inside dynamic boxes (plus margin) are dropped."""

import numpy as np

from yolopoint_ros.classes import DEFAULT_DYNAMIC_CLASSES, KITTI_CLASSES
from yolopoint_ros.vo.dynamic_filter import dynamic_box_mask, keypoints_in_boxes


def box(x_min: float, y_min: float, x_max: float, y_max: float, class_name: str) -> list[float]:
    return [x_min, y_min, x_max, y_max, 0.9, float(KITTI_CLASSES.index(class_name))]


def test_dynamic_classes_are_recognised_by_name():
    boxes = np.array([box(0, 0, 1, 1, name) for name in KITTI_CLASSES], np.float32)
    mask = dynamic_box_mask(boxes, KITTI_CLASSES, DEFAULT_DYNAMIC_CLASSES)
    assert [name for name, dynamic in zip(KITTI_CLASSES, mask, strict=True) if dynamic] == \
        [name for name in KITTI_CLASSES if name in DEFAULT_DYNAMIC_CLASSES]
    assert not dynamic_box_mask(boxes, KITTI_CLASSES, ("Tram",))[:6].any()


def test_unknown_class_ids_are_not_dynamic():
    boxes = np.array([[0, 0, 1, 1, 1.0, 42.0], [0, 0, 1, 1, 1.0, -1.0]], np.float32)
    assert dynamic_box_mask(boxes, KITTI_CLASSES, DEFAULT_DYNAMIC_CLASSES).tolist() == [False, False]


def test_exactly_the_keypoints_inside_grown_boxes_are_flagged():
    rng = np.random.default_rng(0)
    keypoints = rng.uniform(0, 400, (5000, 2)).astype(np.float32)
    boxes = np.array([box(50, 60, 120, 200, "Car"), box(300, 10, 320, 40, "Pedestrian")], np.float32)
    margin = 4.0
    inside = keypoints_in_boxes(keypoints, boxes, margin)
    expected = np.zeros(len(keypoints), bool)
    for x_min, y_min, x_max, y_max, _, _ in boxes:  # slow reference
        expected |= ((keypoints[:, 0] >= x_min - margin) & (keypoints[:, 0] <= x_max + margin)
                     & (keypoints[:, 1] >= y_min - margin) & (keypoints[:, 1] <= y_max + margin))
    np.testing.assert_array_equal(inside, expected)
    assert 0 < inside.sum() < len(keypoints)


def test_margin_edges_count_as_inside():
    boxes = np.array([box(10, 10, 20, 20, "Car")], np.float32)
    keypoints = np.array([[7.0, 15.0], [6.9, 15.0], [23.0, 23.0], [23.1, 15.0], [15.0, 15.0]], np.float32)
    assert keypoints_in_boxes(keypoints, boxes, 3.0).tolist() == [True, False, True, False, True]
    assert keypoints_in_boxes(keypoints, boxes, 0.0).tolist() == [False, False, False, False, True]


def test_no_boxes_or_no_keypoints():
    assert keypoints_in_boxes(np.ones((3, 2), np.float32), np.zeros((0, 6), np.float32), 5.0).tolist() == [False] * 3
    assert keypoints_in_boxes(np.zeros((0, 2), np.float32), np.array([box(0, 0, 9, 9, "Car")]), 5.0).shape == (0,)
    assert dynamic_box_mask(np.zeros((0, 6), np.float32), KITTI_CLASSES, DEFAULT_DYNAMIC_CLASSES).shape == (0,)
