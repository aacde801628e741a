"""KITTI odometry metrics and the kitti_eval tool: devkit t_rel/r_rel, ATE/RPE after alignment, output, plot."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from yolopoint_ros.data.poses import read_poses, write_poses
from yolopoint_ros.errors import ConfigError, DatasetError
from yolopoint_ros.eval import evaluate
from yolopoint_ros.eval.alignment import umeyama_alignment
from yolopoint_ros.eval.kitti_metrics import KITTI_SEGMENT_LENGTHS_M, usable_segment_lengths
from yolopoint_ros.tools import kitti_eval

METRIC_KEYS = ("t_rel_percent", "r_rel_deg_per_100m", "ate_rmse_m", "rpe_trans_m", "rpe_rot_deg")


def rotation_y(angle_rad: float) -> np.ndarray:
    """Yaw of a KITTI camera (y points down): turns the forward axis z towards x."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_about(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle_rad) * k + (1 - math.cos(angle_rad)) * k @ k


def pose(rotation: np.ndarray, translation) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


def chain(steps: list[np.ndarray]) -> np.ndarray:
    """N+1 poses T_world_cam from N camera-frame steps T_prev_cam, starting at the identity."""
    poses = [np.eye(4)]
    for step in steps:
        poses.append(poses[-1] @ step)
    return np.array(poses)


def straight_line(frames: int, step_m: float = 1.0) -> np.ndarray:
    return chain([pose(np.eye(3), [0.0, 0.0, step_m])] * (frames - 1))


def drive(rng: np.random.Generator, frames: int) -> np.ndarray:
    """A car-like drive: varying speed and yaw rate, a little pitch; about 1.2 m per frame."""
    steps = []
    for i in range(frames - 1):
        yaw = 0.03 * math.sin(i / 25.0) + rng.normal(0, 0.002)
        pitch = rng.normal(0, 0.001)
        step_rotation = rotation_y(yaw) @ rotation_about(np.array([1.0, 0, 0]), pitch)
        steps.append(pose(step_rotation, [rng.normal(0, 0.02), rng.normal(0, 0.01), 1.2 + 0.3 * rng.random()]))
    return chain(steps)


def noisy_estimate(rng: np.random.Generator, gt: np.ndarray) -> np.ndarray:
    """gt's frame-to-frame motions with small errors, chained: drifts like a real VO."""
    steps = []
    for i in range(len(gt) - 1):
        step = np.linalg.inv(gt[i]) @ gt[i + 1]
        noise = pose(rotation_about(rng.normal(size=3), abs(rng.normal(0, 0.002))), rng.normal(0, 0.02, size=3))
        steps.append(step @ noise)
    return chain(steps)


def devkit_reference(gt: np.ndarray, est: np.ndarray) -> tuple[float, float, int]:
    """Line-by-line port of calcSequenceErrors + the mean of evaluate_odometry.cpp: (t_err, r_err, count)."""
    dist = [0.0]
    for i in range(1, len(gt)):
        dx, dy, dz = gt[i - 1][:3, 3] - gt[i][:3, 3]
        dist.append(dist[i - 1] + math.sqrt(dx * dx + dy * dy + dz * dz))
    t_errs, r_errs = [], []
    for first_frame in range(0, len(gt), 10):
        for length in KITTI_SEGMENT_LENGTHS_M:
            last_frame = next((i for i in range(first_frame, len(dist)) if dist[i] > dist[first_frame] + length), -1)
            if last_frame == -1:
                continue
            pose_delta_gt = np.linalg.inv(gt[first_frame]) @ gt[last_frame]
            pose_delta_result = np.linalg.inv(est[first_frame]) @ est[last_frame]
            pose_error = np.linalg.inv(pose_delta_result) @ pose_delta_gt
            d = 0.5 * (pose_error[0, 0] + pose_error[1, 1] + pose_error[2, 2] - 1.0)
            r_errs.append(math.acos(max(min(d, 1.0), -1.0)) / length)
            t_errs.append(float(np.linalg.norm(pose_error[:3, 3])) / length)
    return float(np.mean(t_errs)), float(np.mean(r_errs)), len(t_errs)


