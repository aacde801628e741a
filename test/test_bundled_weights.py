"""The bundled default model: shipped in the package, small, loaded when no weights are given, and still as
good as measured on held-out synthetic frames (a guard for the next retraining; see the README's model card)."""

from pathlib import Path

import numpy as np
import pytest
from synthetic_world import render

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.data.poses import read_poses
from yolopoint_ros.eval.detection import evaluate_detections
from yolopoint_ros.eval.trajectory_metrics import frame_to_frame_errors, rmse
from yolopoint_ros.features.factory import DEFAULT_FRONTEND, make_frontend
from yolopoint_ros.model import load_checkpoint
from yolopoint_ros.model.weights import BUNDLED_WEIGHTS, resolve_weights
from yolopoint_ros.tools import vo_offline

HELD_OUT_FRAMES = 6
MIN_CAR_HEIGHT_PX = 25  # detection_eval's --min-height: smaller boxes are not scored
# Measured with the bundled model on these 6 frames: 7 of 9 cars found, 281-348 keypoints, 0.06 m end-point
# error after 4.8 m. The limits leave room for a retrained model that is no worse.
CAR_RECALL_MIN = 0.5
MIN_KEYPOINTS = 200
MAX_DRIFT_M = 0.25
# Where the paper says learned keypoints should win: 40 frames (93 m) of held-out `highway` seed 45, stereo. Measured
# frame-to-frame translation error (RMSE, kitti_eval's rpe_trans_m): bundled YOLOPoint-N 0.077 m, ORB 0.177 m
# (0.44x: ORB's median step is as good, a few of its steps fail on the rails; t_rel over the 300 frames of that seed
# then 1.51 against 6.00 %, today 0.328 against 8.40 %: README, "Stereo on the held-out set").
HIGHWAY_FRAMES = 40
MAX_STEP_ERROR_VS_ORB = 0.7


def test_the_bundled_checkpoint_is_a_small_official_layout_yolopoint_n():
    assert BUNDLED_WEIGHTS.is_file()
    assert BUNDLED_WEIGHTS.stat().st_size < 20 * 2**20
    _, info = load_checkpoint(BUNDLED_WEIGHTS)  # strict, weights_only
    assert info.variant == "n" and tuple(info.names) == KITTI_CLASSES


def test_empty_weights_mean_the_bundled_model_of_the_default_frontend():
    assert resolve_weights(None) == resolve_weights("") == BUNDLED_WEIGHTS
    assert resolve_weights("mine.pth.tar") == Path("mine.pth.tar")
    assert DEFAULT_FRONTEND == "yolopoint"
    assert tuple(make_frontend("yolopoint", device="cpu").class_names) == KITTI_CLASSES


@pytest.fixture(scope="module")
def held_out(tmp_path_factory) -> Path:
    """Seed 0 of `alongside` (a truck passes, cars park): training used seeds 101-108 only."""
    return render(tmp_path_factory.mktemp("held_out"), "alongside", 0, HELD_OUT_FRAMES).path


def test_on_held_out_frames_it_finds_the_cars_and_enough_keypoints(held_out):
    sequence = KittiSequence(held_out)
    frontend = make_frontend("yolopoint", device="cpu")
    features = [frontend.detect([sequence.image(i, 0)])[0] for i in range(HELD_OUT_FRAMES)]
    cars = evaluate_detections([f.boxes for f in features], [sequence.gt_boxes(i) for i in range(HELD_OUT_FRAMES)],
                               KITTI_CLASSES, iou_threshold=0.5, min_gt_height_px=MIN_CAR_HEIGHT_PX)["Car"]
    assert cars.num_gt > 0
    assert cars.true_positives / cars.num_gt >= CAR_RECALL_MIN, cars  # at the deployed box threshold
    keypoints = [len(f) for f in features]
    assert min(keypoints) >= MIN_KEYPOINTS, keypoints


def test_vo_offline_runs_the_bundled_model_by_default(held_out, tmp_path, capsys):
    trajectory = tmp_path / "t.txt"
    assert vo_offline.main([str(held_out), "--output", str(trajectory), "--no-progress"]) == 0
    assert "frontend yolopoint (default), weights bundled" in capsys.readouterr().out
    poses = read_poses(trajectory)
    gt = KittiSequence(held_out).poses
    assert poses.shape == (HELD_OUT_FRAMES, 4, 4)
    drift = np.linalg.norm(poses[-1, :3, 3] - gt[-1, :3, 3])
    assert drift < MAX_DRIFT_M, drift


def test_on_a_held_out_highway_it_beats_orb(tmp_path):
    sequence = render(tmp_path, "highway", 45, HIGHWAY_FRAMES).path
    gt = read_poses(tmp_path / "poses" / "00.txt")
    step_error_m = {}
    for frontend in ("yolopoint", "orb"):
        trajectory = tmp_path / f"{frontend}.txt"
        assert vo_offline.main([str(sequence), "--output", str(trajectory), "--frontend", frontend,
                                "--no-progress"]) == 0
        step_error_m[frontend] = rmse(frame_to_frame_errors(gt, read_poses(trajectory))[0])
    assert step_error_m["yolopoint"] <= MAX_STEP_ERROR_VS_ORB * step_error_m["orb"], step_error_m
