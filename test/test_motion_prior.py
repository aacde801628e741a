"""The motion prior check (stereo, max_acceleration_mps2): on real synthetic `highway` frames through the bundled
model, a WEAK step farther from the constant-velocity prediction than max_acceleration_mps2·dt² is replaced by the
prediction's (refined, or LOST with the prediction as its step), a step within the bound or with min_inliers inliers is
kept, and the bound grows with the frame interval.

The implausible step is made as a missed van moving with the camera makes it (`highway` seed 5, docs/experiments.md):
the last frame's images come again, one frame interval later, so PnP finds the camera standing still while it drove
~2.4 m per frame before."""

import dataclasses

import numpy as np
import pytest
from synthetic_world import render

from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.geometry import rotation_vector
from yolopoint_ros.tools.vo_offline import kitti_frame
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.odometry import VisualOdometry
from yolopoint_ros.vo.types import Frame, FrameResult, TrackingState

FRAMES = 5  # `highway` seed 2 (a development seed), 10 Hz
A_MAX = VOConfig().max_acceleration_mps2  # the default: 0.65 m per step at 10 Hz
ALL_WEAK = 100000  # min_inliers above any frame's inlier count: every step is WEAK, as on the missed van's frames


@pytest.fixture(scope="module")
def highway(tmp_path_factory) -> KittiSequence:
    return render(tmp_path_factory.mktemp("highway"), "highway", 2, FRAMES)


def frames(highway: KittiSequence, time_scale: float = 1.0, count: int = FRAMES) -> list[Frame]:
    """The sequence's first count frames, then the last one's images again one frame interval later (stamps times
    time_scale)."""
    seen = [kitti_frame(highway, i) for i in range(count)]
    dt = seen[-1].stamp_s - seen[-2].stamp_s
    again = dataclasses.replace(seen[-1], stamp_s=seen[-1].stamp_s + dt, index=seen[-1].index + 1)
    return [dataclasses.replace(f, stamp_s=f.stamp_s * time_scale) for f in [*seen, again]]


def run(bundled_frontend, highway: KittiSequence, sequence: list[Frame], **config) -> list[FrameResult]:
    vo = VisualOdometry(bundled_frontend, highway.camera, VOConfig(**config))
    return [vo.process(frame) for frame in sequence]


def length(T: np.ndarray) -> float:
    return float(np.linalg.norm(T[:3, 3]))


@pytest.fixture(scope="module")
def weak_off(bundled_frontend, highway) -> list[FrameResult]:
    return run(bundled_frontend, highway, frames(highway), min_inliers=ALL_WEAK, max_acceleration_mps2=0.0)


def test_a_weak_step_the_car_cannot_make_keeps_the_predicted_motion(bundled_frontend, highway, weak_off):
    on = run(bundled_frontend, highway, frames(highway), min_inliers=ALL_WEAK, max_acceleration_mps2=A_MAX)
    # The real steps (~2.4 m, changing by a few cm) are within the bound: the same poses as without the check.
    for before, after in zip(weak_off[:-1], on[:-1], strict=True):
        assert after.state is before.state and np.array_equal(after.T_prev_cam, before.T_prev_cam)
    assert all(result.state is TrackingState.WEAK for result in on[1:-1])
    prior = np.array([result.T_prev_cam[:3, 3] for result in on[-4:-1]])  # the prediction is one of these
    assert (np.linalg.norm(prior, axis=1) > 2.0).all()
    # Without the check the repeated images give a standstill; with it the step stays within 0.65 m of the prediction.
    assert length(weak_off[-1].T_prev_cam) < 0.05
    assert on[-1].state in (TrackingState.WEAK, TrackingState.LOST)
    assert np.linalg.norm(prior - on[-1].T_prev_cam[:3, 3], axis=1).min() <= A_MAX * 0.1 ** 2 + 1e-6


def test_a_refused_step_that_is_lost_takes_the_prediction(bundled_frontend, highway):
    # Frames 0-3, then frame 3's images again: the standstill is refused and the refinement from the prediction
    # finds it again, so the frame is LOST. Its step is the prediction, the medoid of the three good steps (here
    # the middle one), not the last good step (which may be a wrong WEAK step within the bound).
    on = run(bundled_frontend, highway, frames(highway, count=4), min_inliers=ALL_WEAK)
    assert on[-1].state is TrackingState.LOST
    good = np.array([result.T_prev_cam[:3, 3] for result in on[1:-1]])
    medoid = int(np.argmin(np.linalg.norm(good[:, None] - good[None], axis=2).sum(axis=1)))
    assert medoid != len(good) - 1
    assert np.array_equal(on[-1].T_prev_cam, on[1 + medoid].T_prev_cam)