def segment_starts(frames: int, length_m: float) -> list[int]:
    """Starts (every 10 frames) of a 1 m-per-frame line whose segment of length_m ends inside the run.

    Distances are whole metres, so the devkit's `>` ends a segment at first + length + 1.
    """
    return [f for f in range(0, frames, 10) if f + length_m + 1 <= frames - 1]


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    rc = kitti_eval.main(list(argv))
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


@pytest.fixture(scope="module")
def drive_files(tmp_path_factory):
    """A 400-frame (≈540 m) drive and a drifting estimate of it, as KITTI pose files."""
    rng = np.random.default_rng(7)
    gt = drive(rng, 400)
    est = noisy_estimate(rng, gt)
    folder = tmp_path_factory.mktemp("drive")
    write_poses(folder / "gt.txt", gt)
    write_poses(folder / "est.txt", est)
    return folder / "gt.txt", folder / "est.txt", gt, est


@pytest.mark.parametrize("align", ["se3", "sim3"])
def test_identical_trajectories_give_zero_errors(align):
    gt = drive(np.random.default_rng(1), 300)
    result = evaluate(gt, gt, align)
    for key in METRIC_KEYS:
        assert abs(result[key]) < 1e-9, key
    assert result["alignment_scale"] == pytest.approx(1.0, abs=1e-12)
    assert result["segments"] > 0


def test_constant_scale_drift_gives_expected_t_rel():
    frames, scale = 301, 1.05
    gt = straight_line(frames)
    est = gt.copy()
    est[:, :3, 3] *= scale
    # error = inv(delta_est) delta_gt = [I, (1 - s) t_gt]: |1 - s| (L + 1) / L per segment of length L.
    expected = [abs(1 - scale) * (length + 1) / length for length in (100, 200) for _ in segment_starts(frames, length)]
    result = evaluate(gt, est)
    assert result["segment_lengths_m"] == [100.0, 200.0]
    assert result["segments"] == len(expected)
    assert result["t_rel_percent"] == pytest.approx(100 * np.mean(expected), rel=1e-9)
    assert result["r_rel_deg_per_100m"] == pytest.approx(0.0, abs=1e-9)
    assert result["rpe_trans_m"] == pytest.approx(abs(1 - scale), rel=1e-9)


def test_scale_ratio_is_the_estimated_over_the_true_distance_of_each_segment():
    frames = 301
    gt = straight_line(frames)
    # A mono scale that shrinks linearly from 1.2 to 0.8 along the run: step k has length 1.2 - 0.4 k / 299.
    scales = np.linspace(1.2, 0.8, frames - 1)
    est = chain([pose(np.eye(3), [0.0, 0.0, s]) for s in scales])
    expected = [scales[first:first + int(length) + 1].mean() for length in (100, 200)
                for first in segment_starts(frames, length)]
    result = evaluate(gt, est)
    assert result["scale_ratio_mean"] == pytest.approx(np.mean(expected), rel=1e-9)
    assert result["scale_ratio_std"] == pytest.approx(np.std(expected), rel=1e-9)
    # Sim(3) removes the mean scale, not its drift.
    similar = evaluate(gt, est, "sim3")
    assert similar["scale_ratio_std"] == pytest.approx(similar["alignment_scale"] * np.std(expected), rel=1e-6)
    assert similar["scale_ratio_std"] > 0.05
    halved = gt.copy()
    halved[:, :3, 3] *= 0.5
    exact = evaluate(gt, halved, "sim3")  # a constant scale: ratio 1 on every segment after the fit
    assert exact["scale_ratio_mean"] == pytest.approx(1.0, rel=1e-9) and exact["scale_ratio_std"] < 1e-9


def test_sim3_text_output_reports_the_scale_drift(drive_files, capsys):
    gt_path, est_path, _, _ = drive_files
    rc, out, _ = run_cli(capsys, "--gt", str(gt_path), "--est", str(est_path), "--align", "sim3")
    assert rc == 0
    (line,) = [line for line in out.splitlines() if line.startswith("scale ")]
    assert "±" in line and "est / gt distance travelled over the t_rel segments" in line


