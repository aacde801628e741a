"""Soak: N synthetic frames (kitti_synth -> kitti_to_bag) replayed by bag_player at 2× through vo_node (ORB,
stereo). Prints the node's RSS growth after warm-up, drops, latency p95 and whether it still answers."""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger

from yolopoint_ros.tools import kitti_synth, kitti_to_bag

TOPICS = {"left/image_rect": "/kitti/camera_gray_left/image_raw",
          "left/camera_info": "/kitti/camera_gray_left/camera_info",
          "right/image_rect": "/kitti/camera_gray_right/image_raw",
          "right/camera_info": "/kitti/camera_gray_right/camera_info"}
NAMESPACE = "soak"
RSS_PERIOD_S = 0.5


@dataclass
class SoakResult:
    """What one soak run measured. RSS in MiB of the vo_node process (VmRSS)."""

    frames: int
    rate: float
    published_images: int = 0
    processed: int = 0
    dropped: int = 0
    rejected: int = 0
    odometry_messages: int = 0
    non_finite_odometry: int = 0
    lost: int = 0
    rss_warm_mib: float = math.nan
    rss_max_after_warm_mib: float = math.nan
    rss_end_mib: float = math.nan
    rss_growth_mib: float = math.nan
    latency_p50_ms: float = math.nan
    latency_p95_ms: float = math.nan
    latency_p95_max_ms: float = math.nan
    replay_s: float = 0.0
    node_answered: bool = False
    node_exit_code: int | None = None
    timed_out: bool = False
    rss_samples: list[tuple[float, int, float]] = field(default_factory=list)  # (s, frames processed, MiB)


def rss_mib(pid: int) -> float:
    """VmRSS of a process from /proc/PID/status, in MiB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"/proc/{pid}/status has no VmRSS line")


def prepare_bag(work: Path, frames: int, size: str) -> Path:
    """Synthetic sequence and its bag under `work`, reused when an earlier run made them for the same N and size."""
    bag = work / f"synth_{frames}_{size}.bag"
    if bag.exists():
        return bag
    dataset = work / f"synth_{frames}_{size}"
    if kitti_synth.main([str(dataset), "--frames", str(frames), "--size", size]) != 0:
        raise SystemExit("soak: kitti_synth failed")
    if kitti_to_bag.main([str(dataset / "sequences" / "00"), str(bag), "--cameras", "gray"]) != 0:
        raise SystemExit("soak: kitti_to_bag failed")
    return bag


class Monitor:
    """A client node: collects the soak node's /diagnostics and ~/odometry, and calls its ~/reset."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node("soak_monitor", context=self.context)
        self.lock = threading.Lock()
        self.diagnostics: list[dict[str, str]] = []
        self.odometry = 0
        self.non_finite = 0
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.node.create_subscription(Odometry, f"/{NAMESPACE}/yolopoint_vo/odometry", self._on_odometry, 50)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_diagnostics(self, array: DiagnosticArray) -> None:
        for status in array.status:
            if status.name.startswith(f"/{NAMESPACE}/yolopoint_vo"):
                with self.lock:
                    self.diagnostics.append({kv.key: kv.value for kv in status.values})

    def _on_odometry(self, msg: Odometry) -> None:
        position, orientation = msg.pose.pose.position, msg.pose.pose.orientation
        values = [position.x, position.y, position.z, orientation.w, *msg.pose.covariance, *msg.twist.covariance]
        with self.lock:
            self.odometry += 1
            self.non_finite += not all(math.isfinite(v) for v in values)

    def latest(self) -> dict[str, str]:
        with self.lock:
            return dict(self.diagnostics[-1]) if self.diagnostics else {}

    def node_is_up(self) -> bool:
        return self.node.count_publishers(f"/{NAMESPACE}/yolopoint_vo/odometry") > 0

    def reset_answers(self, timeout_s: float) -> bool:
        client = self.node.create_client(Trigger, f"/{NAMESPACE}/yolopoint_vo/reset")
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                return False
            future = client.call_async(Trigger.Request())
            deadline = time.monotonic() + timeout_s
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.05)
            return future.done() and future.result().success
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5)


