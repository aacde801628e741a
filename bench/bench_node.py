"""vo_node end to end: a kitti_synth bag replayed by bag_player into vo_node, timed at ~/odometry, against
vo_offline on the same frames, for ORB and the bundled YOLOPoint-N (trained: real matches), mono and stereo.

Per case: vo_offline's frames/s (from its per-frame timings CSV); the node at the camera rate (10 Hz: does it keep
up?); and the node fed faster than vo_offline's rate (its throughput: odometry messages per second). Latency is
from left camera_info arrival (bag_player sends it with the image, same stamp) to ~/odometry arrival, both seen by
this process; the node's own receive-to-publish p50/p95 comes from /diagnostics. Every process is a separate
interpreter; DDS stays on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) in its own domain.

    python bench/bench_node.py [--frames 40] [--frontends orb yolopoint] [--modes mono stereo]
                               [--backend NAME] [--baseline-source DIR] [--write-trajectory]

--backend NAME runs YOLOPoint with that network backend (e.g. openvino_bf16) in vo_offline and the node alike.

--write-trajectory makes the node write its trajectory file (trajectory_file, as `make demo` does).

--baseline-source DIR also runs the node of another checkout (e.g. `git worktree add DIR <commit>`) on the same
bag, right after this tree's, and prints this tree's node fps as a ratio of the baseline's.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(random.Random(os.getpid()).randint(101, 200)))

import rclpy  # noqa: E402
from bench_frontend import machine_description, print_table  # noqa: E402
from bench_vo_step import make_sequence  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import CameraInfo  # noqa: E402

from yolopoint_ros.tools import kitti_to_bag  # noqa: E402

SOURCE = Path(__file__).resolve().parent.parent  # this checkout
TOPICS = {"image": "/kitti/camera_gray_left/image_raw", "camera_info": "/kitti/camera_gray_left/camera_info",
          "right/image": "/kitti/camera_gray_right/image_raw",
          "right/camera_info": "/kitti/camera_gray_right/camera_info"}
# The node's input names for each of them: today's (stereo left/image_rect..., mono image, camera_info) and those of
# checkouts before the stereo inputs were renamed (image, right/image), so --baseline-source can run one.
NODE_INPUTS = {"image": ("image", "left/image_rect"), "camera_info": ("camera_info", "left/camera_info"),
               "right/image": ("right/image", "right/image_rect"), "right/camera_info": ("right/camera_info",)}
KITTI_HZ = 10.0


class Probe:
    """Records when each stamp's left camera_info and odometry arrive, and the node's latest diagnostics."""

    def __init__(self) -> None:
        self.node = rclpy.create_node("bench_node_probe")
        self.sent: dict[int, float] = {}
        self.odometry: dict[int, float] = {}
        self.diagnostics: dict[str, str] = {}
        self.node.create_subscription(CameraInfo, TOPICS["camera_info"], self._on_info, qos_profile_sensor_data)
        self.node.create_subscription(Odometry, "/yolopoint_vo/odometry", self._on_odometry, QoSProfile(depth=100))
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, QoSProfile(depth=10))
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    @staticmethod
    def _stamp(msg) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def _on_info(self, msg: CameraInfo) -> None:
        self.sent.setdefault(self._stamp(msg), time.monotonic())

    def _on_odometry(self, msg: Odometry) -> None:
        self.odometry[self._stamp(msg)] = time.monotonic()

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if "yolopoint_vo" in status.name:
                self.diagnostics = {kv.key: kv.value for kv in status.values}

    def clear(self) -> None:
        self.sent.clear()
        self.odometry.clear()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=5.0)
        self._thread.join(timeout=5.0)
        self.node.destroy_node()


def offline_fps(seq_dir: str, frontend: list[str], mode: str, out: Path, backend: str | None, source: Path) -> float:
    """vo_offline's frames per second over frames 1.. (mean of its per-frame stage timings), in a subprocess running
    the checkout at `source`, as its node does."""
    timings = out / f"offline_{mode}.csv"
    settings = ["--yolopoint", f"backend={backend}"] if backend else []
    done = subprocess.run([sys.executable, "-m", "yolopoint_ros.tools.vo_offline", seq_dir, "--output",
                           str(out / "offline.txt"), "--mode", mode, "--timings", str(timings), "--no-progress",
                           *frontend, *settings], capture_output=True, text=True, cwd=source,
                          env=dict(os.environ, PYTHONPATH=str(source)))
    if done.returncode != 0:
        raise RuntimeError(f"vo_offline failed ({done.returncode}): {done.stderr[-2000:]}")
    with open(timings) as file:
        rows = list(csv.DictReader(file))[1:]
    total_ms = [sum(float(r[f"{s}_ms"]) for s in ("frontend", "filter", "matching", "pose")) for r in rows]
    return 1e3 / float(np.mean(total_ms))


def play(bag: Path, probe: Probe, rate: float, frames: int, mode: str) -> dict[str, float]:
    """Replay the bag at `rate` and measure what reached ~/odometry."""
    probe.clear()
    dropped_before = int(probe.diagnostics.get("frames_dropped", 0))
    topics = [TOPICS["image"], TOPICS["camera_info"]] + (
        [TOPICS["right/image"], TOPICS["right/camera_info"]] if mode == "stereo" else [])
    subprocess.run([sys.executable, "-m", "yolopoint_ros.ros.bag_player", str(bag), "--rate", str(rate),
                    "--wait-for-subscribers", "--no-clock", "--topics", *topics],
                   check=True, capture_output=True, timeout=300, env=os.environ.copy())
    last_count, quiet_since = -1, time.monotonic()
    while time.monotonic() - quiet_since < 3.0:  # done when nothing new arrives for 3 s
        time.sleep(0.2)
        if len(probe.odometry) != last_count:
            last_count, quiet_since = len(probe.odometry), time.monotonic()
    time.sleep(1.5)  # one more /diagnostics period
    arrivals = np.array(sorted(probe.odometry.values()))
    latencies = np.array([(t - probe.sent[s]) * 1e3 for s, t in probe.odometry.items() if s in probe.sent])
    span = arrivals[-1] - arrivals[0] if len(arrivals) > 1 else float("nan")
    return {"sent": frames, "processed": len(arrivals), "fps": (len(arrivals) - 1) / span,
            "dropped": int(probe.diagnostics.get("frames_dropped", 0)) - dropped_before,
            "p50": float(np.percentile(latencies, 50)), "p95": float(np.percentile(latencies, 95)),
            "node_p50": float(probe.diagnostics.get("latency_p50_ms", "nan")),
            "node_p95": float(probe.diagnostics.get("latency_p95_ms", "nan"))}


def start_node(frontend: list[str], mode: str, log: Path, source: Path, backend: str | None,
               trajectory: Path | None) -> subprocess.Popen:
    """vo_node of the checkout at `source` (its package and its config/), writing `trajectory` when given."""
    params = ["-p", f"yolopoint.backend:={backend}"] if backend else []
    params += ["-p", f"trajectory_file:={trajectory}"] if trajectory else []
    for flag, value in zip(frontend[::2], frontend[1::2], strict=True):
        params += ["-p", f"{flag.lstrip('-')}:={value}"]
    remaps = [arg for key, topic in TOPICS.items() for name in NODE_INPUTS[key] for arg in ("-r", f"{name}:={topic}")]
    config = source / "config"
    command = [sys.executable, "-m", "yolopoint_ros.ros.vo_node", "--ros-args", "--params-file",
               str(config / "vo.yaml"), "--params-file", str(config / "kitti.yaml"), "-p", f"mode:={mode}",
               *params, *remaps]
    return subprocess.Popen(command, stdout=open(log, "w"), stderr=subprocess.STDOUT, cwd=source,
                            env=dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(source)))


def peak_rss_of(process: subprocess.Popen) -> float:
    """VmHWM of a running process in MiB (Linux), NaN elsewhere."""
    try:
        for line in Path(f"/proc/{process.pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--frontends", nargs="+", default=["orb", "yolopoint"], choices=["orb", "sift", "yolopoint"])
    parser.add_argument("--modes", nargs="+", default=["mono", "stereo"], choices=["mono", "stereo"])
    parser.add_argument("--overload", type=float, default=1.3,
                        help="the throughput run feeds frames this many times faster than vo_offline's rate")
    parser.add_argument("--backend", help="YOLOPoint's network backend (yolopoint.backend), e.g. openvino_bf16")
    parser.add_argument("--baseline-source", type=Path,
                        help="another checkout whose node runs on the same bag, for a same-run comparison")
    parser.add_argument("--write-trajectory", action="store_true",
                        help="the node writes its trajectory file (trajectory_file), as make demo does")
    args = parser.parse_args(argv)
    sources = [("", SOURCE)] + ([(" (baseline)", args.baseline_source.resolve())] if args.baseline_source else [])
    print(f"machine: {machine_description()}")
    rclpy.init()
    probe = Probe()
    rows = []
    node_fps: dict[tuple[str, str], float] = {}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp)
            sequence = make_sequence(str(out / "kitti"), args.frames)
            bag = out / "seq.bag"
            if kitti_to_bag.main([str(sequence.path), str(bag), "--cameras", "gray"]) != 0:
                raise RuntimeError("kitti_to_bag failed")
            for name in args.frontends:
                frontend = ["--frontend", name, "--device", "cpu"]  # yolopoint: the bundled weights
                for mode, (suffix, source) in itertools.product(args.modes, sources):
                    backend = args.backend if name == "yolopoint" else None
                    offline = offline_fps(str(sequence.path), frontend, mode, out, backend, source)
                    run = f"node_{name}_{mode}{suffix.strip(' ()')}"
                    node = start_node(frontend, mode, out / f"{run}.log", source, backend,
                                      out / f"{run}.txt" if args.write_trajectory else None)
                    try:
                        camera_rate = play(bag, probe, 1.0, args.frames, mode)
                        overload = max(args.overload * offline / KITTI_HZ, 1.0)
                        saturated = play(bag, probe, overload, args.frames, mode)
                        rss = peak_rss_of(node)
                    finally:
                        node.send_signal(2)
                        node.wait(timeout=30)
                    label = (f"{name}-n" + (f" {backend}" if backend else "") if name == "yolopoint" else name) + suffix
                    node_fps[label, mode] = saturated["fps"]
                    rows.append((label, mode, f"{offline:.1f}",
                                 f"{camera_rate['processed']}/{camera_rate['sent']}",
                                 f"{camera_rate['fps']:.1f}", f"{camera_rate['p50']:.0f}/{camera_rate['p95']:.0f}",
                                 f"{camera_rate['node_p50']:.0f}/{camera_rate['node_p95']:.0f}",
                                 f"{overload * KITTI_HZ:.1f}", f"{saturated['fps']:.1f}",
                                 f"{saturated['fps'] / offline:.2f}", f"{saturated['p50']:.0f}/{saturated['p95']:.0f}",
                                 saturated["dropped"], f"{rss:.0f}"))
                    print(f"... {label} {mode} done", flush=True)
    finally:
        probe.close()
        rclpy.try_shutdown()
    print_table(f"vo_node end to end ({args.frames}-frame kitti_synth bag, 1241x376 gray; latency p50/p95 ms from "
                "camera_info arrival to ~/odometry arrival; node = its /diagnostics receive-to-publish)",
                ("frontend", "mode", "offline fps", "10Hz: got", "10Hz fps", "10Hz latency", "node latency",
                 "fed Hz", "node fps", "vs offline", "latency", "dropped", "node RSS MiB"), rows)
    for (label, mode), fps in node_fps.items():
        baseline = node_fps.get((label + " (baseline)", mode))
        if baseline:
            print(f"{label} {mode}: node fps {fps:.2f} vs baseline {baseline:.2f} = {fps / baseline:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
