"""landmark_map as a real process over real DDS, fed by a publisher process of a known world (landmark_world.py):
recovered map points, skipped clouds, TF arriving after the clouds; and the map's spread on known numbers."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import landmark_world as world
import numpy as np
import pytest

from yolopoint_ros.eval.landmarks import LandmarkMap, spread_summary
from yolopoint_ros.ros.landmark_map import main

REPO = Path(__file__).resolve().parents[1]
PLY_TYPES = {"float": "<f4", "double": "<f8", "int": "<i4", "uint": "<u4", "uchar": "u1"}


def read_ply(path: Path) -> np.ndarray:
    """A binary little-endian PLY's vertices, parsed from its header (independently of our writer)."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    lines = data[:end].decode("ascii").splitlines()
    assert lines[0] == "ply" and lines[1] == "format binary_little_endian 1.0"
    count = next(int(line.split()[2]) for line in lines if line.startswith("element vertex"))
    dtype = np.dtype([(line.split()[2], PLY_TYPES[line.split()[1]]) for line in lines if line.startswith("property")])
    assert len(data) - end == count * dtype.itemsize
    return np.frombuffer(data[end:], dtype)


def run_scenario(tmp_path: Path, domain_id: int, tf_delay_s: float, stop_with_sigint: bool,
                 mapper_flags: tuple[str, ...] = ()) -> tuple[dict, dict]:
    """landmark_map and the world publisher as two processes; returns (landmark_map.json, last diagnostics)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
               PYTHONUNBUFFERED="1")
    out = tmp_path / "map"
    command = [sys.executable, "-m", "yolopoint_ros.ros.landmark_map", "--out", str(out), "--tf-timeout", "1.5",
               *mapper_flags]
    if not stop_with_sigint:
        command += ["--idle-timeout", "4"]
    log = open(tmp_path / "landmark_map.log", "w")  # noqa: SIM115 (closed below)
    mapper = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env)
    report = tmp_path / "diagnostics.json"
    try:
        subprocess.run([sys.executable, str(Path(__file__).with_name("landmark_world.py")), "--tf-delay",
                        str(tf_delay_s), "--diagnostics-report", str(report)], env=env, check=True, timeout=60)
        if stop_with_sigint:
            mapper.send_signal(signal.SIGINT)
        assert mapper.wait(timeout=30) == 0
    finally:
        if mapper.poll() is None:
            mapper.kill()
        log.close()
    log_text = (tmp_path / "landmark_map.log").read_text()
    assert (out / "landmark_map.json").exists(), log_text
    assert "receiving: /yolopoint_vo/landmarks and /tf have publishers" in log_text  # what yolopoint_demo waits for
    return json.loads((out / "landmark_map.json").read_text()), json.loads(report.read_text())


def check_map(out: Path, summary: dict, diagnostics: dict, min_waited: int) -> None:
    clouds = world.mapped_clouds()
    expected_observations = sum(len(world.visible(T)[0]) for _, T in clouds)
    seen = np.unique(np.concatenate([world.visible(T)[0] for _, T in clouds]))
    stale = future = 1
    assert summary["clouds_received"] == world.CLOUDS_BEFORE_TF + len(clouds) + stale + future
    assert summary["clouds_mapped"] == len(clouds)
    assert summary["skipped_before_tf"] == world.CLOUDS_BEFORE_TF
    assert summary["extrapolation_errors"] == stale
    assert summary["clouds_waited_for_tf"] >= min_waited
    assert summary["skipped_tf_timeout"] == future
    for reason in ("not_connected", "queue_full", "bad_cloud"):
        assert summary[f"skipped_{reason}"] == 0, reason
    assert summary["tf_rejected"] == 1  # the zero quaternion
    assert summary["observations"] == expected_observations
    assert summary["tracks"] == len(seen)
    assert summary["trajectory_poses"] == len(clouds)
    assert summary["spread_median_m"] < 1e-5 and summary["spread_p90_m"] < 1e-4
    # the node's /diagnostics said the same
    assert diagnostics["clouds_mapped"] == str(len(clouds))
    assert diagnostics["extrapolation_errors"] == str(stale)
    assert diagnostics["skipped_tf_timeout"] == str(future)

    vertices = read_ply(out / "landmarks.ply")
    assert list(vertices.dtype.names) == ["x", "y", "z", "track_id", "observations"]
    np.testing.assert_array_equal(np.sort(vertices["track_id"]), seen)
    truth = world.world_points()[vertices["track_id"] - world.TRACK_ID_OFFSET]
    recovered = np.stack([vertices[a] for a in "xyz"], axis=1).astype(float)
    np.testing.assert_allclose(recovered, truth, atol=1e-4)
    assert vertices["observations"].sum() == expected_observations

    image = cv2.imread(str(out / "landmarks_top.png"))
    assert image is not None and image.shape[0] > 300 and image.shape[1] > 300
    assert not list(out.glob(".*partial"))  # no leftovers of the atomic writes


def test_maps_a_known_world_and_counts_what_tf_cannot_give(tmp_path):
    domain_id = int(os.environ.get("ROS_DOMAIN_ID", "33"))
    summary, diagnostics = run_scenario(tmp_path, domain_id, tf_delay_s=0.0, stop_with_sigint=True)
    # the clouds midway between TF stamps wait for the next TF; so do those before any TF
    check_map(tmp_path / "map", summary, diagnostics, min_waited=world.CLOUDS_BEFORE_TF + len(world.MIDWAY_FRAMES))


def test_clouds_that_come_before_their_tf_wait_for_it(tmp_path):
    domain_id = int(os.environ.get("ROS_DOMAIN_ID", "33")) % 100 + 101  # a domain of its own
    summary, diagnostics = run_scenario(tmp_path, domain_id, tf_delay_s=0.1, stop_with_sigint=False)
    # nearly every cloud comes 100 ms before its TF (a loaded machine may take a TF first now and then)
    check_map(tmp_path / "map", summary, diagnostics,
              min_waited=world.CLOUDS_BEFORE_TF + len(world.MIDWAY_FRAMES) + world.FRAMES // 2)


def test_clouds_whose_frames_never_connect_are_skipped_after_the_timeout(tmp_path):
    domain_id = int(os.environ.get("ROS_DOMAIN_ID", "33")) % 100 + 121
    summary, _ = run_scenario(tmp_path, domain_id, tf_delay_s=0.0, stop_with_sigint=True,
                              mapper_flags=("--map-frame", "map", "--tf-timeout", "0.5"))
    total = world.CLOUDS_BEFORE_TF + len(world.mapped_clouds()) + 2
    assert summary["clouds_received"] == total
    assert summary["skipped_not_connected"] == total
    assert summary["clouds_mapped"] == summary["observations"] == summary["tracks"] == 0
    assert summary["spread_median_m"] is None
    assert len(read_ply(tmp_path / "map" / "landmarks.ply")) == 0
    assert cv2.imread(str(tmp_path / "map" / "landmarks_top.png")) is not None


def test_spread_is_the_distance_of_each_observation_from_its_track_median():
    landmarks = LandmarkMap()
    T_map_camera = np.eye(4)
    T_map_camera[:3, 3] = (10.0, 0.0, 0.0)
    # track 1 seen 3 times: median (0, 0, 0) in the camera frame -> distances 0, 1, 3; track 2 once (no spread)
    landmarks.add(1, T_map_camera, np.array([1, 2]), np.array([[0.0, 0.0, 0.0], [5.0, 5.0, 5.0]]))
    landmarks.add(2, T_map_camera, np.array([1]), np.array([[1.0, 0.0, 0.0]]))
    landmarks.add(3, T_map_camera, np.array([1, 1]), np.array([[0.0, -3.0, 0.0], [np.nan, 0.0, 0.0]]))
    map_points = landmarks.map_points()
    np.testing.assert_array_equal(map_points.track_ids, [1, 2])
    np.testing.assert_allclose(map_points.points, [[10.0, 0.0, 0.0], [15.0, 5.0, 5.0]])
    np.testing.assert_array_equal(map_points.observations, [3, 1])  # the NaN point is not an observation
    np.testing.assert_allclose(np.sort(map_points.spread_m), [0.0, 1.0, 3.0])
    summary = spread_summary(map_points.spread_m)
    assert summary["spread_median_m"] == pytest.approx(1.0)
    assert summary["spread_p90_m"] == pytest.approx(2.6)  # numpy's linear percentile of (0, 1, 3)
    np.testing.assert_allclose(landmarks.trajectory_xyz(), [[10.0, 0.0, 0.0]] * 3)
    assert spread_summary(np.zeros(0)) == {"spread_median_m": None, "spread_p90_m": None}


@pytest.mark.parametrize(("flags", "message"), [(["--tf-timeout", "0"], "--tf-timeout 0.0: must be positive"),
                                                (["--queue-size", "0"], "--queue-size 0: must be at least 1")])
def test_bad_options_are_refused_with_their_name(tmp_path, capsys, flags, message):
    assert main(["--out", str(tmp_path), *flags]) == 2
    assert message in capsys.readouterr().err