def test_constant_sideways_offset_per_frame_gives_expected_t_rel():
    frames, offset_m = 301, 0.02
    gt = straight_line(frames)
    est = chain([pose(np.eye(3), [offset_m, 0.0, 1.0])] * (frames - 1))
    # Over k frames est is off by k * offset sideways; a segment of length L spans k = L + 1 frames.
    expected = [offset_m * (length + 1) / length for length in (100, 200) for _ in segment_starts(frames, length)]
    result = evaluate(gt, est)
    assert result["t_rel_percent"] == pytest.approx(100 * np.mean(expected), rel=1e-9)
    assert result["r_rel_deg_per_100m"] == pytest.approx(0.0, abs=1e-9)


def test_constant_yaw_drift_gives_expected_r_rel_and_t_rel():
    frames, yaw_rad = 301, 0.001
    gt = straight_line(frames)
    est = chain([pose(rotation_y(yaw_rad), [0.0, 0.0, 1.0])] * (frames - 1))
    t_expected, r_expected = [], []
    for length in (100, 200):
        k = length + 1  # frames spanned
        # est moves along an arc: chord = sin(kω/2)/sin(ω/2), heading of the chord (k-1)ω/2.
        chord = math.sin(k * yaw_rad / 2) / math.sin(yaw_rad / 2)
        miss = math.sqrt(k * k + chord * chord - 2 * k * chord * math.cos((k - 1) * yaw_rad / 2))
        for _ in segment_starts(frames, length):
            t_expected.append(miss / length)
            r_expected.append(k * yaw_rad / length)
    result = evaluate(gt, est)
    assert result["t_rel_percent"] == pytest.approx(100 * np.mean(t_expected), rel=1e-7)
    assert result["r_rel_deg_per_100m"] == pytest.approx(100 * math.degrees(np.mean(r_expected)), rel=1e-9)
    assert result["rpe_rot_deg"] == pytest.approx(math.degrees(yaw_rad), rel=1e-9)


def test_global_offset_and_rotation_change_no_metric():
    gt = drive(np.random.default_rng(2), 200)
    moved = pose(rotation_about(np.array([0.3, 1.0, -0.2]), 0.7), [5.0, -2.0, 30.0]) @ gt
    result = evaluate(gt, moved)
    for key in METRIC_KEYS:
        assert abs(result[key]) < 1e-9, key


@settings(max_examples=15, deadline=None)
@given(
    axis=st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda a: np.linalg.norm(a) > 0.1),
    angle=st.floats(-math.pi, math.pi),
    offset=st.lists(st.floats(-100, 100), min_size=3, max_size=3),
)
def test_metrics_do_not_depend_on_the_estimate_world_frame(axis, angle, offset):
    rng = np.random.default_rng(3)
    gt = drive(rng, 120)
    est = noisy_estimate(rng, gt)
    moved = pose(rotation_about(np.array(axis), angle), offset) @ est
    plain, transformed = evaluate(gt, est), evaluate(gt, moved)
    for key in METRIC_KEYS:
        assert transformed[key] == pytest.approx(plain[key], rel=1e-6, abs=1e-9), key


def test_sim3_alignment_removes_a_pure_scale_error():
    gt = drive(np.random.default_rng(4), 250)
    est = gt.copy()
    est[:, :3, 3] *= 0.4  # a mono run with the wrong scale, in its own world frame
    est = pose(rotation_y(1.0), [3.0, 0.0, -1.0]) @ est
    rigid, similar = evaluate(gt, est, "se3"), evaluate(gt, est, "sim3")
    assert rigid["ate_rmse_m"] > 10 and rigid["t_rel_percent"] > 50
    for key in METRIC_KEYS:
        assert abs(similar[key]) < 1e-9, key
    assert similar["alignment_scale"] == pytest.approx(2.5, rel=1e-9)
    assert similar["alignment"] == "sim3"


def test_segments_match_a_literal_port_of_the_devkit(drive_files):
    _, _, gt, est = drive_files
    t_err, r_err, count = devkit_reference(gt, est)
    result = evaluate(gt, est)
    assert result["segments"] == count
    assert result["t_rel_percent"] == pytest.approx(100 * t_err, rel=1e-9)
    assert result["r_rel_deg_per_100m"] == pytest.approx(100 * math.degrees(r_err), rel=1e-9)
    assert result["segment_lengths_m"] == [100.0, 200.0, 300.0, 400.0, 500.0]


