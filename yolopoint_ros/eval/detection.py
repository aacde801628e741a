"""Object-detection metrics: COCO-style average precision per class over many images, and its table.

Owns the matching of detections to ground-truth boxes (greedy, best score first, with "don't care" handling
of ground truth too small to count) and the area under the interpolated precision/recall curve. Boxes are
arrays like Features.boxes (features/base.py): x_min, y_min, x_max, y_max, score, class_id.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

# COCO's recall points 0, 0.01, ..., 1 (pycocotools' recThrs); VOC 2007's 11 points would be coarser.
RECALL_POINTS = np.linspace(0.0, 1.0, 101)
SCORE, CLASS_ID = 4, 5  # columns of Features.boxes


@dataclass(frozen=True)
class DetectionMatches:
    """Counted detections of one class over all images, best score first, and the ground truth they compete for.

    Detections that hit an ignored ground-truth box, or are themselves too small and hit nothing, are left
    out: they are neither true nor false positives.
    """

    scores: np.ndarray  # D float, descending
    true_positive: np.ndarray  # D bool, aligned with scores
    num_gt: int  # ground-truth boxes that count (not ignored)


@dataclass(frozen=True)
class ClassAP:
    """AP of one class and its operating point of best F1 (precision, recall, and the score threshold there).

    ap is nan when the class has no counted ground truth; precision/recall are 0 and score_threshold nan
    when no detection counts.
    """

    ap: float
    num_gt: int
    num_detections: int  # every detection of the class, ignored ones included
    true_positives: int  # at the lowest score, i.e. max recall × num_gt
    precision: float
    recall: float
    score_threshold: float

    def to_json(self) -> dict[str, float | int | None]:
        """Fields as a JSON-ready dict; nan (not valid JSON) becomes None."""
        return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in dataclasses.asdict(self).items()}


def _heights(boxes: np.ndarray) -> np.ndarray:
    return boxes[:, 3] - boxes[:, 1]


def _checked(boxes: np.ndarray, min_columns: int, what: str) -> np.ndarray:
    boxes = np.asarray(boxes, dtype=np.float32)
    if boxes.size == 0:
        return boxes.reshape(0, max(min_columns, boxes.shape[-1] if boxes.ndim == 2 else 0))
    if boxes.ndim != 2 or boxes.shape[1] < min_columns:
        raise ValueError(f"{what} must be N×{min_columns} or wider (x_min, y_min, x_max, y_max, score, ...), "
                         f"got shape {boxes.shape}")
    return boxes


def _match_image(detections: np.ndarray, ground_truth: np.ndarray, iou_threshold: float,
                 min_gt_height_px: float) -> tuple[np.ndarray, np.ndarray]:
    """One image: (scores, true_positive) of its counted detections, in the image's best-first order."""
    order = np.argsort(-detections[:, SCORE], kind="stable")
    detections = detections[order]
    ignored_gt = _heights(ground_truth) < min_gt_height_px
    matched = np.zeros(len(ground_truth), dtype=bool)
    if len(ground_truth) and len(detections):
        import torch  # here, so that detection_eval checks its inputs before torch loads

        from yolopoint_ros.features.postprocess import box_iou

        ious = box_iou(torch.from_numpy(detections[:, :4]), torch.from_numpy(ground_truth[:, :4])).numpy()
    else:
        ious = np.zeros((len(detections), len(ground_truth)), np.float32)
    counted, true_positive = [], []
    for row, detection in zip(ious, detections, strict=True):
        overlapping = (row >= iou_threshold) & ~matched
        # Counted ground truth is claimed first; only without it does a detection fall on an ignored box, which
        # absorbs it (pycocotools' order), so a small box never steals the match of a counted one.
        hits_counted, hits_ignored = overlapping & ~ignored_gt, overlapping & ignored_gt
        if hits_counted.any() or hits_ignored.any():
            candidates = hits_counted if hits_counted.any() else hits_ignored
            matched[int(np.argmax(np.where(candidates, row, -1.0)))] = True
            if candidates is hits_counted:
                counted.append(detection[SCORE])
                true_positive.append(True)
        elif detection[3] - detection[1] >= min_gt_height_px:  # shorter: too small to be a false positive either
            counted.append(detection[SCORE])
            true_positive.append(False)
    return np.asarray(counted, np.float32), np.asarray(true_positive, bool)


def match_detections(detections: Sequence[np.ndarray], ground_truth: Sequence[np.ndarray],
                     iou_threshold: float = 0.5, min_gt_height_px: float = 0.0) -> DetectionMatches:
    """Match one class's detections (per image N×5+, with score) to its ground truth (per image K×4+).

    Per image, detections take turns best score first, each claiming the highest-IoU unmatched ground-truth
    box with IoU >= iou_threshold (a second detection of a box is a false positive). Ground truth shorter
    than min_gt_height_px is "don't care": a detection on it, or an unmatched detection that short, is dropped.
    """
    if len(detections) != len(ground_truth):
        raise ValueError(f"{len(detections)} images of detections but {len(ground_truth)} of ground truth: "
                         "pass one array of each per image, in the same order")
    if not 0.0 < iou_threshold <= 1.0:
        raise ValueError(f"iou_threshold={iou_threshold} is out of range: use a value in (0, 1]")
    scores, true_positive, num_gt = [], [], 0
    for image_detections, image_gt in zip(detections, ground_truth, strict=True):
        image_detections = _checked(image_detections, 5, "detections")
        image_gt = _checked(image_gt, 4, "ground truth")
        image_scores, image_tp = _match_image(image_detections, image_gt, iou_threshold, min_gt_height_px)
        scores.append(image_scores)
        true_positive.append(image_tp)
        num_gt += int((_heights(image_gt) >= min_gt_height_px).sum())
    all_scores = np.concatenate(scores) if scores else np.zeros(0, np.float32)
    order = np.argsort(-all_scores, kind="stable")  # ties keep image order, as pycocotools' mergesort does
    all_tp = np.concatenate(true_positive) if true_positive else np.zeros(0, bool)
    return DetectionMatches(all_scores[order], all_tp[order], num_gt)


