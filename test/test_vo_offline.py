"""`vo_offline`: outputs and messages on the tiny wall sequence, then the acceptance runs on the synthetic
KITTI world (kitti_synth) scored with the KITTI metrics."""

import csv
import os
import subprocess
import sys

import numpy as np
import pytest
from wall_world import STEP_M, write_wall_sequence

from yolopoint_ros.data.poses import read_poses
from yolopoint_ros.features.yolopoint_config import parse_settings
from yolopoint_ros.tools.vo_offline import CSV_COLUMNS, main

WALL_FRAMES = 8


@pytest.fixture(scope="module")
def wall_sequence(tmp_path_factory):
    return write_wall_sequence(tmp_path_factory.mktemp("wall"), WALL_FRAMES, labels=True)


def read_rows(path) -> list[dict]:
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


def test_stereo_run_writes_trajectory_and_timings_and_says_what_it_used(wall_sequence, tmp_path, capsys):
    trajectory, timings = tmp_path / "traj.txt", tmp_path / "timings.csv"
    assert main([str(wall_sequence), "--output", str(trajectory), "--timings", str(timings), "--frontend", "orb"]) == 0
    out = capsys.readouterr()
    assert "frontend orb," in out.out
    assert "mode stereo" in out.out and "scale source: stereo baseline (metric)" in out.out
    assert "box motion check on, motion prior 65 m/s², carry-over on" in out.out  # the defaults, stated
    assert f"{WALL_FRAMES}/{WALL_FRAMES} frames" in out.err  # the progress bar
    poses = read_poses(trajectory)
    assert poses.shape == (WALL_FRAMES, 4, 4)
    # measured: 1 cm after 7 steps of 0.1 m
    np.testing.assert_allclose(poses[:, 0, 3], STEP_M * np.arange(WALL_FRAMES), atol=0.03)
    rows = read_rows(timings)
    assert tuple(rows[0]) == CSV_COLUMNS
    assert [row["state"] for row in rows] == ["initializing"] + ["ok"] * (WALL_FRAMES - 1)
    assert all(int(row["inliers"]) >= 30 and float(row["frontend_ms"]) > 0 for row in rows[1:])
    assert all(row["dynamic_removed"] == "0" for row in rows)  # ORB has no boxes


def test_gt_boxes_remove_keypoints_and_frames_select_a_range(wall_sequence, tmp_path, capsys):
    trajectory, timings = tmp_path / "traj.txt", tmp_path / "timings.csv"
    assert main([str(wall_sequence), "--output", str(trajectory), "--timings", str(timings), "--frontend", "orb",
                 "--boxes", "gt", "--frames", "2:6", "--no-progress", "--no-box-motion-check",
                 "--no-motion-prior", "--no-carry-over"]) == 0
    assert "box motion check off, motion prior off, carry-over off" in capsys.readouterr().out
    rows = read_rows(timings)
    assert [int(row["frame"]) for row in rows] == [2, 3, 4, 5]
    assert all(int(row["dynamic_removed"]) > 20 for row in rows)
    assert len(read_poses(trajectory)) == 4
    # The wall world's boxed object stands still: with the box motion check (the default) it is found static
    # once a frame has a pose to test it against, and its keypoints are kept.
    assert main([str(wall_sequence), "--output", str(trajectory), "--timings", str(timings), "--frontend", "orb",
                 "--boxes", "gt", "--frames", "2:6", "--no-progress"]) == 0
    removed = [int(row["dynamic_removed"]) for row in read_rows(timings)]
    assert removed[0] > 20 and min(removed[1:]) == 0, removed


def test_mono_with_ground_truth_scale_states_its_scale_source(wall_sequence, tmp_path, capsys):
    trajectory = tmp_path / "traj.txt"
    assert main([str(wall_sequence), "--output", str(trajectory), "--frontend", "orb", "--mode", "mono",
                 "--scale", "gt", "--no-progress"]) == 0
    assert "scale source: ground-truth step lengths" in capsys.readouterr().out
    poses = read_poses(trajectory)
    assert np.all(np.isfinite(poses))
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    np.testing.assert_allclose(steps, STEP_M, rtol=1e-6)