def ros_env() -> dict[str, str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 100)))
    return env


def run_soak(bag: Path, frames: int, rate: float, timeout_s: float, warmup_frames: int, log: Path) -> SoakResult:
    """Replay `bag` through a fresh vo_node, sampling its RSS; everything is stopped by `timeout_s`."""
    result = SoakResult(frames=frames, rate=rate)
    env = ros_env()
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    deadline = time.monotonic() + timeout_s
    remaps = [arg for name, topic in TOPICS.items() for arg in ("-r", f"{name}:={topic}")]
    with open(log, "w") as log_file:
        node = subprocess.Popen([sys.executable, "-m", "yolopoint_ros.ros.vo_node", "--ros-args",
                                 "-r", f"__ns:=/{NAMESPACE}", "-p", "frontend:=orb", "-p", "mode:=stereo", *remaps],
                                stdout=log_file, stderr=subprocess.STDOUT, env=env)
        monitor = Monitor()
        player = None
        try:
            while not monitor.node_is_up() and time.monotonic() < deadline and node.poll() is None:
                time.sleep(0.1)
            player = subprocess.Popen([sys.executable, "-m", "yolopoint_ros.ros.bag_player", str(bag),
                                       "--rate", str(rate), "--wait-for-subscribers", "--no-clock",
                                       "--topics", *TOPICS.values()],
                                      stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
            started = time.monotonic()
            _sample_until_done(node, player, monitor, result, started, deadline)
            result.replay_s = time.monotonic() - started
            if player.poll() is not None:
                report = player.stdout.read()
                result.published_images = sum(int(line.split(":")[1]) for line in report.splitlines()
                                              if "image_raw:" in line)
            _settle(monitor, deadline)
            _summarise(result, monitor, warmup_frames)
            if node.poll() is None:
                result.rss_end_mib = rss_mib(node.pid)
                result.node_answered = monitor.reset_answers(timeout_s=min(20.0, max(1.0, deadline - time.monotonic())))
        finally:
            for process in (player, node):
                if process is not None and process.poll() is None:
                    process.send_signal(signal.SIGINT)
            try:
                result.node_exit_code = node.wait(timeout=20)
            except subprocess.TimeoutExpired:
                node.kill()
                result.node_exit_code = node.wait()
            if player is not None and player.poll() is None:
                player.kill()
            monitor.close()
    return result


def _sample_until_done(node: subprocess.Popen, player: subprocess.Popen, monitor: Monitor, result: SoakResult,
                       started: float, deadline: float) -> None:
    while player.poll() is None and node.poll() is None:
        if time.monotonic() > deadline:
            result.timed_out = True
            return
        processed = int(monitor.latest().get("frames_processed", 0))
        result.rss_samples.append((round(time.monotonic() - started, 2), processed, rss_mib(node.pid)))
        time.sleep(RSS_PERIOD_S)


def _settle(monitor: Monitor, deadline: float) -> None:
    """Wait until frames_processed stops changing for two diagnostics periods (the node has caught up)."""
    last, unchanged_since = None, time.monotonic()
    while time.monotonic() < min(deadline, unchanged_since + 2.5):
        processed = monitor.latest().get("frames_processed")
        if processed != last:
            last, unchanged_since = processed, time.monotonic()
        time.sleep(0.1)


def _summarise(result: SoakResult, monitor: Monitor, warmup_frames: int) -> None:
    values = monitor.latest()
    result.processed = int(values.get("frames_processed", 0))
    result.dropped = int(values.get("frames_dropped", 0))
    result.rejected = int(values.get("frames_rejected", 0))
    result.lost = int(values.get("frames_lost", 0))
    result.latency_p50_ms = float(values.get("latency_p50_ms", "nan"))
    result.latency_p95_ms = float(values.get("latency_p95_ms", "nan"))
    with monitor.lock:
        p95s = [float(d["latency_p95_ms"]) for d in monitor.diagnostics if d["latency_p95_ms"] != "nan"]
        result.odometry_messages, result.non_finite_odometry = monitor.odometry, monitor.non_finite
    result.latency_p95_max_ms = max(p95s, default=math.nan)
    after_warmup = [mib for _, processed, mib in result.rss_samples if processed >= warmup_frames]
    if after_warmup:
        result.rss_warm_mib = after_warmup[0]
        result.rss_max_after_warm_mib = max(after_warmup)
        result.rss_growth_mib = result.rss_max_after_warm_mib - result.rss_warm_mib


def print_table(result: SoakResult, warmup_frames: int) -> None:
    rows = [
        ("frames in bag (stereo pairs)", f"{result.frames}"),
        ("replay rate", f"{result.rate:g}x recorded (10 Hz -> {10 * result.rate:g} Hz)"),
        ("images published by bag_player", f"{result.published_images}"),
        ("frames processed", f"{result.processed}"),
        ("frames dropped (newest wins)", f"{result.dropped}"),
        ("frames rejected", f"{result.rejected}"),
        ("~/odometry received / non-finite", f"{result.odometry_messages} / {result.non_finite_odometry}"),
        ("frames with tracking lost", f"{result.lost}"),
        (f"RSS after warm-up ({warmup_frames} frames)", f"{result.rss_warm_mib:.1f} MiB"),
        ("RSS max after warm-up / at end", f"{result.rss_max_after_warm_mib:.1f} / {result.rss_end_mib:.1f} MiB"),
        ("RSS growth after warm-up", f"{result.rss_growth_mib:.1f} MiB"),
        ("latency p50 / p95 (last 200 frames)", f"{result.latency_p50_ms:.1f} / {result.latency_p95_ms:.1f} ms"),
        ("latency p95, worst 1 s report", f"{result.latency_p95_max_ms:.1f} ms"),
        ("replay wall time", f"{result.replay_s:.1f} s"),
        ("node answered ~/reset after the run", "yes" if result.node_answered else "NO"),
        ("node exit code (SIGINT)", f"{result.node_exit_code}"),
        ("timed out", "YES" if result.timed_out else "no"),
    ]
    width = max(len(name) for name, _ in rows)
    print("\n".join(f"{name:<{width}}  {value}" for name, value in rows))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=2000, help="synthetic frames (default 2000)")
    parser.add_argument("--size", default="620x188", help="image size WxH (default 620x188)")
    parser.add_argument("--rate", type=float, default=2.0, help="replay speed factor (default 2.0)")
    parser.add_argument("--warmup-frames", type=int, default=None, help="default: 10 %% of --frames, at least 20")
    parser.add_argument("--timeout", type=float, default=1200.0, help="stop everything after this many s")
    parser.add_argument("--work", type=Path, default=Path("/tmp/yolopoint_soak"),
                        help="folder for the sequence, bag and node log (reused between runs)")
    parser.add_argument("--json", type=Path, help="also write the result as JSON here")
    args = parser.parse_args(argv)
    warmup = args.warmup_frames if args.warmup_frames is not None else max(20, args.frames // 10)
    args.work.mkdir(parents=True, exist_ok=True)
    bag = prepare_bag(args.work, args.frames, args.size)
    result = run_soak(bag, args.frames, args.rate, args.timeout, warmup, args.work / "vo_node.log")
    print_table(result, warmup)
    if args.json:
        args.json.write_text(json.dumps(asdict(result), indent=1))
    healthy = (result.node_answered and result.node_exit_code == 0 and not result.timed_out
               and result.non_finite_odometry == 0)
    return 0 if healthy else 1


if __name__ == "__main__":
    raise SystemExit(main())