def precision_recall(matches: DetectionMatches) -> tuple[np.ndarray, np.ndarray]:
    """Precision and recall after each counted detection, best score first; recall is nan without ground truth."""
    tp = np.cumsum(matches.true_positive)
    precision = tp / np.arange(1, len(tp) + 1)
    recall = tp / matches.num_gt if matches.num_gt else np.full(len(tp), np.nan)
    return precision, recall


def ap_from_matches(matches: DetectionMatches) -> float:
    """COCO's 101-point interpolated AP: the mean over recall r in {0, 0.01, ..., 1} of the best precision at
    recall >= r (0 where that recall is never reached). nan without counted ground truth."""
    if matches.num_gt == 0:
        return math.nan
    if len(matches.scores) == 0:
        return 0.0
    precision, recall = precision_recall(matches)
    # The monotone envelope: precision at a recall level is the best achievable at that recall or beyond.
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    first_reaching = np.searchsorted(recall, RECALL_POINTS, side="left")
    reached = first_reaching < len(recall)
    sampled = np.where(reached, envelope[np.minimum(first_reaching, len(recall) - 1)], 0.0)
    return float(sampled.mean())


def average_precision(detections: Sequence[np.ndarray], ground_truth: Sequence[np.ndarray],
                      iou_threshold: float = 0.5, min_gt_height_px: float = 0.0) -> float:
    """AP of one class over many images (COCO 101-point interpolation, see ap_from_matches).

    detections: per image N×5 or wider (x_min, y_min, x_max, y_max, score, ...); ground_truth: per image K×4
    or wider. Matching and the min_gt_height_px "don't care" rule are match_detections'. nan without ground truth.
    """
    return ap_from_matches(match_detections(detections, ground_truth, iou_threshold, min_gt_height_px))


def class_ap(detections: Sequence[np.ndarray], ground_truth: Sequence[np.ndarray], iou_threshold: float = 0.5,
             min_gt_height_px: float = 0.0) -> ClassAP:
    """average_precision together with its counts and the operating point of best F1."""
    matches = match_detections(detections, ground_truth, iou_threshold, min_gt_height_px)
    num_detections = sum(len(d) for d in detections)
    true_positives = int(matches.true_positive.sum())
    precision, recall, score = 0.0, 0.0, math.nan
    if matches.num_gt and len(matches.scores):
        precisions, recalls = precision_recall(matches)
        f1 = 2 * precisions * recalls / np.maximum(precisions + recalls, 1e-12)
        best = int(np.argmax(f1))
        precision, recall, score = float(precisions[best]), float(recalls[best]), float(matches.scores[best])
    return ClassAP(ap_from_matches(matches), matches.num_gt, num_detections, true_positives, precision, recall,
                   score)


def evaluate_detections(per_image_detections: Sequence[np.ndarray], per_image_gt: Sequence[np.ndarray],
                        class_names: Sequence[str], iou_threshold: float = 0.5,
                        min_gt_height_px: float = 0.0) -> dict[str, ClassAP]:
    """ClassAP of every class, from per-image M×6 detections and K×6 ground truth whose class_id column indexes
    class_names (the score column of ground truth is unused). Classes without ground truth get ap = nan."""
    if len(per_image_detections) != len(per_image_gt):
        raise ValueError(f"{len(per_image_detections)} images of detections but {len(per_image_gt)} of ground "
                         "truth: pass one array of each per image, in the same order")
    detections = [_checked(d, 6, "detections") for d in per_image_detections]
    ground_truth = [_checked(g, 6, "ground truth") for g in per_image_gt]
    return {
        name: class_ap([d[d[:, CLASS_ID] == class_id] for d in detections],
                       [g[g[:, CLASS_ID] == class_id] for g in ground_truth], iou_threshold, min_gt_height_px)
        for class_id, name in enumerate(class_names)
    }


def mean_ap(results: Mapping[str, ClassAP]) -> float:
    """Mean AP over the classes that have ground truth; nan when none has."""
    values = [r.ap for r in results.values() if r.num_gt > 0]
    return float(np.mean(values)) if values else math.nan


def format_table(results: Mapping[str, ClassAP], iou_threshold: float = 0.5) -> str:
    """One row per class (AP '-' without ground truth) and the mAP line."""
    percent = round(iou_threshold * 100)
    header = f"{'class':<12} {'gt':>6} {'dets':>7} {'TP':>6} {f'AP{percent}':>7} {'P@bestF1':>9} {'R@bestF1':>9} " \
             f"{'score@bestF1':>13}"
    lines = [header, "-" * len(header)]
    for name, r in results.items():
        ap = "-" if math.isnan(r.ap) else f"{r.ap:.3f}"
        score = "-" if math.isnan(r.score_threshold) else f"{r.score_threshold:.3f}"
        lines.append(f"{name:<12} {r.num_gt:>6} {r.num_detections:>7} {r.true_positives:>6} {ap:>7} "
                     f"{r.precision:>9.3f} {r.recall:>9.3f} {score:>13}")
    overall = mean_ap(results)
    lines.append(f"mAP{percent} over classes with ground truth: {'-' if math.isnan(overall) else f'{overall:.3f}'}")
    return "\n".join(lines)