def test_mono_with_the_camera_height_states_it_and_writes_the_ground_columns(wall_sequence, tmp_path, capsys):
    trajectory, timings = tmp_path / "traj.txt", tmp_path / "timings.csv"
    assert main([str(wall_sequence), "--output", str(trajectory), "--timings", str(timings), "--frontend", "orb",
                 "--mode", "mono", "--scale", "camera_height", "--camera-height", "1.2", "--no-progress"]) == 0
    assert "scale source: the ground plane 1.2 m under the camera (metric)" in capsys.readouterr().out
    rows = read_rows(timings)
    assert all(int(row["ground_points"]) >= 0 and float(row["scale_correction"]) > 0 for row in rows)
    assert np.all(np.isfinite(read_poses(trajectory)))


@pytest.mark.parametrize(("extra", "message"), [
    (["--frontend", "yolopoint", "--weights", "missing.pth.tar"], "missing.pth.tar: checkpoint not found"),
    (["--frames", "3"], "--frames"),
    (["--yolopoint", "nms=3"], "write NAME=VALUE with NAME one of detection_threshold"),
    (["--yolopoint", "nms_radius=wide"], "nms_radius takes a int"),
    (["--frames", "50:60"], "select no frame"),
    (["--frontend", "orb", "--yolopoint", "nms_radius=8"], "configure the yolopoint frontend, not orb"),
    (["--frontend", "sift", "--weights", "w.pth.tar"], "configure the yolopoint frontend, not sift"),
])
def test_errors_name_the_fix(wall_sequence, tmp_path, capsys, extra, message):
    assert main([str(wall_sequence), "--output", str(tmp_path / "t.txt"), *extra]) == 2
    assert message in capsys.readouterr().err


def test_missing_sequence_and_missing_labels(tmp_path, capsys):
    assert main([str(tmp_path / "nope"), "--output", str(tmp_path / "t.txt")]) == 2
    assert "sequence folder not found" in capsys.readouterr().err
    unlabelled = write_wall_sequence(tmp_path / "kitti", 2)
    assert main([str(unlabelled), "--output", str(tmp_path / "t.txt"), "--boxes", "gt"]) == 2
    assert "labels" in capsys.readouterr().err


def test_runs_as_a_module(wall_sequence, tmp_path):
    trajectory = tmp_path / "traj.txt"
    done = subprocess.run([sys.executable, "-m", "yolopoint_ros.tools.vo_offline", str(wall_sequence),
                           "--output", str(trajectory), "--frames", "0:3"], capture_output=True, text=True,
                          env=os.environ.copy(), timeout=120)
    assert done.returncode == 0, done.stderr
    assert len(read_poses(trajectory)) == 3


# ------------------------------------------------------------------- acceptance on the synthetic KITTI world
# Half-size images (620×188, intrinsics scaled by kitti_synth) and 1000 ORB features keep the suite fast
# (rendering dominates); full-size numbers are in the README/report with their commands.
SYNTH_SIZE = "620x188"
SYNTH_FRAMES = {"urban": 300, "alongside": 150}
FAST_ORB = ("--frontend", "orb", "--num-features", "1000")


@pytest.fixture(scope="session")
def synth_sequences(tmp_path_factory):
    """kitti_synth urban and alongside (seed 0), rendered once per session: {scenario: sequence folder}."""
    from yolopoint_ros.tools import kitti_synth

    folders = {}
    for scenario, frames in SYNTH_FRAMES.items():
        root = tmp_path_factory.mktemp(f"synth_{scenario}")
        assert kitti_synth.main([str(root), "--frames", str(frames), "--seed", "0", "--scenario", scenario,
                                 "--size", SYNTH_SIZE]) == 0
        folders[scenario] = root / "sequences" / "00"
    return folders


