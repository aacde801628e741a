"""kitti_eval: KITTI odometry metrics (devkit t_rel/r_rel, ATE, RPE) of a trajectory file against ground truth."""

from __future__ import annotations

import argparse
import json
import sys

from yolopoint_ros.data.poses import read_poses
from yolopoint_ros.errors import YolopointError
from yolopoint_ros.eval.alignment import ALIGNMENTS
from yolopoint_ros.eval.odometry import evaluate_trajectories, format_report
from yolopoint_ros.eval.plots import plot_evaluation


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="kitti_eval",
        description="Evaluate an estimated trajectory (KITTI pose format) against ground truth.",
    )
    parser.add_argument("--gt", required=True, help="ground-truth poses, KITTI format (e.g. poses/00.txt)")
    parser.add_argument("--est", required=True, help="estimated poses, KITTI format, same frames (may be a prefix)")
    parser.add_argument(
        "--align", choices=ALIGNMENTS, help="Umeyama alignment of positions (default: se3, sim3 with --mono)"
    )
    parser.add_argument("--mono", action="store_true", help="monocular estimate of unknown scale: implies --align sim3")
    parser.add_argument("--plot", metavar="PNG", help="write a figure: top view and errors over distance")
    parser.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    args = parser.parse_args(argv)
    align = args.align or ("sim3" if args.mono else "se3")

    try:
        evaluation = evaluate_trajectories(read_poses(args.gt), read_poses(args.est), align)
        summary = evaluation.summary()
        if args.plot:
            plot_evaluation(evaluation, args.plot, title=f"{args.est} vs {args.gt}")
            summary["plot"] = args.plot
    except YolopointError as exc:
        print(f"kitti_eval: error: {exc}", file=sys.stderr)
        return 2

    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_report(summary))
        if args.plot:
            print(f"plot      {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
