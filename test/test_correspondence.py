"""Stereo and temporal training pairs of the synthetic world: the depth kitti_synth writes is the render's, and the
correspondences from depth and pose put each pixel where the other view shows the same surface."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.data.synth.labels import MOVING_M_PER_FRAME
from yolopoint_ros.data.synth.world import BASELINE_M, build_world, depth_from_inverse
from yolopoint_ros.errors import DatasetError
from yolopoint_ros.features.factory import make_frontend
from yolopoint_ros.geometry import invert_transform
from yolopoint_ros.model import load_checkpoint
from yolopoint_ros.tools import kitti_synth, view_pair_eval, yolopoint_train
from yolopoint_ros.tools.view_pair_eval import score_views
from yolopoint_ros.train.correspondence import boxes_mask, pixel_grid, sequence_views, transfer_points
from yolopoint_ros.train.datasets import KittiSource, PairDataset

SIZE = (620, 188)


@pytest.fixture(scope="module")
def alongside():
    """Seed 1 of `alongside`: a truck beside the camera moving at nearly its speed, and a parked street."""
    return build_world("alongside", 1, 6, SIZE)


def _view(world, k, cam):
    view = world.render_view(k, cam)
    return (cv2.cvtColor(view.image, cv2.COLOR_BGR2GRAY).astype(np.float32), depth_from_inverse(view.inverse_depth),
            view.owner)


def _photometric_error(points, visible, first, second):
    """|first − second at the carried-over position| of the visible pixels (bilinear), as (median, p90)."""
    hw = first.shape
    seen = cv2.remap(second, points[:, 0].reshape(hw).astype(np.float32), points[:, 1].reshape(hw).astype(np.float32),
                     cv2.INTER_LINEAR)
    error = np.abs(seen - first).ravel()[visible]
    return float(np.median(error)), float(np.percentile(error, 90))


def test_kitti_synth_depth_is_the_rendered_depth_to_4_mm(tmp_path: Path) -> None:
    args = ["--frames", "2", "--size", "320x96", "--scenario", "urban", "--seed", "3"]
    assert kitti_synth.main([str(tmp_path / "with"), "--depth", *args]) == 0
    sequence = KittiSequence(tmp_path / "with" / "sequences" / "00")
    assert sequence.has_depth
    world = build_world("urban", 3, 2, (320, 96))
    for cam in (0, 1):
        rendered = depth_from_inverse(world.render_view(1, cam).inverse_depth)
        read = sequence.depth(1, cam)
        assert read.shape == (96, 320) and read.dtype == np.float32
        np.testing.assert_allclose(read, rendered, atol=0.5 / 256 + 1e-6)
        assert (read == 0).any() and (read > 0).mean() > 0.5  # sky has no depth; most of the view does

    assert kitti_synth.main([str(tmp_path / "without"), *args]) == 0
    plain = KittiSequence(tmp_path / "without" / "sequences" / "00")
    assert not plain.has_depth
    with pytest.raises(DatasetError, match="kitti_synth --depth"):
        plain.depth(0)


def test_stereo_transfer_lands_on_the_same_surface_and_checks_occlusion(alongside) -> None:
    left, depth_left, _ = _view(alongside, 2, 0)
    right, depth_right, _ = _view(alongside, 2, 1)
    T_right_left = np.eye(4)
    T_right_left[0, 3] = -BASELINE_M
    grid = pixel_grid(left.shape)
    points, visible = transfer_points(grid, depth_left, alongside.K, T_right_left, depth_right)
    assert visible.mean() > 0.7
    np.testing.assert_allclose(points[visible, 1], grid[visible, 1], atol=1e-9)  # rectified: the same row
    # Measured: median 0.0, p90 0.8 grey levels (texture resampling); wrong baseline sign 9.1 / 164.
    median, p90 = _photometric_error(points, visible, left, right)
    assert median < 0.5 and p90 < 3
    wrong = transfer_points(grid, depth_left, alongside.K, invert_transform(T_right_left), depth_right)
    assert _photometric_error(*wrong, left, right)[0] > 5
    # Without the depth test, points hidden in the right view by the truck count too (measured p90 4.9).
    unchecked = transfer_points(grid, depth_left, alongside.K, T_right_left, depth_right, tolerance=np.inf)
    assert unchecked[1].sum() > visible.sum() and _photometric_error(*unchecked, left, right)[1] > 2 * p90


def test_temporal_transfer_follows_the_poses_and_masks_moving_objects(alongside) -> None:
    first, depth_first, owner = _view(alongside, 2, 0)
    later, depth_later, _ = _view(alongside, 4, 0)
    T_later_first = invert_transform(alongside.poses[4]) @ alongside.poses[2]
    labels = alongside.frame(2).labels
    static = boxes_mask(np.array([label.box for label in labels if label.moving]).reshape(-1, 4), first.shape)
    moving = [i for i, actor in enumerate(alongside.scene.actors)
              if np.linalg.norm(actor.poses[4][:3, 3] - actor.poses[2][:3, 3]) > MOVING_M_PER_FRAME]
    on_moving = np.isin(owner.ravel(), moving)
    grid = pixel_grid(first.shape)

    points, visible = transfer_points(grid, depth_first, alongside.K, T_later_first, depth_later, static)
    # Measured: median 0.27, p90 10.9 grey levels over 11 % of the pixels (the truck covers most of the view).
    assert visible.mean() > 0.05
    assert _photometric_error(points, visible, first, later)[0] < 1.0
    assert not (visible & on_moving).any()
    # The truck's pixels do not follow the camera's motion: without the mask they land on the wrong surface.
    unmasked, unmasked_visible = transfer_points(grid, depth_first, alongside.K, T_later_first, depth_later)
    assert (unmasked_visible & on_moving).sum() > 1000
    assert _photometric_error(unmasked, unmasked_visible & on_moving, first, later)[0] > 5


@pytest.fixture(scope="module")
def rendered_sequence(tmp_path_factory):
    """A 320×96 urban sequence with depth, and corner points as its exported keypoints."""
    root = tmp_path_factory.mktemp("pairs")
    assert kitti_synth.main([str(root), "--frames", "4", "--size", "320x96", "--scenario", "urban", "--seed", "5",
                             "--depth"]) == 0
    sequence = KittiSequence(root / "sequences" / "00")
    points_dir = root / "points"
    points_dir.mkdir()
    for i in range(len(sequence)):
        corners = cv2.goodFeaturesToTrack(sequence.image(i, 0), 300, 0.01, 6).reshape(-1, 2)
        np.savez(points_dir / f"{i:06d}.npz", points=corners)
    return sequence.path, points_dir


@pytest.mark.parametrize("kind", ["stereo", "temporal"])
def test_view_pairs_carry_pixels_and_keypoint_labels_to_the_second_view(rendered_sequence, kind) -> None:
    source = KittiSource([rendered_sequence[0]], [rendered_sequence[1]])
    dataset = PairDataset(source, (64, 96), seed=1, photometric=False,
                          stereo_prob=1.0 if kind == "stereo" else 0.0, temporal_prob=1.0 if kind == "temporal" else 0)
    carried = 0
    for position in range(6):
        item = dataset[position]
        first, second = item["image"][0].numpy() * 255, item["warped"][0].numpy() * 255
        correspondence, visible = item["correspondence"].numpy(), item["correspondence_valid"].numpy() > 0
        assert visible.mean() > 0.2
        flat = correspondence.reshape(-1, 2)
        # The sensor's noise and exposure differ per image; measured medians 1.3-3.5 grey levels.
        assert _photometric_error(flat, visible.ravel(), first, second)[0] < 6
        # Every label of the second view is a first-view label carried over by the correspondence: to 1.5 px, as
        # the map is read at the label's pixel, up to half a pixel from the label, and forward motion enlarges.
        labelled = np.argwhere(item["keypoint_map"].numpy() > 0)[:, ::-1]
        targets = np.argwhere(item["warped_keypoint_map"].numpy() > 0)[:, ::-1]
        carried_labels = flat[labelled[:, 1] * 96 + labelled[:, 0]]
        for target in targets:
            assert np.abs(carried_labels - target).max(axis=1).min() <= 1.5
        carried += len(targets)
        assert item["warped_valid_mask"].mean() > 0.2
    assert carried > 20


def test_view_pairs_need_depth_and_kitti_sources(tmp_path: Path, rendered_sequence) -> None:
    assert kitti_synth.main([str(tmp_path), "--frames", "2", "--size", "320x96", "--scenario", "urban"]) == 0
    no_depth = KittiSource([tmp_path / "sequences" / "00"], [rendered_sequence[1]])
    with pytest.raises(DatasetError, match="kitti_synth --depth"):
        PairDataset(no_depth, (64, 96), stereo_prob=0.5)
    with pytest.raises(DatasetError, match="probabilities"):
        PairDataset(KittiSource([rendered_sequence[0]], [rendered_sequence[1]]), (64, 96), stereo_prob=0.7,
                    temporal_prob=0.6)


def test_joint_trains_on_stereo_and_temporal_pairs(tmp_path: Path, rendered_sequence, capsys) -> None:
    sequence, points = (str(p) for p in rendered_sequence)
    run = tmp_path / "run"
    tiny = ["--img-size", "64x96", "--device", "cpu", "--log-every", "1000", "--steps", "3", "--batch", "2"]
    assert yolopoint_train.main(["joint", str(run), "--kitti", sequence, "--points", points, "--stereo", "0.5",
                                 "--temporal", "0.5", "--mosaic", "0", *tiny]) == 0
    with open(run / "log.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3
    assert all(float(row[k]) > 0 for row in rows for k in ("det", "det_warp", "desc_corr", "desc_ncorr"))
    load_checkpoint(run / "last.pth.tar")

    assert kitti_synth.main([str(tmp_path / "plain"), "--frames", "2", "--size", "320x96"]) == 0
    assert yolopoint_train.main(["joint", str(tmp_path / "refused"), "--kitti", str(tmp_path / "plain/sequences/00"),
                                 "--points", points, "--temporal", "0.5", *tiny]) == 2
    assert "kitti_synth --depth" in capsys.readouterr().err


def test_view_pair_eval_scores_true_views_and_not_mismatched_ones(rendered_sequence, capsys) -> None:
    sequence_dir = str(rendered_sequence[0])
    assert view_pair_eval.main([sequence_dir, "--frontend", "orb", "--every", "1", "--json"]) == 0
    results = {r["kind"]: r for r in json.loads(capsys.readouterr().out)["results"]}
    assert results["stereo"]["pairs"] == 4 and results["temporal"]["pairs"] == 2
    # Measured: ORB precision 0.92 stereo (120 correct per pair), 0.85 temporal on this 320×96 urban sequence.
    assert results["stereo"]["precision"] > 0.6 and results["stereo"]["median_correct"] >= 20
    assert results["temporal"]["precision"] > 0.3
    # The same check against views that are not related by that geometry finds almost nothing correct.
    sequence = KittiSequence(sequence_dir)
    true = sequence_views(sequence, 0, "stereo")
    wrong = dataclasses.replace(true, second=sequence.image(3, 1), depth_second=sequence.depth(3, 1))
    orb = make_frontend("orb")
    right, mismatched = score_views(orb, true), score_views(orb, wrong)
    assert mismatched.correct < 0.2 * right.correct
    assert view_pair_eval.main([str(Path(sequence_dir).parent / "missing"), "--frontend", "orb"]) == 2
    # --yolopoint settings are checked like vo_offline's: an unknown one is a one-line error naming the fix.
    assert view_pair_eval.main([sequence_dir, "--frontend", "orb", "--yolopoint", "backend"]) == 2
    assert "write NAME=VALUE" in capsys.readouterr().err