def test_umeyama_recovers_a_known_similarity():
    rng = np.random.default_rng(5)
    source = rng.normal(size=(50, 3)) * 10
    rotation = rotation_about(np.array([1.0, 2.0, 3.0]), 2.0)
    target = 1.7 * source @ rotation.T + np.array([1.0, -4.0, 2.5])
    fit = umeyama_alignment(source, target, "sim3")
    assert fit.scale == pytest.approx(1.7, rel=1e-12)
    np.testing.assert_allclose(fit.rotation, rotation, atol=1e-12)
    np.testing.assert_allclose(fit.apply_to_points(source), target, atol=1e-9)


@pytest.mark.parametrize("align", ["se3", "sim3"])
def test_ate_and_rpe_agree_with_evo_on_the_same_files(drive_files, capsys, align):
    file_interface = pytest.importorskip("evo.tools.file_interface")
    metrics = pytest.importorskip("evo.core.metrics")
    gt_path, est_path, _, _ = drive_files
    reference = file_interface.read_kitti_poses_file(str(gt_path))
    estimate = file_interface.read_kitti_poses_file(str(est_path))
    estimate.align(reference, correct_scale=align == "sim3")
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((reference, estimate))
    rpe_trans = metrics.RPE(metrics.PoseRelation.translation_part, delta=1, delta_unit=metrics.Unit.frames)
    rpe_trans.process_data((reference, estimate))
    rpe_rot = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, delta=1, delta_unit=metrics.Unit.frames)
    rpe_rot.process_data((reference, estimate))

    rc, out, _ = run_cli(capsys, "--gt", str(gt_path), "--est", str(est_path), "--align", align, "--json")
    assert rc == 0
    result = json.loads(out)
    assert result["ate_rmse_m"] > 0.5  # a real drift, not a trivially zero comparison
    assert result["ate_rmse_m"] == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)
    assert result["rpe_trans_m"] == pytest.approx(rpe_trans.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)
    assert result["rpe_rot_deg"] == pytest.approx(rpe_rot.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)


def test_text_output_names_each_metric_with_unit_and_protocol(drive_files, capsys):
    gt_path, est_path, _, _ = drive_files
    rc, out, _ = run_cli(capsys, "--gt", str(gt_path), "--est", str(est_path))
    assert rc == 0
    lines = out.splitlines()
    t_rel = next(line for line in lines if line.startswith("t_rel "))
    assert " % (KITTI devkit, 100–500 m segments, start every 10 frames" in t_rel
    assert any(line.startswith("r_rel ") and " deg/100 m (KITTI devkit" in line for line in lines)
    assert any(line.startswith("ate_rmse ") and " m (RMSE of positions after SE(3) Umeyama" in line for line in lines)
    assert any(line.startswith("rpe_trans ") and " m (RMSE over 399 consecutive frame pairs" in line for line in lines)
    assert any(line.startswith("rpe_rot ") and " deg (RMSE over 399" in line for line in lines)
    assert "note: trajectory" in out and "600–800 m need a longer trajectory" in out


def test_mono_flag_implies_sim3(drive_files, capsys):
    gt_path, est_path, _, _ = drive_files
    rc, out, _ = run_cli(capsys, "--gt", str(gt_path), "--est", str(est_path), "--mono", "--json")
    assert rc == 0
    assert json.loads(out)["alignment"] == "sim3"


def test_json_output_has_the_documented_keys(drive_files, capsys):
    gt_path, est_path, _, _ = drive_files
    rc, out, _ = run_cli(capsys, "--gt", str(gt_path), "--est", str(est_path), "--json")
    assert rc == 0
    result = json.loads(out)
    for key in (*METRIC_KEYS, "frames", "segment_lengths_m", "alignment", "notes", "protocols"):
        assert key in result, key
    assert result["frames"] == 400 and result["alignment"] == "se3"
    assert all(isinstance(result[key], float) for key in METRIC_KEYS)


