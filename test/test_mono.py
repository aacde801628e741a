"""Mono VO with one scale on short synthetic drives: the scale holds over 60 frames of `urban` and of `highway`
(full size, the bundled YOLOPoint-N), a standstill or a pure rotation at the start initialises no motion (620×188,
ORB), a two-view motion that turns the travel away from the last steps' is not taken, a black frame gives LOST,
a re-initialisation and a reported scale restart, never NaN, and a loss inside a turn re-initialises no wrong
rotation."""

import dataclasses

import numpy as np
import pytest

from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.data.synth.world import build_world, write_world
from yolopoint_ros.features.base import Frontend
from yolopoint_ros.features.classical import OrbFrontend
from yolopoint_ros.features.factory import make_frontend
from yolopoint_ros.geometry import invert_transform, rotation_vector
from yolopoint_ros.tools.vo_offline import kitti_frame
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.odometry import VisualOdometry
from yolopoint_ros.vo.types import Frame, FrameResult, TrackingState

SMALL = (620, 188)
TRACKED = (TrackingState.OK, TrackingState.WEAK)


def render(folder, scenario: str, seed: int, frames: int, trajectory: np.ndarray | None = None,
           size: tuple[int, int] = SMALL) -> KittiSequence:
    write_world(build_world(scenario, seed, frames, size, trajectory), folder)
    return KittiSequence(folder / "sequences" / "00")


def run_mono(sequence: KittiSequence, frontend: Frontend, black: tuple[int, ...] = (),
             config: VOConfig | None = None) -> list[FrameResult]:
    vo = VisualOdometry(frontend, sequence.camera, config or VOConfig(mode="mono"))
    results = []
    for i in range(len(sequence)):
        image = sequence.image(i, 0)
        results.append(vo.process(Frame(float(sequence.times[i]), np.zeros_like(image) if i in black else image,
                                        index=i)))
    return results


def frames_of_world(folder, scenario: str, seed: int, first: int, last: int) -> KittiSequence:
    """Frames first..last-1 of a seed's 300-frame world at KITTI size (the development runs' worlds), the camera's and
    every actor's poses cut alike."""
    world = build_world(scenario, seed, 300, (1241, 376))
    scene = dataclasses.replace(world.scene, actors=[dataclasses.replace(actor, poses=actor.poses[first:last])
                                                     for actor in world.scene.actors])
    write_world(dataclasses.replace(world, scene=scene, poses=world.poses[first:last], gains=world.gains[first:last]),
                folder)
    return KittiSequence(folder / "sequences" / "00")


def run_mono_as_vo_offline(sequence: KittiSequence, frontend: Frontend) -> list[FrameResult]:
    vo = VisualOdometry(frontend, sequence.camera, VOConfig(mode="mono"))
    return [vo.process(kitti_frame(sequence, i, stereo=False)) for i in range(len(sequence))]


def step_rotation_errors_deg(sequence: KittiSequence, results: list[FrameResult]) -> np.ndarray:
    """Per step: the angle between the estimated and the true relative rotation."""
    return np.array([np.degrees(np.linalg.norm(rotation_vector(true[:3, :3].T @ r.T_prev_cam[:3, :3])))
                     for true, r in zip(np.linalg.inv(sequence.poses[:-1]) @ sequence.poses[1:], results[1:],
                                        strict=True)])


def step_lengths(poses: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)


def window_scale_ratios(estimated: np.ndarray, true: np.ndarray, first: int) -> list[float]:
    """The ratio of estimated to true path length over 10-frame windows after the initialisation at `first`."""
    return [estimated[k:k + 10].sum() / true[k:k + 10].sum() for k in range(first + 1, len(true) - 9, 5)]


@pytest.fixture(scope="module")
def urban(tmp_path_factory) -> KittiSequence:
    """60 frames of urban seed 1 at KITTI size (at half size ORB's scale drifted 40–150 % when this was written)."""
    return render(tmp_path_factory.mktemp("urban"), "urban", 1, 60, size=(1241, 376))


@pytest.fixture(scope="module")
def yolopoint() -> Frontend:
    return make_frontend("yolopoint")


def test_the_scale_of_mono_steps_stays_within_ten_percent_over_sixty_frames_of_urban(urban, yolopoint):
    results = run_mono(urban, yolopoint)
    assert all(np.all(np.isfinite(r.T_world_cam)) for r in results)
    tracked = [i for i, r in enumerate(results) if r.state in TRACKED]
    first = tracked[0]
    assert first <= 5 and tracked == list(range(first, len(results)))
    estimated = step_lengths(np.array([r.T_world_cam for r in results]))
    true = step_lengths(urban.poses)
    ratios = window_scale_ratios(estimated, true, first)
    # measured: ratios 1.39–1.43, a spread of 2.4 % (seed 2: 3.6 %)
    assert (max(ratios) - min(ratios)) / np.median(ratios) < 0.10
    assert not any(r.scale_restarted for r in results)


