"""The bundled YOLOPoint-N's stereo frontend per option, in one process, interleaved: the default, the right image
through the keypoint part only (what `stereo_right_boxes: false` asks of it), `onnx_int8` and `openvino_bf16` where
available.
With --baseline-source DIR, also "before": the same frontend with DIR's keypoint post-processing
(`features/postprocess.extract_keypoints` of another checkout, e.g. `git worktree add DIR <commit>`) in place of
this tree's. On a loaded machine this resolves what separate runs cannot: every arm sees the same load.

    python bench/bench_frontend_options.py [--pairs 8] [--rounds 5] [--baseline-source DIR]
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np
from bench_frontend import machine_description, print_table

import yolopoint_ros.features.yolopoint as yolopoint_module
from yolopoint_ros.data.synth.world import build_world
from yolopoint_ros.errors import ConfigError
from yolopoint_ros.features.factory import make_frontend
from yolopoint_ros.model.optimize import onnx_available, openvino_available


def baseline_extract(source: Path):
    """`extract_keypoints` of the checkout at `source`, loaded from its file."""
    spec = importlib.util.spec_from_file_location("baseline_postprocess",
                                                  source / "yolopoint_ros" / "features" / "postprocess.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module.extract_keypoints


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=8, help="stereo pairs of a kitti_synth urban world")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds (median reported)")
    parser.add_argument("--baseline-source", type=Path, help="another checkout whose keypoint NMS is 'before'")
    args = parser.parse_args(argv)
    print(f"machine: {machine_description()}")
    world = build_world("urban", 0, args.pairs + 1)
    pairs = [list(world.frame(i).images[:2]) for i in range(1, args.pairs + 1)]
    ours = yolopoint_module.extract_keypoints
    default = make_frontend("yolopoint")
    arms: dict[str, tuple] = {}  # name -> (frontend, box flags, extract_keypoints)
    if args.baseline_source:
        arms["before (baseline's keypoint NMS)"] = (default, None, baseline_extract(args.baseline_source))
    arms["default"] = (default, None, ours)
    arms["right image: keypoints only"] = (default, [True, False], ours)
    if onnx_available():
        int8 = make_frontend("yolopoint", yolopoint_settings={"backend": "onnx_int8"})
        arms["onnx_int8"] = (int8, None, ours)
        arms["onnx_int8, right image: keypoints only"] = (int8, [True, False], ours)
    if openvino_available():
        try:
            bf16 = make_frontend("yolopoint", yolopoint_settings={"backend": "openvino_bf16"})
            arms["openvino_bf16"] = (bf16, None, ours)
            arms["openvino_bf16, right image: keypoints only"] = (bf16, [True, False], ours)
        except ConfigError as error:
            print(f"no openvino_bf16 arm: {error}")

    def per_pair_ms(frontend, boxes, extract) -> float:
        yolopoint_module.extract_keypoints = extract
        start = time.perf_counter()
        for pair in pairs:
            frontend.detect(pair, boxes)
        return (time.perf_counter() - start) / len(pairs) * 1e3

    for arm in arms.values():
        per_pair_ms(*arm)  # warm-up
    samples: dict[str, list[float]] = {name: [] for name in arms}
    for _ in range(args.rounds):
        for name, arm in arms.items():
            samples[name].append(per_pair_ms(*arm))
    yolopoint_module.extract_keypoints = ours
    medians = {name: float(np.median(values)) for name, values in samples.items()}
    reference = next(iter(medians.values()))
    print_table(f"Bundled YOLOPoint-N stereo frontend, 1241x376, {args.pairs} pairs, medians of {args.rounds} "
                f"interleaved rounds (ms per pair; vs the first arm)", ("arm", "ms per pair", "vs first"),
                [(name, f"{ms:.1f}", f"{ms / reference:.2f}") for name, ms in medians.items()])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
