"""`vo_offline`: run the VO engine over a KITTI-format sequence; write the trajectory and per-frame timings."""

from __future__ import annotations

import argparse
import csv
from collections import Counter
from pathlib import Path

import numpy as np

from yolopoint_ros.cli import report_error
from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.data.poses import TrajectoryWriter
from yolopoint_ros.errors import ConfigError, DatasetError, YolopointError
from yolopoint_ros.features.factory import DEFAULT_FRONTEND, FRONTENDS, make_frontend
from yolopoint_ros.features.yolopoint_config import parse_settings, settings_summary
from yolopoint_ros.progress import ProgressBar
from yolopoint_ros.vo.config import BOX_SOURCES, MODES, SCALE_SOURCES, VOConfig
from yolopoint_ros.vo.odometry import VisualOdometry
from yolopoint_ros.vo.types import Frame, FrameResult

CSV_COLUMNS = ("frame", "stamp_s", "state", "frontend_ms", "filter_ms", "matching_ms", "pose_ms", "keypoints",
               "dynamic_removed", "matches", "inliers", "map_points", "scale_restarted", "ground_points",
               "scale_correction")


def kitti_frame(sequence: KittiSequence, i: int, stereo: bool = True) -> Frame:
    """The VO engine's input for selected frame i of a sequence (right image when stereo, gt boxes when labelled)."""
    return Frame(stamp_s=float(sequence.times[i]), left=sequence.image(i, 0),
                 right=sequence.image(i, 1) if stereo else None,
                 gt_boxes=sequence.gt_boxes(i) if sequence.has_labels else None, index=sequence.frame_number(i))


