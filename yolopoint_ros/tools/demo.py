"""`yolopoint_demo`: the main job end to end on the embedded synthetic world (what `make demo` runs).

kitti_synth -> kitti_to_bag -> bag_player and vo_node as separate processes over DDS on loopback with sim
time, bag_recorder recording the node's outputs (OUT/outputs, for Foxglove) and landmark_map mapping its
landmarks through TF (OUT/map) -> the node's trajectory file -> kitti_eval. `--offline` runs vo_offline instead
of the ROS part.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from yolopoint_ros.features.factory import DEFAULT_FRONTEND, FRONTENDS

# The node's inputs and the kitti2bag-style topics that kitti_to_bag writes for them.
NODE_INPUTS = ("left/image_rect", "left/camera_info", "right/image_rect", "right/camera_info")
CAMERA_TOPICS = (
    "/kitti/camera_gray_left/image_raw", "/kitti/camera_gray_left/camera_info",
    "/kitti/camera_gray_right/image_raw", "/kitti/camera_gray_right/camera_info",
)
# What the demo records of the node: everything a SLAM developer looks at in Foxglove.
RECORDED_TOPICS = (
    "/tf", "/tf_static", "/diagnostics",
    *(f"/yolopoint_vo/{name}" for name in ("odometry", "path", "keypoints", "landmarks", "detections",
                                            "detections_2d", "class_names", "debug_image/compressed")),
)
MAP_RANGE_M = 20.0  # landmark_map --max-range: stereo depth noise grows with the square of the range


def _config_file(name: str) -> Path:
    """config/NAME from the source tree, or from share/yolopoint_ros/config of an installed package."""
    source_tree = Path(__file__).resolve().parents[2] / "config"
    for folder in (source_tree, Path(sys.prefix) / "share" / "yolopoint_ros" / "config"):
        if (folder / name).is_file():
            return folder / name
    raise FileNotFoundError(f"config/{name} not found beside the package nor under {sys.prefix}/share/yolopoint_ros")


def _run(argv: list[str]) -> None:
    """Run one step; when it fails, exit with its status (the step has said why in its one line on stderr)."""
    print("$ " + " ".join(argv), flush=True)
    status = subprocess.run(argv).returncode
    if status:
        raise SystemExit(status)


def _tool(name: str) -> list[str]:
    return [sys.executable, "-m", f"yolopoint_ros.tools.{name}"]


def _ros_env() -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS stays on loopback
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 100)))
    return env


def _live(seq_dir: Path, out: Path, frames: int, rate: float, frontend: str, weights: str) -> Path:
    from yolopoint_ros.ros.landmark_map import READY_LINE  # ROS is needed here only, not by --offline

    bag = out / "bag"
    _run([*_tool("kitti_to_bag"), str(seq_dir), str(bag), "--cameras", "gray", "--force"])
    trajectory = out / "trajectory_live.txt"
    env = _ros_env()
    print(f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST", flush=True)
    remaps = [arg for name, topic in zip(NODE_INPUTS, CAMERA_TOPICS, strict=True) for arg in ("-r", f"{name}:={topic}")]
    node_cmd = [
        sys.executable, "-m", "yolopoint_ros.ros.vo_node", "--ros-args",
        "--params-file", str(_config_file("vo.yaml")), "--params-file", str(_config_file("kitti.yaml")),
        "-p", "use_sim_time:=true", "-p", f"frontend:={frontend}", *(["-p", f"weights:={weights}"] if weights else []),
        "-p", f"trajectory_file:={trajectory}", *remaps,
    ]
    # Receive times on the wall clock, as rosbag2 records (sim time is 0 until the first /clock).
    recorder_cmd = [sys.executable, "-m", "yolopoint_ros.ros.bag_recorder", str(out / "outputs"), "--topics",
                    *RECORDED_TOPICS]
    # The map runs until it is stopped after the node (no --idle-timeout: a node held up a few seconds, say by a
    # slow disk, would stop it early).
    mapper_cmd = [sys.executable, "-m", "yolopoint_ros.ros.landmark_map", "--out", str(out / "map"), "--max-range",
                  str(MAP_RANGE_M), "--inliers-only"]
    # Only the topics the node subscribes to, so waiting for their subscriber cannot hang on the others.
    player_cmd = [sys.executable, "-m", "yolopoint_ros.ros.bag_player", str(bag), "--rate", str(rate),
                  "--topics", *CAMERA_TOPICS, "--wait-for-subscribers"]
    for stale in (out / "outputs", out / "map"):
        shutil.rmtree(stale, ignore_errors=True)
    processes = []
    try:
        for command, log in ((node_cmd, None), (recorder_cmd, out / "bag_recorder.log"),
                             (mapper_cmd, out / "landmark_map.log")):
            processes.append(_start(command, env, log))
        node = processes[0]
        _wait_until_listening({out / "bag_recorder.log": [f"recording {topic} (" for topic in RECORDED_TOPICS],
                               out / "landmark_map.log": [f"{READY_LINE}: "]}, node)
        processes.append(_start(player_cmd, env))
        player = processes[-1]
        while player.poll() is None:  # a node that fails to start would leave the player waiting forever
            if node.poll() is not None:
                raise SystemExit(f"yolopoint_demo: vo_node exited with code {node.returncode}; see its log above")
            time.sleep(0.5)
        if player.returncode != 0:
            raise SystemExit(f"yolopoint_demo: bag_player exited with code {player.returncode}")
        _wait_for_lines(trajectory, frames, timeout_s=30.0)
    finally:  # also on Ctrl-C: no process is left running; the recorder and the map finish their files
        # The player first (no new frames), then the node (it finishes its frame), then the two that take in what
        # the node sent.
        for process in (*processes[3:], *processes[:3]):
            _stop(process)
    print(f"recorded the node's outputs: {out / 'outputs' / 'outputs.mcap'} (log {out / 'bag_recorder.log'}); "
          f"landmark map: {out / 'map'} (log {out / 'landmark_map.log'})", flush=True)
    return trajectory


def _start(command: list[str], env: dict[str, str], log: Path | None = None) -> subprocess.Popen:
    """A process of the demo; `log` takes its output (else it goes to ours)."""
    print("$ " + " ".join(command) + (f" > {log}" if log else ""), flush=True)
    if log is None:
        return subprocess.Popen(command, env=env)
    with open(log, "w") as file:
        return subprocess.Popen(command, env=env, stdout=file, stderr=subprocess.STDOUT)


def _wait_until_listening(logs: dict[Path, list[str]], node: subprocess.Popen, timeout_s: float = 120.0) -> None:
    """Until each log holds all its lines: bag_recorder has subscribed to every recorded topic and landmark_map sees
    the node's landmarks and /tf (the node publishes them all from its start), so the replay's first frames are
    recorded and mapped."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and node.poll() is None:
        texts = {log: log.read_text() if log.is_file() else "" for log in logs}
        missing = {log: [line for line in lines if line not in texts[log]] for log, lines in logs.items()}
        if not any(missing.values()):
            return
        time.sleep(0.2)
    if node.poll() is not None:
        raise SystemExit(f"yolopoint_demo: vo_node exited with code {node.returncode}; see its log above")
    late = ", ".join(f"{log} lacks {lines[0]!r}" for log, lines in missing.items() if lines)
    raise SystemExit(f"yolopoint_demo: not listening after {timeout_s:.0f} s: {late}")