def run_and_evaluate(seq_dir, output, *extra: str, align: str = "se3") -> dict:
    from yolopoint_ros.eval.odometry import evaluate

    assert main([str(seq_dir), "--output", str(output), "--no-progress", *FAST_ORB, *extra]) == 0
    estimated = read_poses(output)
    assert np.all(np.isfinite(estimated))
    return evaluate(read_poses(seq_dir.parent.parent / "poses" / "00.txt"), estimated, align)


def test_orb_stereo_on_urban_meets_two_percent(synth_sequences, tmp_path):
    metrics = run_and_evaluate(synth_sequences["urban"], tmp_path / "traj.txt")
    assert metrics["frames"] == 300
    # measured: t_rel 1.25 % at 620×188 with 1000 features (0.30 % at 1241×376 with 2000)
    assert metrics["t_rel_percent"] <= 2.0


def test_gt_boxes_at_least_halve_the_error_alongside_a_truck(synth_sequences, tmp_path):
    unfiltered = run_and_evaluate(synth_sequences["alongside"], tmp_path / "none.txt", "--boxes", "none")
    filtered = run_and_evaluate(synth_sequences["alongside"], tmp_path / "gt.txt", "--boxes", "gt")
    # measured: t_rel 84 % without filtering, 11.5 % with gt boxes (the truck hides most static structure)
    assert filtered["t_rel_percent"] <= 0.5 * unfiltered["t_rel_percent"]


def test_mono_on_urban_with_ground_truth_scale_has_no_nan_and_says_so(synth_sequences, tmp_path, capsys):
    metrics = run_and_evaluate(synth_sequences["urban"], tmp_path / "mono.txt", "--mode", "mono", "--scale", "gt",
                               "--frames", "0:150", align="sim3")
    assert "scale source: ground-truth step lengths" in capsys.readouterr().out
    assert metrics["frames"] == 150 and np.isfinite(metrics["t_rel_percent"])
    # Only sanity is asserted: at 620×188 with 1000 ORB features the mono map drifts (see test_mono.py)


def test_yolopoint_frontend_runs_from_a_weights_file_with_its_settings_and_the_given_ones(wall_sequence, tmp_path,
                                                                                         capsys):
    """The wiring (random weights in the official layout): --frontend yolopoint --weights W loads the file and runs
    every frame, with the official keypoint settings except the one --yolopoint sets."""
    import torch
    from official_checkpoint import write_official_checkpoint

    from yolopoint_ros.classes import KITTI_CLASSES
    from yolopoint_ros.model import build_model
    from yolopoint_ros.model.optimize import default_backend

    torch.manual_seed(0)
    weights = write_official_checkpoint(tmp_path / "random_n.pth.tar",
                                        build_model("n", num_classes=len(KITTI_CLASSES)).eval(), KITTI_CLASSES)
    trajectory, timings = tmp_path / "traj.txt", tmp_path / "timings.csv"
    assert main([str(wall_sequence), "--output", str(trajectory), "--timings", str(timings), "--frontend",
                 "yolopoint", "--weights", str(weights), "--device", "cpu", "--frames", "0:3", "--no-progress",
                 "--yolopoint", "detection_threshold=0.0"]) == 0  # a random network's points are all below 0.12
    auto = default_backend(torch.device("cpu"))  # onnx with the onnx extra, else fused
    assert (f"frontend yolopoint, weights {weights}, detection_threshold 0.0 (explicit), nms_radius 8 (official "
            f"defaults), conf_thres_box 0.4 (official defaults), backend {auto} (auto), mode stereo"
            ) in capsys.readouterr().out
    assert len(read_poses(trajectory)) == 3 and np.all(np.isfinite(read_poses(trajectory)))
    assert len(read_rows(timings)) == 3


def test_yolopoint_settings_are_read_as_their_field_types():
    assert parse_settings(["detection_threshold=0.015", "nms_radius=4", "agnostic_nms=false", "backend=eager"]) == {
        "detection_threshold": 0.015, "nms_radius": 4, "agnostic_nms": False, "backend": "eager"}
    assert parse_settings(None) == {}
