"""The dynamic-box filter: exactly the keypoints inside dynamic boxes (plus margin) are dropped; on real frames, a
stereo pair without the right image's boxes, or with dynamic_carry_over, is masked by carrying dynamic keypoints over,
and the box motion check gives the static background that a box passed on back to the static set."""

import numpy as np
import pytest
from synthetic_world import render, run_vo

from yolopoint_ros.classes import DEFAULT_DYNAMIC_CLASSES, KITTI_CLASSES
from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.vo.dynamic_filter import dynamic_box_mask, keypoints_in_boxes
from yolopoint_ros.vo.types import FrameResult

ALONGSIDE_FRAMES = 14  # the bundled model's left boxes lose the near half of the truck beside at frames 2 and 13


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


@pytest.fixture(scope="module")
def alongside(tmp_path_factory) -> KittiSequence:
    """`alongside` seed 0 with exact depth: a truck beside the camera (cut by the left border), one ahead, cars."""
    return render(tmp_path_factory.mktemp("alongside"), "alongside", 0, ALONGSIDE_FRAMES, "--depth")


@pytest.fixture(scope="module")
def alongside_run(alongside, bundled_frontend) -> list[FrameResult]:
    """The stereo VO with the right image through the keypoint part of the network only."""
    return run_vo(alongside, bundled_frontend, stereo_right_boxes=False)


@pytest.fixture(scope="module")
def carry_over_run(alongside, bundled_frontend) -> list[FrameResult]:
    """The stereo VO with the right image's boxes and the carry-over."""
    return run_vo(alongside, bundled_frontend, dynamic_carry_over=True)


def test_right_keypoints_on_objects_the_left_boxes_see_give_no_static_point_its_depth(alongside, alongside_run):
    camera = alongside.camera
    fb = camera.fx * camera.baseline_m
    checked = on_objects = 0
    for i, result in enumerate(alongside_run):
        has_point = np.isfinite(result.points_cam[:, 2])
        u, v = result.features.keypoints_px[has_point].T
        # The right pixel each static point was triangulated from, and (ground truth) where the surface seen there
        # is in the left image: on an object if that is inside a dynamic box and not hidden there.
        u_right = np.rint(u - fb / result.points_cam[has_point, 2]).astype(int)
        rows = np.rint(v).astype(int)
        depth_right = alongside.depth(i, 1)[rows, u_right]
        u_seen = np.rint(u_right + fb / np.maximum(depth_right, 1e-3)).astype(int)
        in_view = (depth_right > 0) & (u_seen < camera.width)
        visible = np.zeros(len(u), bool)
        visible[in_view] = (np.abs(alongside.depth(i, 0)[rows[in_view], u_seen[in_view]] - depth_right[in_view])
                            < 0.05 * depth_right[in_view])
        boxes = result.boxes[result.dynamic_box_mask]
        on_objects += (visible & keypoints_in_boxes(np.stack([u_seen, rows], axis=1).astype(np.float32), boxes,
                                                    0.0)).sum()
        checked += has_point.sum()
    # measured: 1 of 2269 points; 9 of 2722 without any right-image mask (before the carry-over), 5 of 2507 with
    # the network's boxes on the right image (stereo_right_boxes)
    assert checked > 1000 and on_objects <= 0.001 * checked, (on_objects, checked)


@pytest.mark.parametrize("results", ["alongside_run", "carry_over_run"])
def test_an_object_the_left_boxes_miss_for_a_frame_stays_masked(alongside, results, request):
    missed = []  # per frame that leaves 20 or more of the truck's keypoints outside its boxes: the carried share
    for i, result in enumerate(request.getfixturevalue(results)):
        truck = np.array([box for box in alongside.gt_boxes(i) if box[0] == 0 and box[2] > 300])  # the one beside
        boxes = result.boxes[result.dynamic_box_mask]
        # The truck's keypoints outside every dynamic box of this frame: dynamic only if carried over.
        static = keypoints_in_boxes(result.features.keypoints_px, truck, 0.0) \
            & ~keypoints_in_boxes(result.features.keypoints_px, boxes, 5.0)
        carried = keypoints_in_boxes(result.dynamic_keypoints_px, truck, 0.0) \
            & ~keypoints_in_boxes(result.dynamic_keypoints_px, boxes, 5.0)
        if static.sum() + carried.sum() >= 20:
            missed.append(carried.sum() / (static.sum() + carried.sum()))
    # measured: 2 such frames (2 and 13, where the boxes lose the truck's near half), 73 and 55 % carried (73 and
    # 57 % with the right image's own boxes and dynamic_carry_over); with neither nothing is carried: all are static
    assert missed and min(missed) >= 0.4, missed


def background_carried(alongside: KittiSequence, results: list[FrameResult]) -> int:
    """The dynamic keypoints outside every dynamic box of their frame and every labelled object: the static
    background the carry-over took over from a box."""
    count = 0
    for i, result in enumerate(results):
        outside = ~keypoints_in_boxes(result.dynamic_keypoints_px, result.boxes[result.dynamic_box_mask], 5.0) \
            & ~keypoints_in_boxes(result.dynamic_keypoints_px, np.asarray(alongside.gt_boxes(i)), 5.0)
        count += int(outside.sum())
    return count


def test_the_box_motion_check_gives_the_carried_background_back(alongside, bundled_frontend, carry_over_run):
    without_check = background_carried(alongside, run_vo(alongside, bundled_frontend, dynamic_carry_over=True,
                                                      box_motion_check=False))
    with_check = background_carried(alongside, carry_over_run)
    # measured: 125 carried background keypoints over the 14 frames with the check, 271 without it (each carried one
    # that fits the motion rejoins the static set; 291 / 478 before the carry-over took near vehicles only)
    assert 0 < with_check <= 0.7 * without_check, (with_check, without_check)
