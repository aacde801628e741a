"""Average precision on hand-computed cases, and detection_eval end to end on a tiny synthetic sequence.

The end-to-end network is a real YOLOPoint-N whose Detect heads are set (not trained) to ignore the image:
every P5 cell predicts one 32×32 `Car` box of the same score, so its boxes are known without running it.
"""

import json
import math

import numpy as np
import pytest
import torch

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.data.kitti import ObjectLabel, write_labels
from yolopoint_ros.eval.detection import average_precision, class_ap, evaluate_detections
from yolopoint_ros.model import build_model, save_checkpoint
from yolopoint_ros.tools.detection_eval import main
from yolopoint_ros.tools.kitti_synth import main as kitti_synth

CAR, PEDESTRIAN = KITTI_CLASSES.index("Car"), KITTI_CLASSES.index("Pedestrian")
# Precision 1 up to recall 1/2 and nothing beyond: COCO's recall points 0, 0.01, ..., 0.5 are 51 of 101.
HALF_RECALL_AP = 51 / 101


def boxes(*rows: tuple[float, ...]) -> np.ndarray:
    """Boxes from (x_min, y_min, x_max, y_max, score) rows; an N×5 float32 array."""
    return np.array(rows, np.float32).reshape(-1, 5)


def test_perfect_detections_give_ap_one():
    gt = [boxes((0, 0, 10, 20, 1), (30, 0, 40, 20, 1)), boxes((5, 5, 25, 25, 1))]
    detections = [boxes((0, 0, 10, 20, 0.9), (30, 0, 40, 20, 0.3)), boxes((5, 5, 25, 25, 0.6))]
    assert average_precision(detections, gt) == pytest.approx(1.0)


def test_half_the_ground_truth_missed_gives_the_first_51_recall_points():
    gt = [boxes((0, 0, 10, 10, 1), (20, 0, 30, 10, 1)), boxes((0, 0, 10, 10, 1), (20, 0, 30, 10, 1))]
    detections = [boxes((0, 0, 10, 10, 0.9)), boxes((20, 0, 30, 10, 0.8))]
    assert average_precision(detections, gt) == pytest.approx(HALF_RECALL_AP)


def test_false_positive_ranked_first_halves_the_precision_everywhere():
    # The first detection overlaps the gt by IoU 1/3 < 0.5: a false positive, before the true one.
    gt = [boxes((0, 0, 10, 10, 1))]
    detections = [boxes((5, 0, 15, 10, 0.9), (0, 0, 10, 10, 0.8))]
    assert average_precision(detections, gt) == pytest.approx(0.5)
    assert average_precision(detections, gt, iou_threshold=0.3) == pytest.approx(1.0)  # IoU 1/3 now matches


def test_duplicate_detection_is_a_false_positive():
    # TP, duplicate of the same box (FP), TP: precision 1, 1/2, 2/3 at recall 1/2, 1/2, 1.
    # Envelope: 1 up to recall 0.5 (51 points), 2/3 above (50 points).
    gt = [boxes((0, 0, 10, 10, 1), (50, 0, 60, 10, 1))]
    detections = [boxes((0, 0, 10, 10, 0.9), (0, 0, 10, 10, 0.8), (50, 0, 60, 10, 0.7))]
    assert average_precision(detections, gt) == pytest.approx((51 + 50 * 2 / 3) / 101)
    result = class_ap(detections, gt)
    assert (result.num_gt, result.num_detections, result.true_positives) == (2, 3, 2)
    assert (result.precision, result.recall, result.score_threshold) == pytest.approx((2 / 3, 1.0, 0.7))


def test_small_ground_truth_and_small_unmatched_detections_are_dont_care():
    tall, short = (0, 0, 10, 40), (50, 0, 60, 10)
    gt = [boxes((*tall, 1), (*short, 1))]
    detections = [boxes((100, 0, 110, 10, 0.95),  # short and on nothing
                        (*short, 0.9), (*tall, 0.8))]
    # Counting everything: FP, TP, TP -> precision 0, 1/2, 2/3; the envelope is 2/3 at every recall.
    assert average_precision(detections, gt) == pytest.approx(2 / 3)
    # With a 20 px minimum only the tall box counts, and both short detections are neither TP nor FP.
    assert average_precision(detections, gt, min_gt_height_px=20) == pytest.approx(1.0)
    assert class_ap(detections, gt, min_gt_height_px=20).num_gt == 1
    # A tall detection on nothing stays a false positive.
    with_tall_fp = [boxes((100, 0, 110, 40, 0.95), (*short, 0.9), (*tall, 0.8))]
    assert average_precision(with_tall_fp, gt, min_gt_height_px=20) == pytest.approx(0.5)


def test_classes_are_scored_apart_and_classes_without_ground_truth_are_nan():
    car_box = (0, 0, 10, 20)
    gt = [np.array([[*car_box, 1, CAR], [40, 0, 50, 20, 1, PEDESTRIAN]], np.float32)]
    # The Pedestrian is detected as a Car: a false positive of Car, a miss of Pedestrian.
    detections = [np.array([[*car_box, 0.9, CAR], [40, 0, 50, 20, 0.8, CAR]], np.float32)]
    results = evaluate_detections(detections, gt, KITTI_CLASSES)
    assert set(results) == set(KITTI_CLASSES)
    assert results["Car"].ap == pytest.approx(1.0)  # the TP ranks first
    assert (results["Car"].num_gt, results["Car"].num_detections) == (1, 2)
    assert results["Pedestrian"].ap == 0.0 and results["Pedestrian"].num_gt == 1
    assert math.isnan(results["Truck"].ap) and results["Truck"].num_gt == 0
    assert results["Truck"].to_json()["ap"] is None


