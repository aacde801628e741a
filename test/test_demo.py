"""`yolopoint_demo` (what `make demo` runs) goes through the whole live chain on a short, small sequence."""

import json
import subprocess
import sys
from collections import Counter

from PIL import Image

from yolopoint_ros.data.bag import BagReader
from yolopoint_ros.data.poses import read_poses


def test_live_demo_runs_the_chain_and_prints_metrics_and_the_plot(tmp_path):
    result = subprocess.run([sys.executable, "-m", "yolopoint_ros.tools.demo", "--out", str(tmp_path), "--frames", "20",
                             "--size", "620x188", "--rate", "0.5"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    out = result.stdout
    assert "bag_player: published 80 messages" in out  # 20 frames × (2 images + 2 camera_info)
    assert "t_rel" in out and "ate_rmse" in out
    paths = json.loads(out.strip().splitlines()[-2])
    poses = read_poses(paths["trajectory"])
    assert 10 <= len(poses) <= 20  # the node may drop a few frames on a loaded machine; they are counted
    with Image.open(paths["plot"]) as plot:
        assert plot.size[0] > 800
    # The node's outputs were recorded for Foxglove, and its landmarks mapped through TF.
    with BagReader(tmp_path / "outputs") as bag:
        counts = Counter(message.topic for message in bag.messages())
    assert counts["/yolopoint_vo/odometry"] == len(poses) and counts["/tf"] >= len(poses)
    assert counts["/tf_static"] == 1 and counts["/yolopoint_vo/debug_image/compressed"] == len(poses)
    assert counts["/yolopoint_vo/landmarks"] == counts["/yolopoint_vo/detections_2d"] == len(poses)
    # Every frame's cloud is mapped, also when the node was held up for seconds (the map stops after the node).
    summary = json.loads((tmp_path / "map" / "landmark_map.json").read_text())
    assert summary["clouds_mapped"] == len(poses), (tmp_path / "landmark_map.log").read_text()[-3000:]
    assert (tmp_path / "map" / "landmarks_top.png").stat().st_size > 0


def test_demo_stops_with_a_message_when_the_node_cannot_start(tmp_path):
    missing = tmp_path / "none.pth.tar"
    result = subprocess.run([sys.executable, "-m", "yolopoint_ros.tools.demo", "--out", str(tmp_path), "--frames", "3",
                             "--size", "620x188", "--frontend", "yolopoint", "--weights", str(missing)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode != 0
    assert "none.pth.tar: checkpoint not found" in result.stderr
    assert "yolopoint_demo: vo_node exited with code 2" in result.stderr
    players = subprocess.run(["pgrep", "-f", f"bag_player {tmp_path}"], capture_output=True, text=True).stdout
    assert players.strip() == ""  # the waiting bag_player was stopped too
