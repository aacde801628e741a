"""VisualOdometry on the tiny exact wall world: motion, states, tracking loss and recovery, track ids,
dynamic filtering, input errors."""

import numpy as np
import pytest
from wall_world import (
    CAMERA,
    FX,
    HEIGHT,
    SHIFTS_PX,
    STEP_M,
    WALL_DEPTHS_M,
    WIDTH,
    black_frame,
    wall_frame,
    wall_texture,
)

from yolopoint_ros.camera import Camera
from yolopoint_ros.errors import ConfigError, InputError
from yolopoint_ros.features.classical import OrbFrontend
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.odometry import VisualOdometry
from yolopoint_ros.vo.types import Frame, TrackingState


@pytest.fixture(scope="module")
def texture() -> tuple[np.ndarray, np.ndarray]:
    return wall_texture(frames=12, seed=0), wall_texture(frames=12, seed=1)


def make_vo(**config) -> VisualOdometry:
    return VisualOdometry(OrbFrontend(num_features=600), CAMERA, VOConfig(**config))


def test_stereo_vo_follows_the_sliding_rig(texture):
    vo = make_vo()
    results = [vo.process(wall_frame(texture, k)) for k in range(6)]
    assert results[0].state is TrackingState.INITIALIZING
    assert all(r.state is TrackingState.OK for r in results[1:])
    for k, result in enumerate(results):
        # measured: < 6 mm after 5 steps
        np.testing.assert_allclose(result.T_world_cam[:3, 3], [k * STEP_M, 0, 0], atol=0.02)
        assert set(result.timings_ms) == {"frontend", "filter", "matching", "pose"}
        assert np.all(np.isfinite(result.covariance)) and result.covariance.shape == (6, 6)


def test_stereo_points_lie_on_their_walls_and_the_inlier_mask_marks_the_poses_inliers(texture):
    vo = make_vo()
    results = [vo.process(wall_frame(texture, k)) for k in range(3)]
    for result in results:
        has_point = np.isfinite(result.points_cam).all(axis=1)
        points, keypoints = result.points_cam[has_point], result.features.keypoints_px[has_point]
        # measured: about 300 of 330 static keypoints triangulated per frame
        assert result.points_cam.shape == (len(result.features), 3) and has_point.mean() > 0.3
        near_wall = keypoints[:, 0] < WIDTH // 2 - 10
        far_wall = keypoints[:, 0] > WIDTH // 2 + 10
        assert np.median(np.abs(points[near_wall, 2] - WALL_DEPTHS_M[0])) < 0.1
        assert np.median(np.abs(points[far_wall, 2] - WALL_DEPTHS_M[1])) < 1.0
        # A point projects back onto its keypoint: it was triangulated along the keypoint's ray.
        projected = points[:, :2] / points[:, 2:] * FX + [WIDTH / 2, HEIGHT / 2]
        np.testing.assert_allclose(projected, keypoints, atol=1e-3)
        assert result.inlier_mask.dtype == bool and result.inlier_mask.sum() == result.num_inliers
    assert results[0].num_inliers == 0 and results[2].num_inliers > 100


def test_track_id_persists_for_a_point_seen_in_both_frames(texture):
    vo = make_vo()
    results = [vo.process(wall_frame(texture, k)) for k in range(3)]
    first, last = results[0], results[-1]
    common, in_first, in_last = np.intersect1d(first.track_ids, last.track_ids, return_indices=True)
    moved_px = first.features.keypoints_px[in_first] - last.features.keypoints_px[in_last]
    # Two steps: a point on the near wall moved 2·10 px left, one on the far wall 2·2 px.
    near_wall = last.features.keypoints_px[in_last, 0] < WIDTH // 2
    expected_px = np.where(near_wall, 2 * SHIFTS_PX[0], 2 * SHIFTS_PX[1])
    same_point = (np.abs(moved_px[:, 0] - expected_px) <= 1.5) & (np.abs(moved_px[:, 1]) <= 1.5)
    # measured: 229 ids kept over two steps, 0.97 of them on the same wall point
    assert len(common) > 150
    assert same_point.mean() > 0.95
    fresh = last.track_ids[~np.isin(last.track_ids, results[1].track_ids)]
    assert np.all(fresh > results[1].track_ids.max())