def test_the_camera_height_makes_the_mono_steps_metric(urban, yolopoint):
    # The same 60 frames in the map's own unit (the first baseline's): window ratios 1.39-1.43 (test above).
    results = run_mono(urban, yolopoint, config=VOConfig(mode="mono", scale_source="camera_height"))
    assert all(np.all(np.isfinite(r.T_world_cam)) for r in results)
    tracked = [i for i, r in enumerate(results) if r.state in TRACKED]
    ground = np.array([results[i].ground_points for i in tracked])
    assert np.median(ground) >= 8 and np.mean(ground > 0) > 0.7
    estimated = step_lengths(np.array([r.T_world_cam for r in results]))
    true = step_lengths(urban.poses)
    ratios = window_scale_ratios(estimated, true, tracked[0] + 5)
    # measured: ratios 0.996-1.052, the path 2.9 % long; 19 ground points a frame (median), a plane on 93 % of the
    # tracked frames
    assert all(abs(ratio - 1) < 0.08 for ratio in ratios)
    assert abs(estimated[tracked[0] + 5:].sum() / true[tracked[0] + 5:].sum() - 1) < 0.05


def test_the_scale_of_mono_steps_holds_at_highway_speed(tmp_path, yolopoint):
    # 2.5 m per frame: the map's depths come from short baselines, the frame pair's parallax fixes the motion.
    highway = render(tmp_path, "highway", 3, 60, size=(1241, 376))
    results = run_mono(highway, yolopoint)
    assert all(np.all(np.isfinite(r.T_world_cam)) for r in results)
    tracked = [i for i, r in enumerate(results) if r.state in TRACKED]
    first = tracked[0]
    assert first <= 5 and tracked == list(range(first, len(results)))
    ratios = window_scale_ratios(step_lengths(np.array([r.T_world_cam for r in results])),
                                 step_lengths(highway.poses), first)
    # measured: a spread of 23 % (PnP against the map alone: 76 %, its scale jumping up by 70 % at the end)
    assert (max(ratios) - min(ratios)) / np.median(ratios) < 0.35


def test_mono_keeps_the_heading_through_a_highway_curve(tmp_path, yolopoint):
    # The first 41 frames of highway seed 2 (a development seed; its 300-frame world) turn 6.0 deg. Refined on every
    # match, the frame pair's two-view motion under-turned by 20-50 % of each frame's turn (mismatches of the road's
    # repeated texture, behind the cameras, pulled its rotation towards none): the heading was 3.6 deg off at frame
    # 40 (60 % of the turn); refined on the matches it triangulates, 1.4 deg (docs/experiments.md, "Mono: the
    # two-view steps under-turned"). Frames 21-30 have a frame pair under the initialisation's 1 deg parallax: their
    # steps were PnP against map points that copy the earlier steps' under-turn (replays of the cached features:
    # 1.27-1.75 deg off at frame 40 over 3 runs); the frame pair's motion at any parallax, 0.84 deg (docs, "Mono:
    # the PnP steps under-turned on map points that copy the poses' error").
    sequence = frames_of_world(tmp_path, "highway", 2, 0, 41)
    results = run_mono_as_vo_offline(sequence, yolopoint)
    assert all(r.state in TRACKED for r in results[5:])
    true_turn = rotation_vector(sequence.poses[0][:3, :3].T @ sequence.poses[-1][:3, :3])
    estimated_turn = rotation_vector(results[0].T_world_cam[:3, :3].T @ results[-1].T_world_cam[:3, :3])
    assert abs(np.degrees(true_turn[1])) > 5.0  # a yaw, about the camera's y axis
    assert abs(estimated_turn[1] - true_turn[1]) < 0.2 * abs(true_turn[1])


def test_a_map_supported_two_view_motion_that_turns_the_direction_of_travel_is_not_taken(tmp_path, yolopoint):
    # The first 58 frames of urban seed 51 (a development seed; its 300-frame world): at frame 55 the frame pair's
    # two-view motion is 1.08° off and reprojects 29 of the 47 map points that PnP's pose (0.05° off) does, so the
    # map's support alone takes it; it turns the translation 18° from the last step on which the two agreed,
    # PnP's 1°, and the step is PnP's (measured: frame 55's rotation error 1.08° before, 0.15-0.35° now). Other
    # frames are asserted at the 1° only: frames 47-50 are WEAK PnP steps on a thin map (14-22 inliers),
    # 0.25-0.56° off on an AMD EPYC (AVX2) machine where an Intel Xeon (AVX-512) gave under 0.35° (the float paths
    # move a mono run's chain of RANSAC decisions).
    sequence = frames_of_world(tmp_path, "urban", 51, 0, 58)
    results = run_mono_as_vo_offline(sequence, yolopoint)
    assert all(r.state in TRACKED for r in results[5:])
    errors = step_rotation_errors_deg(sequence, results)
    assert errors[55 - 1] < 0.5
    assert max(errors) < 1.0


def start_then_drive(start: np.ndarray, frames: int, step_m: float = 0.8) -> np.ndarray:
    """Poses (T_world_cam): the `start` poses, then straight ahead from the last one at step_m per frame."""
    ahead = np.tile(start[-1], (frames, 1, 1))
    ahead[:, :3, 3] += np.outer(np.arange(1, frames + 1) * step_m, start[-1][:3, 2])
    return np.concatenate([start, ahead])