def parse_frames(text: str | None) -> slice | None:
    """'A:B', 'A:' or ':B' -> slice; None -> None (all frames)."""
    if text is None:
        return None
    start, sep, stop = text.partition(":")
    try:
        if not sep:
            raise ValueError(text)
        return slice(int(start) if start else None, int(stop) if stop else None)
    except ValueError as exc:
        raise ConfigError(f"--frames {text!r}: expected A:B with integers, e.g. 0:300 (A or B may be empty)") from exc


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vo_offline", description=__doc__)
    parser.add_argument("seq_dir", help="KITTI sequence folder, e.g. dataset/sequences/00")
    parser.add_argument("--output", required=True, help="trajectory file (KITTI poses, one line per frame)")
    parser.add_argument("--frontend", choices=FRONTENDS, default=None, help=f"default: {DEFAULT_FRONTEND}")
    parser.add_argument("--weights", help="YOLOPoint checkpoint (.pth.tar) of --frontend yolopoint "
                        "(default: the bundled YOLOPointN_synth)")
    parser.add_argument("--device", default="auto", help="torch device of the yolopoint frontend: auto|cpu|cuda")
    parser.add_argument("--yolopoint", action="append", metavar="NAME=VALUE",
                        help="a YOLOPoint frontend setting, as the node's yolopoint.* parameters "
                             "(e.g. detection_threshold=0.015); repeat for more")
    parser.add_argument("--num-features", type=int, default=2000, help="keypoints per image of orb/sift")
    parser.add_argument("--mode", choices=MODES, default="stereo")
    parser.add_argument("--boxes", choices=BOX_SOURCES, default="model",
                        help="dynamic-filter boxes: from the frontend, the sequence labels, or no filtering")
    parser.add_argument("--no-box-motion-check", action="store_true",
                        help="stereo: drop the keypoints of every dynamic box, also of those whose keypoints fit the "
                             "camera's motion (parked cars), as before box_motion_check")
    parser.add_argument("--no-motion-prior", action="store_true",
                        help="stereo: keep every WEAK step as PnP gives it, also one far from the constant-velocity "
                             "prediction (max_acceleration_mps2 0), as before the motion prior check")
    parser.add_argument("--no-carry-over", action="store_true",
                        help="stereo, --boxes model: drop only the keypoints in this frame's boxes, also where a near "
                             "vehicle's keypoints were dynamic in the previous frame (dynamic_carry_over false), as "
                             "before the carry-over")
    parser.add_argument("--scale", choices=SCALE_SOURCES, default="map",
                        help="mono scale: map (fixed at initialisation, first baseline of length 1), "
                             "camera_height (metric, from the ground plane under the camera at --camera-height), "
                             "or step lengths from the ground-truth poses (the paper's protocol)")
    parser.add_argument("--camera-height", type=float, default=VOConfig.mono_camera_height_m, metavar="M",
                        help="--scale camera_height: the camera's height above the ground, m (default "
                             f"{VOConfig.mono_camera_height_m:g}: KITTI's)")
    parser.add_argument("--frames", help="A:B, the frames to run (default: all)")
    parser.add_argument("--timings", help="per-frame CSV: state, timings (ms), keypoints, matches, inliers, "
                        "map points, scale restarts, ground points and the scale correction (mono)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return parser


def _checks(config: VOConfig) -> str:
    """The stereo checks' settings, as the summary line states them."""
    if config.mode != "stereo":
        return "stereo checks n/a"
    prior = f"{config.max_acceleration_mps2:g} m/s²" if config.max_acceleration_mps2 > 0 else "off"
    return (f"box motion check {'on' if config.box_motion_check else 'off'}, motion prior {prior}, "
            f"carry-over {'on' if config.carries_over else 'off'}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except (YolopointError, OSError) as exc:
        return report_error("vo_offline", exc)


def run(args: argparse.Namespace) -> int:
    sequence = KittiSequence(args.seq_dir, parse_frames(args.frames))
    stereo = args.mode == "stereo"
    if stereo and not sequence.has_stereo:
        raise DatasetError(f"{sequence.path}: no image_1/ for stereo; use --mode mono")
    if args.boxes == "gt" and not sequence.has_labels:
        raise DatasetError(f"{sequence.path}: --boxes gt needs a labels/ folder; use --boxes model or none")
    gt_steps = None
    if not stereo and args.scale == "gt":
        if sequence.poses is None:
            raise DatasetError(f"{sequence.path}: --scale gt needs the poses file <root>/poses/{sequence.name}.txt")
        positions = sequence.poses[:, :3, 3]
        gt_steps = np.concatenate([[0.0], np.linalg.norm(np.diff(positions, axis=0), axis=1)])

    frontend_name = args.frontend or DEFAULT_FRONTEND
    if frontend_name != "yolopoint" and (args.weights or args.yolopoint):
        raise ConfigError(f"--weights and --yolopoint configure the yolopoint frontend, not {frontend_name}: "
                          "drop them or use --frontend yolopoint")
    frontend = make_frontend(frontend_name, args.weights, args.device, args.num_features,
                             parse_settings(args.yolopoint))
    config = VOConfig(mode=args.mode, box_source=args.boxes, scale_source=args.scale,
                      mono_camera_height_m=args.camera_height,
                      box_motion_check=not args.no_box_motion_check, dynamic_carry_over=not args.no_carry_over,
                      **({"max_acceleration_mps2": 0.0} if args.no_motion_prior else {}))
    vo = VisualOdometry(frontend, sequence.camera, config)
    scale = {"stereo": "stereo baseline (metric)", "gt": "ground-truth step lengths",
             "map": "the map's, fixed at initialisation (first baseline 1, no metric scale)",
             "camera_height": f"the ground plane {config.mono_camera_height_m:g} m under the camera (metric)"
             }[vo.scale_source]
    settings = (f"{settings_summary(frontend.config, frontend.settings_origin)}, "
                f"backend {frontend.backend_description}, " if frontend_name == "yolopoint" else "")
    print(f"vo_offline: frontend {frontend_name}{' (default)' if args.frontend is None else ''}, "
          f"weights {args.weights or ('bundled' if frontend_name == 'yolopoint' else '-')}, {settings}"
          f"mode {args.mode}, boxes {args.boxes}, scale source: {scale}, {_checks(config)}, "
          f"sequence {sequence.path} ({len(sequence)} frames)")

    results = []
    with TrajectoryWriter(args.output) as trajectory:
        progress = ProgressBar(len(sequence), "vo_offline", "frames", enabled=not args.no_progress)
        for i in range(len(sequence)):
            result = vo.process(kitti_frame(sequence, i, stereo), None if gt_steps is None else gt_steps[i])
            trajectory.write(result.T_world_cam, result.stamp_s)
            results.append(_row(result))
            progress.update(i + 1)
    if args.timings:
        write_timings(args.timings, results)
    _print_summary(results, args.output)
    return 0


def _row(result: FrameResult) -> dict:
    timings = result.timings_ms
    return {"frame": result.index, "stamp_s": f"{result.stamp_s:.6f}", "state": result.state.value,
            **{f"{key}_ms": f"{timings[key]:.3f}" for key in ("frontend", "filter", "matching", "pose")},
            "keypoints": len(result.features), "dynamic_removed": len(result.dynamic_keypoints_px),
            "matches": result.num_matches, "inliers": result.num_inliers, "map_points": result.map_points,
            "scale_restarted": int(result.scale_restarted), "ground_points": result.ground_points,
            "scale_correction": f"{result.scale_correction:.6g}"}


def write_timings(path: str, rows: list[dict]) -> None:
    """The per-frame CSV, written atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


def _print_summary(rows: list[dict], output: str) -> None:
    states = Counter(row["state"] for row in rows)
    total_ms = np.array([sum(float(row[f"{key}_ms"]) for key in ("frontend", "filter", "matching", "pose"))
                         for row in rows])
    print(f"vo_offline: {len(rows)} frames -> {Path(output)}; states "
          + ", ".join(f"{state} {count}" for state, count in sorted(states.items()))
          + f"; per frame {np.median(total_ms):.1f} ms median, {np.percentile(total_ms, 95):.1f} ms p95"
          + f"; mono scale restarts {sum(row['scale_restarted'] for row in rows)}")


if __name__ == "__main__":
    raise SystemExit(main())