def _stop(process: subprocess.Popen) -> None:
    """SIGINT (as Ctrl-C: the node closes its trajectory file), then SIGKILL if it does not exit."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _wait_for_lines(path: Path, count: int, timeout_s: float) -> None:
    """The node processes the last frames after the player exits; wait until they are written."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.is_file() and len(path.read_text().splitlines()) >= count:
            return
        time.sleep(0.5)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="yolopoint_demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--scenario", default="urban", choices=("urban", "highway", "alongside"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", default="1241x376", help="image size WxH of the synthetic world")
    parser.add_argument("--rate", type=float, default=0.4,
                        help="bag playback rate (live mode; 0.4 lets a 2-core CPU process every frame while the "
                             "recorder and the map run beside the node)")
    parser.add_argument("--frontend", default=DEFAULT_FRONTEND, choices=FRONTENDS,
                        help=f"frontend of the VO (default {DEFAULT_FRONTEND})")
    parser.add_argument("--weights", default="", help="YOLOPoint checkpoint (default: the bundled one)")
    parser.add_argument("--offline", action="store_true", help="run vo_offline instead of bag_player + vo_node")
    args = parser.parse_args(argv)

    out = Path(args.out).resolve()
    world = out / "kitti"
    seq_dir = world / "sequences" / "00"
    _run([*_tool("kitti_synth"), str(world), "--sequence", "00", "--frames", str(args.frames),
          "--seed", str(args.seed), "--scenario", args.scenario, "--size", args.size])
    if args.offline:
        trajectory = out / "trajectory_offline.txt"
        weights = ["--weights", args.weights] if args.weights else []
        _run([*_tool("vo_offline"), str(seq_dir), "--output", str(trajectory), "--frontend", args.frontend, *weights,
              "--timings", str(out / "timings.csv")])
    else:
        trajectory = _live(seq_dir, out, args.frames, args.rate, args.frontend, args.weights)
    plot = out / "trajectory.png"
    _run([*_tool("kitti_eval"), "--gt", str(world / "poses" / "00.txt"), "--est", str(trajectory),
          "--plot", str(plot)])
    print(json.dumps({"trajectory": str(trajectory), "plot": str(plot)}))
    print(f"plot: {plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