def yaw(angle_rad: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    T[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    return T


@pytest.mark.parametrize("start", ["standstill", "pure_rotation"])
def test_a_standstill_or_a_pure_rotation_at_the_start_initialises_no_motion(tmp_path, start):
    still = 8
    angles = np.zeros(still) if start == "standstill" else np.deg2rad(1.5) * np.arange(still)
    poses = start_then_drive(np.array([yaw(a) for a in angles]), 10)
    results = run_mono(render(tmp_path, "urban", 4, len(poses), poses), OrbFrontend(num_features=1000))
    assert all(np.all(np.isfinite(r.T_world_cam)) for r in results)
    # While the camera only turns or stands, nothing is initialised and the pose stays at the origin.
    assert all(r.state is TrackingState.INITIALIZING for r in results[:still])
    assert all(np.allclose(r.T_world_cam, np.eye(4)) for r in results[:still])
    tracked = [r for r in results if r.state in TRACKED]
    assert len(tracked) >= 6
    # The initialisation's motion is straight ahead (measured: within 3° of it; the whole turn of the pure
    # rotation, 10.5°, is in its step), and so are the steps after it (measured: within 18°, the lateral
    # drift of a map from one short baseline at this size).
    initial, later = tracked[0].T_prev_cam, [r.T_prev_cam for r in tracked[1:]]
    heading = poses[-1][:3, 2]
    assert initial[:3, 3] @ heading / np.linalg.norm(initial[:3, 3]) > np.cos(np.deg2rad(5.0))
    assert all(T[2, 3] / np.linalg.norm(T[:3, 3]) > np.cos(np.deg2rad(25.0)) for T in later)
    true_step = invert_transform(poses[-2]) @ poses[-1]
    rotation_error = np.linalg.norm(invert_transform(true_step)[:3, :3] @ tracked[-1].T_prev_cam[:3, :3] - np.eye(3))
    assert rotation_error < np.deg2rad(1.0)


def test_a_black_frame_is_lost_then_mono_reinitialises_and_reports_the_scale_restart(urban, yolopoint):
    black = 20
    results = run_mono(urban, yolopoint, black=(black,))
    assert all(np.all(np.isfinite(r.T_world_cam)) and np.all(np.isfinite(r.covariance)) for r in results)
    assert results[black].state is TrackingState.LOST and results[black - 1].state in TRACKED
    restarts = [i for i, r in enumerate(results) if r.scale_restarted]
    assert len(restarts) == 1 and black < restarts[0] <= black + 6
    assert all(r.state in TRACKED for r in results[restarts[0]:])
    assert all(r.map_points == 0 for r in results[black:restarts[0]])
    assert results[-1].map_points > 50
    # The odometry goes on through the gap: no jump back to the origin, forward motion afterwards.
    z = np.array([r.T_world_cam[2, 3] for r in results])
    assert np.all(np.diff(z[black - 5:]) > 0)


def test_the_pose_stays_a_rigid_motion_through_a_long_loss(urban, yolopoint):
    # Each lost frame's constant-velocity step was recovered from the poses it was composed into, so the rotation's
    # rounding error doubled a frame (highway seed 5: R^T R - I 3e-7 after 10 lost frames; 40 would be ~0.1).
    results = run_mono(urban, yolopoint, black=tuple(range(12, 52)))
    assert sum(r.state is TrackingState.LOST for r in results) >= 40
    for r in results:
        R = r.T_world_cam[:3, :3]
        assert np.abs(R.T @ R - np.eye(3)).max() < 1e-9 and abs(np.linalg.det(R) - 1.0) < 1e-9


def test_a_loss_inside_a_turn_takes_no_wrong_rotation_from_the_lost_frames_or_the_reinitialisation(tmp_path,
                                                                                                    yolopoint):
    # Frames 100-129 of urban seed 81 (a development world): at 117 the ego starts a 1.84°/frame turn while a
    # truck, its keypoints dropped as dynamic, hides the map's points (13 of the 34 in view stay visible, 5 are
    # matched right): LOST. The one-frame pairs after it have under 0.5° of parallax, and RANSAC settles on some
    # that turn 8-11°; taken as a lost step, that also passed the re-initialisation's check, which compared it with
    # itself (measured before: 4.61° off at the re-initialisation, 0.74-1.73° after it on the map it built; now the
    # lost frames keep the previous step, 1.83° off at the turn's start, and from the re-initialisation 0.10-0.27°).
    sequence = frames_of_world(tmp_path, "urban", 81, 100, 130)
    results = run_mono_as_vo_offline(sequence, yolopoint)
    lost = [i for i, r in enumerate(results) if r.state is TrackingState.LOST]
    restarts = [i for i, r in enumerate(results) if r.scale_restarted]
    assert lost and len(restarts) == 1 and lost[0] < restarts[0]
    assert all(r.state in TRACKED for r in results[restarts[0]:])
    errors = step_rotation_errors_deg(sequence, results)
    assert errors.max() < 2.0
    assert errors[restarts[0] - 1:].max() < 1.0