def test_the_default_bound_refuses_a_step_1_3_m_let_through(bundled_frontend, highway):
    # Frames 0.16 s apart: the standstill lies ~2 m from the prediction, beyond the default's 65·0.16² = 1.66 m
    # and within 130·0.16² = 3.33 m (the default until 17 Dec), which kept it.
    at_130, default = (run(bundled_frontend, highway, frames(highway, time_scale=1.6), min_inliers=ALL_WEAK, **a_max)
                       for a_max in ({"max_acceleration_mps2": 130.0}, {}))
    assert length(at_130[-1].T_prev_cam) < 0.05
    assert default[-1].state is TrackingState.LOST and length(default[-1].T_prev_cam) > 2.0


def test_a_step_with_min_inliers_inliers_is_trusted(bundled_frontend, highway):
    on = run(bundled_frontend, highway, frames(highway), max_acceleration_mps2=A_MAX)
    assert on[-1].state is TrackingState.OK and length(on[-1].T_prev_cam) < 0.05


def test_the_bound_grows_with_the_frame_interval(bundled_frontend, highway, weak_off):
    # Frames 1 s apart: the bound is 65 m, so the standstill after ~2 m per second is possible and kept.
    slow = run(bundled_frontend, highway, frames(highway, time_scale=10.0), min_inliers=ALL_WEAK,
               max_acceleration_mps2=A_MAX)
    assert np.array_equal(slow[-1].T_prev_cam, weak_off[-1].T_prev_cam)


def dropped(highway: KittiSequence, images: str) -> list[Frame]:
    """Frames 0-3, then, two frame intervals after frame 3 (frame 4 dropped, as a node behind the camera drops it),
    frame 3's images again ('again': the camera seems to stand still) or black ones ('black': a covered lens,
    no keypoints, so the frame is LOST)."""
    seen = [kitti_frame(highway, i) for i in range(4)]
    last = seen[-1]
    left, right = (last.left, last.right) if images == "again" else (np.zeros_like(last.left),
                                                                      np.zeros_like(last.right))
    return [*seen, Frame(last.stamp_s + 2 * (last.stamp_s - seen[-2].stamp_s), left, right, index=5)]


def test_a_lost_frame_after_a_dropped_one_guesses_the_step_over_both_intervals(bundled_frontend, highway):
    sequence = dropped(highway, "black")
    on_time = [*sequence[:-1], dataclasses.replace(sequence[-1], stamp_s=sequence[-2].stamp_s + 0.1)]
    late, prompt = (run(bundled_frontend, highway, frames) for frames in (sequence, on_time))
    assert late[-1].state is TrackingState.LOST and prompt[-1].state is TrackingState.LOST
    last_step = late[-2].T_prev_cam
    assert length(last_step) > 2.0
    # One interval later the guess is the last step as it was; two intervals later, its twist doubled.
    assert np.array_equal(prompt[-1].T_prev_cam, last_step)
    np.testing.assert_allclose(late[-1].T_prev_cam[:3, 3], 2 * last_step[:3, 3], rtol=1e-12)
    np.testing.assert_allclose(rotation_vector(late[-1].T_prev_cam[:3, :3]), 2 * rotation_vector(last_step[:3, :3]),
                               rtol=1e-9, atol=1e-12)


def test_the_prediction_spans_the_frame_interval(bundled_frontend, highway):
    # 100 m/s² bounds a 0.2 s step at 4 m from the prediction: the standstill the repeated images give lies 4.8 m from
    # two ~2.4 m steps (the prediction over both intervals) and is refused; it would pass against one step (2.4 m).
    results = run(bundled_frontend, highway, dropped(highway, "again"), min_inliers=ALL_WEAK,
                  max_acceleration_mps2=100.0)
    prior = np.array([result.T_prev_cam[:3, 3] for result in results[1:-1]])
    assert (np.linalg.norm(prior, axis=1) > 2.0).all()
    assert results[-1].state in (TrackingState.WEAK, TrackingState.LOST)
    assert np.linalg.norm(2 * prior - results[-1].T_prev_cam[:3, 3], axis=1).min() <= 100.0 * 0.2 ** 2 + 1e-6
