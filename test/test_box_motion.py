"""The box motion check (stereo): on real synthetic `urban` frames through the bundled model, a parked car's keypoints
are kept with the check and dropped without it, a moving car's are dropped either way, and a frame without a
trustworthy first pose (WEAK, LOST) is filtered as without the check."""

import numpy as np
import pytest
from synthetic_world import render, run_vo

from yolopoint_ros.classes import DEFAULT_DYNAMIC_CLASSES
from yolopoint_ros.data.kitti import KittiSequence, labels_to_boxes
from yolopoint_ros.tools.vo_offline import kitti_frame
from yolopoint_ros.vo.box_motion import stereo_reprojection_errors_px
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.dynamic_filter import dynamic_box_mask, keypoints_in_boxes
from yolopoint_ros.vo.matching import match_features
from yolopoint_ros.vo.stereo import stereo_candidates, stereo_matches
from yolopoint_ros.vo.types import FrameResult, TrackingState

FRAMES = 8  # `urban` seed 3 (a development seed): parked cars on both sides and a moving car ahead from frame 0
MARGIN_PX = VOConfig().box_margin_px


@pytest.fixture(scope="module")
def urban(tmp_path_factory) -> KittiSequence:
    return render(tmp_path_factory.mktemp("urban"), "urban", 3, FRAMES)


def run(urban: KittiSequence, bundled_frontend, **config) -> list[FrameResult]:
    return run_vo(urban, bundled_frontend, **{"box_source": "gt", **config})


@pytest.fixture(scope="module")
def without_check(urban, bundled_frontend) -> list[FrameResult]:
    return run(urban, bundled_frontend, box_motion_check=False)


@pytest.fixture(scope="module")
def with_check(urban, bundled_frontend) -> list[FrameResult]:
    return run(urban, bundled_frontend, box_motion_check=True)


def inside(keypoints_px: np.ndarray, label) -> np.ndarray:
    return keypoints_in_boxes(keypoints_px, labels_to_boxes([label]), MARGIN_PX)


def test_a_parked_cars_keypoints_are_kept_with_the_check_and_dropped_without_it(urban, without_check, with_check):
    kept_frames = {}  # track id of a parked vehicle -> frames where its box was found static
    for i, (off, on) in enumerate(zip(without_check, with_check, strict=True)):
        assert on.state is off.state  # both OK from frame 1 on (INITIALIZING at 0)
        labels = urban.labels(i)
        dynamic = [label for label in labels if label.class_name in DEFAULT_DYNAMIC_CLASSES]
        for k, label in enumerate(dynamic):
            assert off.dynamic_box_mask[k] and not inside(off.features.keypoints_px, label).any()
            if label.moving or on.dynamic_box_mask[k]:
                continue
            # Found static: every keypoint of its box that lies in no other (still dynamic) box is kept and not
            # reported as dynamic; the frame keeps all its keypoints, static or dynamic.
            others = labels_to_boxes([d for j, d in enumerate(dynamic) if j != k and on.dynamic_box_mask[j]])
            assert not (inside(on.dynamic_keypoints_px, label)
                        & ~keypoints_in_boxes(on.dynamic_keypoints_px, others, MARGIN_PX)).any()
            assert inside(on.features.keypoints_px, label).any()
            kept_frames.setdefault(label.track_id, []).append(i)
        assert len(on.features) + len(on.dynamic_keypoints_px) == len(off.features) + len(off.dynamic_keypoints_px)
        assert len(np.unique(on.track_ids)) == len(on.track_ids)
    # measured: 4 parked vehicles found static in 8 frame-boxes (Van 4 in frames 2, 3, 5, 6; Van 17 in 4, 6; Cars 3
    # and 14 in 1), and 957 pose inliers over the 8 frames against 851 without the check
    assert len(kept_frames) >= 2 and sum(map(len, kept_frames.values())) >= 4, kept_frames
    assert sum(on.num_inliers for on in with_check) > sum(off.num_inliers for off in without_check)


def test_a_moving_cars_keypoints_are_dropped_with_or_without_the_check(urban, without_check, with_check):
    checked = 0
    for i, (off, on) in enumerate(zip(without_check, with_check, strict=True)):
        dynamic = [label for label in urban.labels(i) if label.class_name in DEFAULT_DYNAMIC_CLASSES]
        for k, label in enumerate(dynamic):
            if label.moving and label.class_name == "Car":
                for result in (off, on):
                    assert result.dynamic_box_mask[k]
                    assert not inside(result.features.keypoints_px, label).any()
                checked += inside(on.dynamic_keypoints_px, label).sum()
    assert checked >= 100  # measured: 223 keypoints of moving cars over the 8 frames


@pytest.mark.parametrize("state, config", [(TrackingState.WEAK, {"min_inliers": 100000}),
                                           (TrackingState.LOST, {"min_inliers": 100000, "lost_inliers": 100000})])
def test_a_frame_without_a_trustworthy_first_pose_is_filtered_as_without_the_check(urban, bundled_frontend, state,
                                                                                   config):
    off = run(urban, bundled_frontend, box_motion_check=False, **config)
    on = run(urban, bundled_frontend, box_motion_check=True, **config)
    assert all(result.state is state for result in on[1:])
    for a, b in zip(off, on, strict=True):
        np.testing.assert_array_equal(a.T_world_cam, b.T_world_cam)
        np.testing.assert_array_equal(a.features.keypoints_px, b.features.keypoints_px)
        np.testing.assert_array_equal(a.dynamic_keypoints_px, b.dynamic_keypoints_px)
        np.testing.assert_array_equal(a.dynamic_box_mask, b.dynamic_box_mask)


