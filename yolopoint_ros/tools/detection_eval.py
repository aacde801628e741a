"""detection_eval: per-class AP of the YOLOPoint frontend's boxes on labelled KITTI-layout sequences."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.cli import check_output_path, report_error
from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.data.kitti import LABEL_FOLDER, KittiSequence
from yolopoint_ros.errors import ConfigError, DatasetError, YolopointError
from yolopoint_ros.eval.detection import CLASS_ID, ClassAP, evaluate_detections, format_table, mean_ap
from yolopoint_ros.features.base import Frontend
from yolopoint_ros.features.factory import make_frontend
from yolopoint_ros.progress import ProgressBar


def open_sequences(seq_dirs: list[str], every: int) -> list[KittiSequence]:
    """Every `every`-th frame of each sequence, all labels read (checked) before the network is loaded."""
    sequences = []
    for seq_dir in seq_dirs:
        sequence = KittiSequence(seq_dir, frames=slice(None, None, every))
        if not sequence.has_labels:
            raise DatasetError(
                f"{sequence.path / LABEL_FOLDER}: folder missing, so there is no ground truth to score boxes "
                "against; render a labelled sequence with kitti_synth or add labels/NNNNNN.txt per frame"
            )
        for i in range(len(sequence)):
            sequence.labels(i)
        sequences.append(sequence)
    return sequences


def kitti_class_ids(frontend: Frontend) -> np.ndarray:
    """For each class_id of the frontend, the index of that class in KITTI_CLASSES (-1: not a KITTI class).

    A checkpoint may list its classes in another order than KITTI_CLASSES, which the labels use.
    """
    ids = np.array([KITTI_CLASSES.index(n) if n in KITTI_CLASSES else -1 for n in frontend.class_names], np.int64)
    if not (ids >= 0).any():
        raise ConfigError(
            f"the checkpoint's classes ({', '.join(frontend.class_names) or 'none'}) include none of "
            f"{', '.join(KITTI_CLASSES)}: pass --weights of a KITTI-trained YOLOPoint"
        )
    return ids


def detect_boxes(frontend: Frontend, sequences: list[KittiSequence],
                 show_progress: bool) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(detections, ground truth) per evaluated frame, both with class_id in KITTI_CLASSES."""
    to_kitti = kitti_class_ids(frontend)
    detections, ground_truth = [], []
    progress = ProgressBar(sum(len(s) for s in sequences), "detection_eval", "frames", enabled=show_progress)
    for sequence in sequences:
        for i in range(len(sequence)):
            boxes = frontend.detect([sequence.image(i, 0)])[0].boxes.copy()
            boxes[:, CLASS_ID] = to_kitti[boxes[:, CLASS_ID].astype(np.int64)]
            detections.append(boxes[boxes[:, CLASS_ID] >= 0])
            ground_truth.append(sequence.gt_boxes(i))
            progress.update(len(detections), sequence.name)
    return detections, ground_truth


def _summary(args: argparse.Namespace, sequences: list[KittiSequence], results: dict[str, ClassAP]) -> dict:
    overall = mean_ap(results)
    return {
        "sequences": [str(s.path) for s in sequences],
        "frames": sum(len(s) for s in sequences),
        "every": args.every,
        "weights": args.weights,
        "iou_threshold": args.iou,
        "min_gt_height_px": args.min_height,
        "conf_threshold": args.conf,
        "classes": {name: r.to_json() for name, r in results.items()},
        "mAP": None if math.isnan(overall) else overall,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="detection_eval", description=__doc__)
    parser.add_argument("seq_dirs", nargs="+", metavar="SEQ_DIR",
                        help="KITTI-layout sequence folder with labels/ (e.g. kitti_synth's <root>/sequences/00)")
    parser.add_argument("--weights", default=None,
                        help="YOLOPoint checkpoint (.pth.tar); default: what make_frontend uses without one")
    parser.add_argument("--device", default="auto", help="torch device: auto, cpu, cuda")
    parser.add_argument("--iou", type=float, default=0.5, help="IoU for a detection to match a box (default 0.5)")
    parser.add_argument("--min-height", type=float, default=25.0,
                        help="ground truth shorter than this (px) is don't-care, as in KITTI's moderate level "
                             "(default 25)")
    parser.add_argument("--every", type=int, default=1, help="evaluate every N-th frame (default 1)")
    parser.add_argument("--conf", type=float, default=0.001,
                        help="box confidence threshold of the network; low, as YOLO evaluates (default 0.001)")
    parser.add_argument("--json", metavar="PATH", help="also write the numbers to PATH as JSON")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    args = parser.parse_args(argv)
    if args.every < 1:
        parser.error(f"--every {args.every}: use an integer >= 1")
    if not 0.0 < args.iou <= 1.0:
        parser.error(f"--iou {args.iou}: use a value in (0, 1]")
    if args.min_height < 0:
        parser.error(f"--min-height {args.min_height}: use a height in pixels >= 0")

    try:
        if args.json:
            check_output_path(args.json)
        sequences = open_sequences(args.seq_dirs, args.every)
        # An AP curve needs the weak boxes too: the frontend's deployed threshold would cut it off early.
        frontend = make_frontend("yolopoint", weights=args.weights, device=args.device,
                                 yolopoint_settings={"conf_thres_box": args.conf})
        detections, ground_truth = detect_boxes(frontend, sequences, not args.no_progress)
    except (YolopointError, OSError) as exc:
        return report_error("detection_eval", exc)
    results = evaluate_detections(detections, ground_truth, KITTI_CLASSES, args.iou, args.min_height)
    summary = _summary(args, sequences, results)
    print(f"detection_eval: {summary['frames']} frames of {len(sequences)} sequence(s), IoU {args.iou}, "
          f"ground truth >= {args.min_height:g} px tall, boxes from conf {args.conf:g}")
    print(format_table(results, args.iou))
    if args.json:
        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps(summary, indent=2) + "\n")
        print(f"json      {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