# ------------------------------------------------------------------------------------------ end to end

WIDTH, HEIGHT, CELL_PX = 320, 96, 32  # P5 stride: the crop to multiples of 32 keeps the whole image


def grid_model() -> torch.nn.Module:
    """YOLOPoint-N predicting, on any image, a CELL_PX square Car box centred on each P5 cell."""
    torch.manual_seed(0)
    model = build_model("n", len(KITTI_CLASSES)).eval()
    detect = model.model.Detect
    p5 = 2
    anchor_px = detect.anchors[p5, 0] * detect.stride[p5]
    with torch.no_grad():
        for level in detect.m:
            level.weight.zero_()  # outputs = biases: the same box in every cell, whatever the image
            rows = level.bias.view(detect.num_anchors, detect.num_outputs)
            rows[:, 4] = -30.0  # no objects ...
            rows[:, 5:] = -10.0
        rows = detect.m[p5].bias.view(detect.num_anchors, detect.num_outputs)
        rows[0, :2] = 0.0  # sigmoid 0.5: the cell centre
        # (2 sigmoid(t))² anchor = CELL_PX
        rows[0, 2:4] = torch.logit(torch.sqrt(CELL_PX / anchor_px) / 2)
        rows[0, 4] = 10.0  # ... except P5's first anchor
        rows[0, 5 + CAR] = 10.0
    return model


def cell_labels() -> list[ObjectLabel]:
    cells = [(x, y) for y in range(0, HEIGHT, CELL_PX) for x in range(0, WIDTH, CELL_PX)]
    return [ObjectLabel(i, "Car", False, (x, y, x + CELL_PX, y + CELL_PX)) for i, (x, y) in enumerate(cells)]


@pytest.fixture(scope="module")
def labelled_sequence(tmp_path_factory):
    """3 synthetic frames whose labels are rewritten: frames 0 and 2 = every grid cell a Car (plus one short
    Car, don't-care at --min-height 25), frame 1 = no object; and the grid model's checkpoint."""
    root = tmp_path_factory.mktemp("detection_eval")
    assert kitti_synth([str(root), "--frames", "3", "--size", f"{WIDTH}x{HEIGHT}", "--scenario", "alongside"]) == 0
    seq_dir = root / "sequences" / "00"
    short_car = ObjectLabel(99, "Car", False, (3.0, 3.0, 13.0, 13.0))
    write_labels(seq_dir / "labels" / "000000.txt", [*cell_labels(), short_car])
    write_labels(seq_dir / "labels" / "000001.txt", [])
    write_labels(seq_dir / "labels" / "000002.txt", cell_labels())
    weights = root / "yolopoint_n_grid.pth.tar"
    save_checkpoint(weights, grid_model(), KITTI_CLASSES)
    return seq_dir, weights


def test_cli_scores_known_boxes_and_writes_json(labelled_sequence, tmp_path, capsys):
    seq_dir, weights = labelled_sequence
    cells = len(cell_labels())
    out = tmp_path / "ap.json"
    assert main([str(seq_dir), "--weights", str(weights), "--device", "cpu", "--json", str(out),
                 "--no-progress"]) == 0
    table = capsys.readouterr().out
    car_row = next(line for line in table.splitlines() if line.startswith("Car "))
    summary = json.loads(out.read_text())
    car = summary["classes"]["Car"]
    # All 90 boxes share one score, so they rank in frame order: 30 TP, 30 FP (frame 1), 30 TP:
    # precision 1 up to recall 1/2, then 2/3 up to recall 1 — the same curve as the duplicate case above.
    assert (car["num_gt"], car["num_detections"], car["true_positives"]) == (2 * cells, 3 * cells, 2 * cells)
    assert car["ap"] == pytest.approx((51 + 50 * 2 / 3) / 101)
    assert f"{car['ap']:.3f}" in car_row
    assert summary["classes"]["Pedestrian"]["ap"] is None and summary["mAP"] == pytest.approx(car["ap"])
    assert summary["frames"] == 3 and "mAP50" in table

    # Every 2nd frame = frames 0 and 2 only: each box has its label.
    assert main([str(seq_dir), "--weights", str(weights), "--device", "cpu", "--every", "2", "--json", str(out),
                 "--no-progress"]) == 0
    summary = json.loads(out.read_text())
    assert summary["frames"] == 2 and summary["classes"]["Car"]["ap"] == pytest.approx(1.0)


def test_cli_refuses_a_missing_or_unlabelled_sequence(labelled_sequence, tmp_path, capsys):
    seq_dir, weights = labelled_sequence
    assert main([str(tmp_path / "nowhere"), "--weights", str(weights)]) == 2
    assert "sequence folder not found" in capsys.readouterr().err
    unlabelled = tmp_path / "root"
    assert kitti_synth([str(unlabelled), "--frames", "1", "--size", "64x32"]) == 0
    for label_file in (unlabelled / "sequences" / "00" / "labels").iterdir():
        label_file.unlink()
    (unlabelled / "sequences" / "00" / "labels").rmdir()
    assert main([str(unlabelled / "sequences" / "00"), "--weights", str(weights)]) == 2
    assert "labels: folder missing" in capsys.readouterr().err