def test_the_stereo_error_sees_a_motion_along_the_line_of_sight(urban):
    camera = urban.camera
    points = np.array([[0.0, 0.0, 40.0], [-0.3, 0.5, 10.0]])
    still = stereo_reprojection_errors_px(camera, np.eye(4), points, points)
    np.testing.assert_allclose(still, 0.0, atol=1e-9)
    # A car 40 m ahead on the optical axis that drove 2.5 m away in this frame: its left pixel stays, its disparity
    # changes by 0.57 px (fx·b·Δz/(z(z+Δz))), so only the right image shows it.
    moved = points + [0.0, 0.0, 2.5]
    errors = stereo_reprojection_errors_px(camera, np.eye(4), points, moved)
    left_only = np.linalg.norm(camera.project(points) - camera.project(moved), axis=1)
    assert errors[0] > 0.5 > left_only[0]
    # A point that the step puts behind the camera fits nothing.
    step = np.eye(4)
    step[2, 3] = 50.0
    assert np.isinf(stereo_reprojection_errors_px(camera, step, points, points)).all()


def test_one_stereo_matching_gives_the_static_and_the_dynamic_keypoints_their_own_matchings(urban, bundled_frontend):
    """stereo_matches, as the check uses it (static left keypoints among the right ones outside the right image's
    dynamic boxes, dynamic left keypoints among all right ones), on a real frame pair: exactly the matches of
    matching each subset on its own, as the stereo step did before it matched once."""
    config = VOConfig()
    frame = kitti_frame(urban, 2)
    left, right = bundled_frontend.detect([frame.left, frame.right])
    boxes = labels_to_boxes([label for label in urban.labels(2) if label.class_name in DEFAULT_DYNAMIC_CLASSES])
    dynamic = keypoints_in_boxes(left.keypoints_px, boxes, MARGIN_PX)
    right_static = ~keypoints_in_boxes(right.keypoints_px, boxes, MARGIN_PX)
    assert dynamic.any() and not right_static.all()
    groups = [(~dynamic, right_static), (dynamic, np.ones(len(right), bool))]

    for (left_mask, right_mask), matches in zip(groups, stereo_matches(left, right, config, groups), strict=True):
        a, b = left.subset(left_mask), right.subset(right_mask)
        alone = match_features(a, b, config.max_l2_distance, config.max_hamming_distance, config.ratio_test,
                               stereo_candidates(a.keypoints_px, b.keypoints_px, config))
        assert len(alone) > 100  # measured 339 static (of 477 and 514 keypoints), 232 dynamic (of 338 and 804)
        np.testing.assert_array_equal(matches.index_a, np.flatnonzero(left_mask)[alone.index_a])
        np.testing.assert_array_equal(matches.index_b, np.flatnonzero(right_mask)[alone.index_b])
        np.testing.assert_array_equal(matches.distances, alone.distances)


def iou(box: np.ndarray, label) -> float:
    x_min, y_min, x_max, y_max = label.box
    w = max(0.0, min(box[2], x_max) - max(box[0], x_min))
    h = max(0.0, min(box[3], y_max) - max(box[1], y_min))
    union = (box[2] - box[0]) * (box[3] - box[1]) + (x_max - x_min) * (y_max - y_min) - w * h
    return w * h / union


def test_with_the_carry_over_the_model_boxes_found_static_are_parked_vehicles(urban, bundled_frontend):
    """stereo_right_boxes false: the right image has no boxes, the left image's dynamic keypoints are carried over."""
    results = run(urban, bundled_frontend, box_motion_check=True, stereo_right_boxes=False, box_source="model")
    found = 0
    for i, result in enumerate(results):
        of_dynamic_class = dynamic_box_mask(result.boxes, bundled_frontend.class_names, DEFAULT_DYNAMIC_CLASSES)
        for box in result.boxes[of_dynamic_class & ~result.dynamic_box_mask]:  # found static
            labels = urban.labels(i)
            # The box is a parked vehicle's: it overlaps a parked label more than any moving one (one box found
            # static at frame 7 spans a parked car and the moving car beside it, IoU 0.42 / 0.24, with 10 of its 11
            # kept keypoints on the parked car), and no moving one with IoU 0.5.
            parked = max((iou(box, label) for label in labels if not label.moving), default=0.0)
            moving = max((iou(box, label) for label in labels if label.moving), default=0.0)
            assert parked > moving and moving < 0.5
            assert keypoints_in_boxes(result.features.keypoints_px, box[None], 0.0).any()
            found += 1
    assert found >= 3, found  # measured: 8 boxes found static over the 8 frames (7 before the AP3P PnP)


def test_only_a_near_vehicles_keypoints_are_carried_over(urban, bundled_frontend):
    """The carry-over (the default, the model's boxes) takes over keypoints only from boxes at least half the image
    tall: here every box is 100-185 px of 376 (the parked and moving cars ahead and beside), so nothing is carried."""
    results = run(urban, bundled_frontend, box_source="model")
    carried = []  # per frame: the dynamic keypoints outside every dynamic box of the frame, i.e. carried over
    for result in results:
        boxes = result.boxes[result.dynamic_box_mask]
        assert len(boxes) and (boxes[:, 3] - boxes[:, 1] < 0.5 * urban.camera.height).all()
        carried.append(int((~keypoints_in_boxes(result.dynamic_keypoints_px, boxes, MARGIN_PX)).sum()))
    assert sum(len(result.dynamic_keypoints_px) for result in results) > 1000
    # measured: none; carrying over every vehicle's keypoints (before the near rule) carried 12-28 a frame
    assert carried == [0] * FRAMES, carried