def test_short_trajectory_is_evaluated_on_scaled_lengths_and_says_so(tmp_path, capsys):
    gt = straight_line(81, step_m=0.5)  # 40 m
    est = gt.copy()
    est[:, :3, 3] *= 1.1
    write_poses(tmp_path / "gt.txt", gt)
    write_poses(tmp_path / "est.txt", est)
    rc, out, _ = run_cli(capsys, "--gt", str(tmp_path / "gt.txt"), "--est", str(tmp_path / "est.txt"))
    assert rc == 0
    assert "shorter than the devkit's 100 m: segment lengths divided by 10 (10–30 m)" in out
    assert "KITTI devkit with lengths divided by 10 (run under 100 m), 10–30 m segments" in out
    result = evaluate(gt, est)
    assert result["short_trajectory"] and result["segment_lengths_m"] == [10.0, 20.0, 30.0]
    assert result["t_rel_percent"] == pytest.approx(10.0, rel=0.05)


def test_trajectory_shorter_than_a_centimetre_reports_no_segment_metrics(capsys, tmp_path):
    gt = straight_line(5, step_m=0.001)
    write_poses(tmp_path / "gt.txt", gt)
    rc, out, _ = run_cli(capsys, "--gt", str(tmp_path / "gt.txt"), "--est", str(tmp_path / "gt.txt"))
    assert rc == 0
    assert "t_rel     n/a %" in out and "too short for any segment" in out
    assert evaluate(gt, gt)["t_rel_percent"] is None


@pytest.mark.parametrize(
    ("length_m", "expected"),
    [
        (900.0, KITTI_SEGMENT_LENGTHS_M),
        (350.0, (100.0, 200.0, 300.0)),
        (100.0, tuple(range(10, 90, 10))),
        (5.0, (1.0, 2.0, 3.0, 4.0)),
        (0.01, ()),
    ],
)
def test_usable_segment_lengths(length_m, expected):
    assert usable_segment_lengths(length_m)[0] == tuple(float(v) for v in expected)


def test_shorter_estimate_is_evaluated_on_the_common_prefix(drive_files, tmp_path, capsys):
    gt_path, _, gt, est = drive_files
    write_poses(tmp_path / "cut.txt", est[:250])
    rc, out, _ = run_cli(capsys, "--gt", str(gt_path), "--est", str(tmp_path / "cut.txt"), "--json")
    assert rc == 0
    result = json.loads(out)
    assert result["frames"] == 250 and result["gt_frames"] == 400
    assert "est has 250 poses, gt 400: evaluated on the common prefix (frames 0–249)" in result["notes"]
    assert result["t_rel_percent"] == pytest.approx(
        evaluate(gt[:250], est[:250])["t_rel_percent"], rel=1e-7
    )  # files keep 10 digits


def test_longer_estimate_is_a_clear_error(drive_files, tmp_path, capsys):
    _, est_path, gt, _ = drive_files
    write_poses(tmp_path / "gt_cut.txt", gt[:100])
    rc, out, err = run_cli(capsys, "--gt", str(tmp_path / "gt_cut.txt"), "--est", str(est_path))
    assert rc == 2 and out == ""
    assert "estimated trajectory has 400 poses but ground truth only 100" in err
    with pytest.raises(DatasetError, match="same sequence"):
        evaluate(gt[:100], gt)


def test_bad_inputs_raise_errors_that_name_the_fix():
    gt = straight_line(20)
    with pytest.raises(ConfigError, match="se3, sim3"):
        evaluate(gt, gt, "sim2")
    with pytest.raises(DatasetError, match="expected N×4×4"):
        evaluate(gt[:, :2], gt)
    with pytest.raises(DatasetError, match="use --align se3"):
        evaluate(gt, np.tile(np.eye(4), (20, 1, 1)), "sim3")


