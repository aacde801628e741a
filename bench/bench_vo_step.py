"""The VO step breakdown (frontend, filter, matching, pose: FrameResult.timings_ms) on a synthetic KITTI sequence
(kitti_synth, 1241×376) for ORB, SIFT and YOLOPoint, stereo and mono, as ratios to ORB of the same run.

Frames are loaded once; each frame goes through every pipeline in turn, so load changes on a shared machine hit
all alike. YOLOPoint-N is the bundled trained model; other variants have random weights with a trained network's
keypoint density (bench_frontend.benchmark_model), so their matches, inliers and states say nothing about accuracy,
only about the work done.

    python bench/bench_vo_step.py [--frames 20] [--variants n] [--modes stereo mono]
"""

from __future__ import annotations

import argparse
import tempfile
from collections import Counter

import numpy as np
from bench_frontend import RANDOM_NET, benchmark_model, machine_description, peak_rss_mb, print_table

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.errors import ConfigError
from yolopoint_ros.features.classical import OrbFrontend, SiftFrontend
from yolopoint_ros.features.factory import make_frontend
from yolopoint_ros.features.yolopoint import YoloPointFrontend
from yolopoint_ros.model.optimize import OnnxNetwork, onnx_available, openvino_available
from yolopoint_ros.tools import kitti_synth
from yolopoint_ros.tools.vo_offline import kitti_frame
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.odometry import VisualOdometry

STAGES = ("frontend", "filter", "matching", "pose")
PAIR_BATCHED = "yolopoint-n pair batched (before)"  # the row of the stereo pair as one batch on all threads


def make_sequence(root: str, frames: int, seed: int = 1) -> KittiSequence:
    """A kitti_synth urban sequence of `frames` stereo frames at KITTI size."""
    if kitti_synth.main([root, "--frames", str(frames), "--seed", str(seed)]) != 0:
        raise RuntimeError("kitti_synth failed")
    return KittiSequence(f"{root}/sequences/00")


def step_rows(frontends: dict[str, object], sequence: KittiSequence, mode: str,
              settings: dict[str, dict] | None = None) -> list[tuple]:
    """One row per frontend: median ms per stage and in total, frames/s from the mean, and medians of counts.
    settings: VOConfig fields per frontend name (e.g. stereo_right_boxes=False)."""
    stereo = mode == "stereo"
    frames = [kitti_frame(sequence, i, stereo) for i in range(len(sequence))]
    pipelines = {name: VisualOdometry(fe, sequence.camera, VOConfig(mode=mode, **(settings or {}).get(name, {})))
                 for name, fe in frontends.items()}
    results: dict[str, list] = {name: [] for name in pipelines}
    for frame in frames:
        for name, vo in pipelines.items():
            results[name].append(vo.process(frame))
    totals = {name: np.array([sum(r.timings_ms[s] for s in STAGES) for r in rs[1:]]) for name, rs in results.items()}
    orb_mean = totals["orb"].mean() if "orb" in totals else None
    rows = []
    for name, rs in results.items():
        timed = rs[1:]  # the first frame has nothing to match against
        stages = [f"{np.median([r.timings_ms[s] for r in timed]):.1f}" for s in STAGES]
        states = Counter(r.state.value for r in timed)
        rows.append((name, mode, *stages, f"{np.median(totals[name]):.1f}", f"{1e3 / totals[name].mean():.1f}",
                     f"{totals[name].mean() / orb_mean:.2f}" if orb_mean else "-",
                     int(np.median([len(r.features) for r in timed])), int(np.median([r.num_inliers for r in timed])),
                     " ".join(f"{k} {v}" for k, v in sorted(states.items()))))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=20, help="synthetic frames (the first is not timed)")
    parser.add_argument("--variants", nargs="+", default=["n"], choices=["n", "s", "m", "l"])
    parser.add_argument("--modes", nargs="+", default=["stereo", "mono"], choices=["stereo", "mono"])
    parser.add_argument("--device", default="cpu", help="torch device of YOLOPoint (cpu, cuda)")
    args = parser.parse_args(argv)
    print(f"machine: {machine_description(args.device)}")
    with tempfile.TemporaryDirectory() as root:
        sequence = make_sequence(root, args.frames)
        first = sequence.image(0, 0)
        frontends: dict[str, object] = {"orb": OrbFrontend(num_features=2000),
                                        "sift": SiftFrontend(num_features=2000)}
        for variant in args.variants:
            frontends[f"yolopoint-{variant}"] = (
                make_frontend("yolopoint", device=args.device) if variant == "n"
                else YoloPointFrontend(benchmark_model(variant, first), KITTI_CLASSES, RANDOM_NET, device=args.device))
        # The bundled N's options: the right image without boxes (stereo_right_boxes false) and without the box motion
        # check (the same frontend, so only stereo rows differ), onnx_int8, and the bfloat16 OpenVINO backend where
        # the CPU and runtime have it.
        settings = {"yolopoint-n right: keypoints only": {"stereo_right_boxes": False},
                    "yolopoint-n no box motion check": {"box_motion_check": False}}
        if "n" in args.variants and args.device == "cpu":
            frontends["yolopoint-n right: keypoints only"] = frontends["yolopoint-n"]
            frontends["yolopoint-n no box motion check"] = frontends["yolopoint-n"]
            if onnx_available():
                frontends["yolopoint-n onnx_int8"] = make_frontend("yolopoint",
                                                                   yolopoint_settings={"backend": "onnx_int8"})
                # Before 17 Dec 2026 (session 16): the stereo pair as one batch on both threads, not one image each.
                batched = make_frontend("yolopoint")
                batched.model = OnnxNetwork(batched.model.network, split_batches=False)
                frontends[PAIR_BATCHED] = batched
            if openvino_available():
                try:
                    frontends["yolopoint-n openvino_bf16"] = make_frontend(
                        "yolopoint", yolopoint_settings={"backend": "openvino_bf16"})
                except ConfigError as error:
                    print(f"no openvino_bf16 row: {error}")
        stereo_only = {*settings, PAIR_BATCHED}  # the same as the default in mono
        rows = [row for mode in args.modes
                for row in step_rows({name: fe for name, fe in frontends.items()
                                      if mode == "stereo" or name not in stereo_only}, sequence, mode, settings)]
    print_table(f"VO step on kitti_synth ({args.frames} frames, 1241x376; ms medians over frames 1..; frames/s "
                "from the mean total; time vs ORB; YOLOPoint: default backend, N bundled, others random weights)",
                ("frontend", "mode", *(f"{s} ms" for s in STAGES), "total ms", "frames/s", "vs orb",
                 "keypoints", "inliers", "states"), rows)
    print(f"\npeak RSS {peak_rss_mb():.0f} MiB (all pipelines in one process)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