def test_black_frames_are_lost_with_finite_growing_covariance_then_tracking_recovers(texture):
    vo = make_vo()
    ok = [vo.process(wall_frame(texture, k)) for k in range(3)]
    lost = [vo.process(black_frame(k)) for k in (3, 4)]
    after = [vo.process(wall_frame(texture, k)) for k in (5, 6, 7)]
    for result in lost:
        assert result.state is TrackingState.LOST
        assert np.all(np.isfinite(result.T_world_cam)) and np.all(np.isfinite(result.covariance))
        assert np.all(np.diag(result.covariance) > np.diag(ok[-1].covariance))
        # constant velocity: the guess repeats the last good step
        np.testing.assert_allclose(result.T_prev_cam, ok[-1].T_prev_cam)
    # The first image after the gap has nothing to match against; the next one tracks again.
    assert after[0].state is TrackingState.LOST
    assert after[1].state is TrackingState.OK and after[2].state is TrackingState.OK
    np.testing.assert_allclose(after[2].T_prev_cam[:3, 3], [STEP_M, 0, 0], atol=0.01)


def test_identity_lost_motion_stands_still(texture):
    vo = make_vo(lost_motion="identity")
    vo.process(wall_frame(texture, 0))
    vo.process(wall_frame(texture, 1))
    np.testing.assert_array_equal(vo.process(black_frame(2)).T_prev_cam, np.eye(4))


def test_reset_returns_to_the_origin(texture):
    vo = make_vo()
    for k in range(3):
        vo.process(wall_frame(texture, k))
    vo.reset()
    result = vo.process(wall_frame(texture, 3))
    assert result.state is TrackingState.INITIALIZING
    np.testing.assert_array_equal(result.T_world_cam, np.eye(4))


def test_gt_boxes_of_dynamic_classes_remove_keypoints_in_both_images(texture):
    car = [100.0, 60.0, 200.0, 160.0, 1.0, 1.0]  # class 1 = Car (KITTI_CLASSES)
    misc = [10.0, 10.0, 80.0, 80.0, 1.0, 4.0]  # class 4 = Misc, not dynamic
    boxes = np.array([car, misc], np.float32)
    margin = 5.0
    vo = make_vo(box_source="gt", box_margin_px=margin)
    result = vo.process(wall_frame(texture, 0, boxes))
    unfiltered = make_vo(box_source="none").process(wall_frame(texture, 0, boxes))

    def inside(px: np.ndarray, box: list[float]) -> np.ndarray:
        return ((px[:, 0] >= box[0] - margin) & (px[:, 0] <= box[2] + margin)
                & (px[:, 1] >= box[1] - margin) & (px[:, 1] <= box[3] + margin))

    assert result.dynamic_box_mask.tolist() == [True, False]
    assert not inside(result.features.keypoints_px, car).any()
    assert inside(result.dynamic_keypoints_px, car).all()
    assert len(result.features) + len(result.dynamic_keypoints_px) == len(unfiltered.features)
    assert inside(result.features.keypoints_px, misc).sum() == inside(unfiltered.features.keypoints_px, misc).sum()
    assert len(unfiltered.dynamic_keypoints_px) == 0


def test_stereo_mode_refuses_a_mono_camera_and_a_missing_right_image(texture):
    mono_camera = Camera(FX, FX, WIDTH / 2, HEIGHT / 2, WIDTH, HEIGHT)
    with pytest.raises(ConfigError, match="mode='stereo'"):
        VisualOdometry(OrbFrontend(), mono_camera, VOConfig())
    frame = wall_frame(texture, 0)
    with pytest.raises(InputError, match="right image"):
        make_vo().process(Frame(0.0, frame.left))
    with pytest.raises(InputError, match="uint8"):
        make_vo().process(Frame(0.0, frame.left.astype(np.float32), frame.right))


def test_mono_with_gt_scale_needs_the_step_length(texture):
    vo = VisualOdometry(OrbFrontend(num_features=600), CAMERA, VOConfig(mode="mono", scale_source="gt"))
    with pytest.raises(InputError, match="gt_step_length_m"):
        vo.process(wall_frame(texture, 0))
    vo.process(wall_frame(texture, 0), gt_step_length_m=0.0)
    result = vo.process(wall_frame(texture, 1), gt_step_length_m=STEP_M)
    assert np.linalg.norm(result.T_prev_cam[:3, 3]) == pytest.approx(STEP_M)
