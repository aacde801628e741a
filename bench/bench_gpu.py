"""GPU benchmark in one call: bench_frontend's tables on CUDA for fp32 and fp16 (N and S, mono and the stereo pair
in one batch), the whole frontend against ORB/SIFT, the full VO iteration (stereo, kitti_synth, the bundled N) and
the joint network against two networks, with the issue's GPU targets checked.
Prints "no CUDA" and exits 0 without a GPU.

    python bench/bench_gpu.py [--rounds 20] [--frames 20]       # on a CUDA machine, ~2 minutes
    python bench/bench_gpu.py --device cpu --rounds 1 --frames 4  # dry run of the same code on the CPU
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import tempfile

import torch
from bench_frontend import (
    RANDOM_NET,
    benchmark_model,
    frontend_rows,
    joint_rows,
    kitti_like_pair,
    machine_description,
    network_rows,
    peak_rss_mb,
    print_table,
)
from bench_vo_step import make_sequence, step_rows

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.features.classical import OrbFrontend, SiftFrontend
from yolopoint_ros.features.factory import make_frontend
from yolopoint_ros.features.yolopoint import YoloPointFrontend

TARGET_S_STEREO_MS = 5.0  # the S frontend on a stereo pair
TARGET_VO_ITERATION_MS = 15.0  # one full stereo VO iteration


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda", help="cuda (default), or cpu for a dry run")
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--frames", type=int, default=20, help="kitti_synth frames of the VO iteration table")
    parser.add_argument("--variants", nargs="+", default=["n", "s"], choices=["n", "s", "m", "l"])
    args = parser.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"no CUDA: torch {torch.__version__} sees no GPU, nothing measured "
              "(run this on a CUDA machine, or --device cpu for a dry run)")
        return 0
    device = torch.device(args.device)
    cuda = device.type == "cuda"
    sync = torch.cuda.synchronize if cuda else None
    if cuda:
        torch.backends.cudnn.benchmark = True  # fixed input sizes: let cuDNN pick its fastest kernels once
    print(f"machine: {machine_description(device)}")
    print(f"image 1241x376 (input 1216x352); random weights (bench_frontend.benchmark_model); medians of "
          f"{args.rounds} rounds, synchronised after each call")
    pair = kitti_like_pair()
    models = {v: benchmark_model(v, pair[0]) for v in args.variants}
    backends = ["eager", "fused", "channels_last"]
    for half in (False, True):
        precision = "fp16" if half and cuda else "fp32"
        print_table(f"Network forward pass on {device.type}, {precision} (ms per batch; frames/s; vs eager)",
                    ("net", "input", "backend", "ms", "frames/s", "vs eager"),
                    network_rows(models, pair, backends, device, args.rounds, half=half and cuda, sync=sync))

    frontends: dict[str, object] = {"orb": OrbFrontend(num_features=2000), "sift": SiftFrontend(num_features=2000)}
    for variant, model in models.items():
        for fp16 in (False, True):
            frontends[f"yolopoint-{variant} {'fp16' if fp16 else 'fp32'}"] = YoloPointFrontend(
                copy.deepcopy(model), KITTI_CLASSES, dataclasses.replace(RANDOM_NET, fp16=fp16), device)
    rows = frontend_rows(frontends, pair, args.rounds, sync=sync)
    print_table(f"Whole frontend on {device.type} (post-processing on the device; ms; calls/s; vs ORB; keypoints)",
                ("frontend", "input", "ms", "calls/s", "vs orb", "vs xfeat", "keypoints"), rows)
    s_stereo = [float(r[2]) for r in rows if r[0].startswith("yolopoint-s") and r[1] == "stereo"]

    # The VO iteration needs real matches (random weights give thousands of outlier keypoints and a RANSAC on
    # them): the bundled trained N, the one trained model there is.
    vo_frontends: dict[str, object] = {"orb": frontends["orb"]}
    for fp16 in (False, True):
        vo_frontends[f"bundled yolopoint-n {'fp16' if fp16 else 'fp32'}"] = make_frontend(
            "yolopoint", device=args.device, yolopoint_settings={"fp16": fp16})
    with tempfile.TemporaryDirectory() as root:
        vo = step_rows(vo_frontends, make_sequence(root, args.frames), "stereo")
    print_table(f"Full stereo VO iteration on {device.type} (kitti_synth {args.frames} frames; ms medians)",
                ("frontend", "mode", "frontend ms", "filter ms", "matching ms", "pose ms", "total ms", "frames/s",
                 "vs orb", "keypoints", "inliers", "states"), vo)
    vo_iteration = [float(r[6]) for r in vo if r[0].startswith("bundled")]

    print_table(f"Joint network vs keypoint network + detector on {device.type} ({'fp16' if cuda else 'fp32'})",
                ("width", "input", "network", "ms", "vs two"),
                joint_rows(args.variants, pair, device, args.rounds, half=cuda, sync=sync))
    if s_stereo:
        print(f"\ntarget: S frontend on a stereo pair {min(s_stereo):.1f} ms (<= {TARGET_S_STEREO_MS} ms: "
              f"{'met' if min(s_stereo) <= TARGET_S_STEREO_MS else 'not met'})")
    print(f"target: full stereo VO iteration, bundled N {min(vo_iteration):.1f} ms (<= {TARGET_VO_ITERATION_MS} ms: "
          f"{'met' if min(vo_iteration) <= TARGET_VO_ITERATION_MS else 'not met'})")
    if cuda:
        print(f"peak GPU memory {torch.cuda.max_memory_allocated() / 2**20:.0f} MiB")
    print(f"peak RSS {peak_rss_mb():.0f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