def test_plot_is_a_valid_png_written_atomically(drive_files, tmp_path):
    gt_path, est_path, _, _ = drive_files
    plot_path = tmp_path / "plots" / "eval.png"
    # Through `python -m` once, so the module entry point is covered; the env (ROS, threads) is inherited.
    completed = subprocess.run(
        [
            sys.executable,
            "-m",
            "yolopoint_ros.tools.kitti_eval",
            "--gt",
            str(gt_path),
            "--est",
            str(est_path),
            "--plot",
            str(plot_path),
        ],
        capture_output=True,
        text=True,
        env=os.environ.copy(),
        timeout=120,
        check=False,
    )
    assert completed.returncode == 0, completed.stderr
    assert f"plot      {plot_path}" in completed.stdout
    with Image.open(plot_path) as image:
        assert image.format == "PNG" and image.size == (1600, 550)
        pixels = np.asarray(image.convert("L"))
    assert pixels.std() > 5  # something was drawn
    assert sorted(p.name for p in plot_path.parent.iterdir()) == ["eval.png"]  # no temporary left behind


def test_trajectory_lines_are_in_the_files_as_they_are_written_and_closing_twice_is_harmless(tmp_path):
    """TrajectoryWriter syncs to the disk only now and then (SYNC_INTERVAL_S), but every line is in the files (the
    operating system's) as soon as write returns: what a killed run leaves is every finished frame."""
    from yolopoint_ros.data.poses import TrajectoryWriter, times_path_for

    poses = drive(np.random.default_rng(5), 30)
    path = tmp_path / "live.txt"
    writer = TrajectoryWriter(path)
    for i, T in enumerate(poses):
        writer.write(T, 0.1 * i)
        assert len(read_poses(path)) == i + 1  # read by another file object, before any sync or close
    np.testing.assert_allclose(read_poses(path), poses, rtol=1e-8, atol=1e-6)
    assert len(times_path_for(path).read_text().splitlines()) == len(poses)
    writer.close()
    writer.close()
    np.testing.assert_allclose(read_poses(path), poses, rtol=1e-8, atol=1e-6)


def test_a_run_that_dropped_frames_is_paired_with_ground_truth_by_stamp(tmp_path, capsys):
    """TrajectoryWriter writes stamps beside the poses; kitti_eval pairs them with times.txt."""
    from yolopoint_ros.data.kitti import write_times
    from yolopoint_ros.data.poses import TrajectoryWriter, times_path_for

    root = tmp_path / "kitti"
    gt = drive(np.random.default_rng(3), 120)
    write_poses(root / "poses" / "00.txt", gt)
    (root / "sequences" / "00").mkdir(parents=True)
    write_times(root / "sequences" / "00" / "times.txt", 0.1 * np.arange(120))
    kept = np.setdiff1d(np.arange(120), np.r_[20:31, 70:75])  # a live run that dropped 16 frames
    est = tmp_path / "live.txt"
    with TrajectoryWriter(est) as writer:
        for i in kept:
            writer.write(gt[i], 0.1 * i)
    assert times_path_for(est) == tmp_path / "live_times.txt"

    code, out, _ = run_cli(capsys, "--gt", str(root / "poses" / "00.txt"), "--est", str(est), "--json")
    summary = json.loads(out)
    assert code == 0 and summary["frames"] == len(kept)
    assert summary["ate_rmse_m"] < 1e-6 and summary["t_rel_percent"] < 1e-6
    assert any("16 of them without an estimate" in note for note in summary["notes"])

    epoch = 1_317_600_000.0  # kitti_to_bag's default --epoch-offset; the first 20 frames dropped too
    times_path_for(est).write_text("".join(f"{0.1 * i + epoch:.9f}\n" for i in kept if i >= 20))
    write_poses(est, gt[kept[kept >= 20]])
    code, out, _ = run_cli(capsys, "--gt", str(root / "poses" / "00.txt"), "--est", str(est), "--json")
    summary = json.loads(out)
    assert code == 0 and summary["frames"] == int(np.count_nonzero(kept >= 20)) and summary["ate_rmse_m"] < 1e-6
    assert any("1317600000.000 s later than the ground truth's" in note for note in summary["notes"])

    write_poses(est, gt[kept])
    times_path_for(est).write_text("".join(f"{0.1 * i + 0.05:.9f}\n" for i in kept))  # half a frame off
    code, _, err = run_cli(capsys, "--gt", str(root / "poses" / "00.txt"), "--est", str(est))
    assert code == 2 and "match no ground-truth stamp" in err
