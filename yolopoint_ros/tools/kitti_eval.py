"""kitti_eval: KITTI odometry metrics (devkit t_rel/r_rel, ATE, RPE) of a trajectory file against ground truth."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from yolopoint_ros.cli import report_error
from yolopoint_ros.data.kitti import read_times
from yolopoint_ros.data.poses import read_poses, times_path_for
from yolopoint_ros.errors import YolopointError
from yolopoint_ros.eval.alignment import ALIGNMENTS
from yolopoint_ros.eval.association import associate_by_stamps
from yolopoint_ros.eval.odometry import evaluate_trajectories, format_report


def _gt_times_path(args: argparse.Namespace) -> Path | None:
    if args.gt_times:
        return Path(args.gt_times)
    gt = Path(args.gt)  # KITTI layout: <root>/poses/XX.txt and <root>/sequences/XX/times.txt
    candidate = gt.parent.parent / "sequences" / gt.stem / "times.txt"
    return candidate if candidate.is_file() else None


def _est_times_path(args: argparse.Namespace) -> Path | None:
    if args.est_times:
        return Path(args.est_times)
    candidate = times_path_for(args.est)
    return candidate if candidate.is_file() else None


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
    parser.add_argument("--gt-times", help="ground-truth stamps (default: sequences/XX/times.txt beside poses/XX.txt)")
    parser.add_argument("--est-times", help="estimate stamps (default: the _times.txt our tools write beside it)")
    parser.add_argument("--time-offset", type=float, metavar="S",
                        help="estimate stamps minus ground-truth stamps (default: found, e.g. the --epoch-offset of "
                             "kitti_to_bag)")
    parser.add_argument("--plot", metavar="PNG", help="write a figure: top view and errors over distance")
    parser.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    args = parser.parse_args(argv)
    align = args.align or ("sim3" if args.mono else "se3")

    try:
        gt_poses, est_poses = read_poses(args.gt), read_poses(args.est)
        gt_times, est_times = _gt_times_path(args), _est_times_path(args)
        note = None
        if gt_times and est_times:  # else estimate row i is ground-truth frame i
            frames, offset_s = associate_by_stamps(read_times(gt_times), read_times(est_times), len(gt_poses),
                                                   len(est_poses), args.time_offset)
            gt_poses = gt_poses[frames]
            dropped = int(frames[-1] - frames[0] + 1 - len(frames)) if len(frames) else 0
            note = f"poses paired with ground truth by stamp ({est_times.name}): frames {frames[0]}–{frames[-1]}"
            if offset_s:
                note += f", estimate stamps {offset_s:.3f} s later than the ground truth's"
            if dropped:
                note += f", {dropped} of them without an estimate (dropped by a live run)"
        evaluation = evaluate_trajectories(gt_poses, est_poses, align)
        summary = evaluation.summary()
        if note:
            summary["notes"] = [note, *summary.get("notes", [])]
        if args.plot:
            from yolopoint_ros.eval.plots import plot_evaluation  # matplotlib: imported only when asked for

            plot_evaluation(evaluation, args.plot, title=f"{args.est} vs {args.gt}")
            summary["plot"] = args.plot
    except (YolopointError, OSError) as exc:
        return report_error("kitti_eval", exc)

    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_report(summary))
        if args.plot:
            print(f"plot      {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
