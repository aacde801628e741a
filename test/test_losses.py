"""The training losses: zero or low for a perfect prediction, higher for a wrong one, gradients flow, and the
YOLOv5 target assignment picks the expected anchors and cells."""

import math

import numpy as np
import pytest
import torch

from yolopoint_ros.model import build_model
from yolopoint_ros.train.correspondence import homography_correspondence
from yolopoint_ros.train.losses import (
    DescriptorLossConfig,
    bbox_ciou,
    build_targets,
    cell_labels,
    class_balance_weights,
    descriptor_loss,
    detector_loss,
    object_loss,
)

HW = (64, 96)


def _semi_for(keypoint_map: torch.Tensor, confidence: float = 30.0) -> torch.Tensor:
    """Logits that put all the mass of each 8×8 cell on its labelled pixel (or on the dustbin)."""
    b, h, w = keypoint_map.shape
    cells = torch.nn.functional.pixel_unshuffle(keypoint_map[:, None], 8)  # B×64×h/8×w/8
    with_dustbin = torch.cat((cells, (cells.sum(1, keepdim=True) == 0).float()), 1)
    return with_dustbin * confidence


def _one_point_per_cell_map(seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    label = torch.zeros(2, *HW)
    for b in range(2):
        for cy in range(HW[0] // 8):
            for cx in range(HW[1] // 8):
                if rng.random() < 0.3:
                    label[b, cy * 8 + rng.integers(8), cx * 8 + rng.integers(8)] = 1
    return label


def test_detector_loss_is_zero_for_the_labels_and_higher_when_shifted():
    label = _one_point_per_cell_map()
    perfect = detector_loss(_semi_for(label), label)
    shifted = detector_loss(_semi_for(torch.roll(label, 3, dims=2)), label)
    uniform = detector_loss(torch.zeros(2, 65, HW[0] // 8, HW[1] // 8), label)
    assert perfect < 1e-6
    assert shifted > 0.1 and uniform > 0.01


def test_cell_labels_pick_a_labelled_pixel_or_the_dustbin_the_same_way_every_time():
    label = torch.zeros(1, 16, 16)
    label[0, 1, 2] = 1  # cell (0, 0): pixel 1·8 + 2 = 10
    label[0, 9, 9] = label[0, 14, 12] = 1  # cell (1, 1): two labelled pixels, 1·8 + 1 = 9 and 6·8 + 4 = 52
    cells = cell_labels(label)
    assert cells[0, 0, 0] == 10 and cells[0, 1, 1] in (9, 52)
    assert cells[0, 0, 1] == 64 and cells[0, 1, 0] == 64
    assert torch.equal(cell_labels(label), cells)


def test_mean_bce_would_be_content_with_no_keypoints_but_the_cell_loss_is_not():
    """Why L_det is a cell cross-entropy: with ~1 corner per 100 cells, predicting nothing costs little BCE."""
    label = torch.zeros(2, *HW)
    label[:, 20, 30] = 1
    nothing = _semi_for(torch.zeros_like(label))
    log_p = torch.nn.functional.pixel_shuffle(torch.log_softmax(nothing, 1)[:, :-1], 8).squeeze(1)
    bce = torch.nn.functional.binary_cross_entropy(log_p.exp(), label)
    assert bce < 0.01
    assert detector_loss(nothing, label) > 30 * 0.9 / (HW[0] * HW[1] / 64)  # one wrong cell of 96, logit gap 30
    assert detector_loss(_semi_for(label), label) < 1e-6


def test_detector_loss_ignores_invalid_pixels_and_passes_gradients():
    label = _one_point_per_cell_map()
    wrong = _semi_for(torch.roll(label, 3, dims=2)).requires_grad_(True)
    mask = torch.zeros_like(label)
    full = detector_loss(wrong, label)
    assert detector_loss(wrong, label, mask) == 0.0
    mask[:, :, : HW[1] // 2] = 1
    half = detector_loss(wrong, label, mask)
    assert half > 0.1
    full.backward()
    assert torch.isfinite(wrong.grad).all() and wrong.grad.abs().sum() > 0


def _one_hot_cells(h: int, w: int) -> torch.Tensor:
    """D×h×w with D = h·w: every cell its own unit vector, so far-apart samples are orthogonal."""
    return torch.eye(h * w).view(h * w, h, w)


def test_descriptor_loss_is_zero_for_consistent_descriptors_under_a_known_shift():
    h, w = HW[0] // 8, HW[1] // 8
    desc = _one_hot_cells(h, w)[None]
    # The warped image is the first one moved 8 px to the right: warped cell c shows first-image cell c − 1.
    H = np.array([[1.0, 0, 8], [0, 1, 0], [0, 0, 1]])
    warped_desc = torch.roll(desc, 1, dims=3)
    valid = np.ones(HW, np.uint8)
    valid[:, :16] = 0  # the column that came from outside the first image, plus the edge cell's blend
    valid[:, HW[1] - 4:] = 0  # past the last cell centre the warped map is clamped, the first one is not
    config = DescriptorLossConfig(num_matches=400, num_non_matches=400)
    g = torch.Generator().manual_seed(0)

    def loss(homography):
        correspondence, visible = homography_correspondence(homography, HW, valid)
        return descriptor_loss(desc, warped_desc, torch.from_numpy(correspondence)[None],
                               torch.from_numpy(visible)[None].float(), config, generator=g)

    corr, ncorr = loss(H)
    assert corr < 1e-5 and ncorr < 1e-5
    # The same descriptors read with the opposite warp direction do not match.
    wrong_corr, _ = loss(np.linalg.inv(H))
    assert wrong_corr > 0.5


def test_descriptor_loss_penalises_identical_descriptors_everywhere_and_passes_gradients():
    h, w = HW[0] // 8, HW[1] // 8
    constant = torch.zeros(1, 16, h, w)
    constant[:, 0] = 1
    # Nearly the same everywhere: exactly equal unit vectors are a stationary point of dᵀd' (zero gradient).
    constant[:, 1:] = 1e-3 * torch.randn(1, 15, h, w, generator=torch.Generator().manual_seed(1))
    constant.requires_grad_(True)
    identity, visible = homography_correspondence(np.eye(3), HW, np.ones(HW, np.uint8))
    corr, ncorr = descriptor_loss(constant, constant, torch.from_numpy(identity)[None],
                                  torch.from_numpy(visible)[None].float(), generator=torch.Generator().manual_seed(0))
    assert corr < 1e-5
    assert ncorr.item() == pytest.approx(1.0 - 0.2, abs=1e-4)  # dᵀd' ≈ 1 for every non-match, margin m_n = 0.2
    (corr + ncorr).backward()
    assert torch.isfinite(constant.grad).all() and constant.grad.abs().sum() > 0


def test_ciou_is_one_for_equal_boxes_and_negative_for_distant_ones():
    box = torch.tensor([[10.0, 10, 4, 6]])
    assert bbox_ciou(box, box).item() == pytest.approx(1.0, abs=1e-5)
    assert bbox_ciou(box, torch.tensor([[30.0, 30, 4, 6]])).item() < 0


@pytest.fixture(scope="module")
def detect():
    return build_model("n", 3).model.Detect


def test_target_assignment_of_one_known_box(detect):
    # A 30×60 px box centred at (100, 60) in a 128×256 image, class 2.
    targets = torch.tensor([[0.0, 2, 100, 60, 30, 60]])
    grids = [(128 // s, 256 // s) for s in (8, 16, 32)]
    levels = build_targets(targets, detect.anchors, detect.stride, grids)
    # Anchors in px: P3 (10,13) (16,30) (33,23); P4 (30,61) (62,45) (59,119); P5 (116,90) (156,198) (373,326).
    # Kept where max(w/aw, aw/w, h/ah, ah/h) < 4: P3 anchors 1, 2; P4 all three; P5 anchor 0.
    assert [sorted(set(t.anchor.tolist())) for t in levels] == [[1, 2], [0, 1, 2], [0]]
    # P4 (stride 16): centre (6.25, 3.75) -> own cell (gi 6, gj 3), left neighbour (x frac < .5), lower neighbour.
    p4 = levels[1]
    cells = {(int(a), int(j), int(i)) for a, j, i in zip(p4.anchor, p4.gj, p4.gi, strict=True)}
    assert cells == {(a, j, i) for a in range(3) for j, i in ((3, 6), (3, 5), (4, 6))}
    assert set(p4.class_id.tolist()) == {2} and set(p4.image.tolist()) == {0}
    # Box offsets are relative to the assigned cell, in grid units.
    for j, i, box in zip(p4.gj, p4.gi, p4.box, strict=True):
        assert box.tolist() == pytest.approx([6.25 - i.item(), 3.75 - j.item(), 30 / 16, 60 / 16])


def _perfect_raw_maps(detect, targets, image_hw, num_classes):
    """Raw Detect maps whose decoded boxes equal the assigned targets, objectness and class certain."""
    grids = [(image_hw[0] // int(s), image_hw[1] // int(s)) for s in detect.stride]
    maps = [torch.full((1, 3, ny, nx, 5 + num_classes), -30.0) for ny, nx in grids]
    for raw, t in zip(maps, build_targets(targets, detect.anchors, detect.stride, grids), strict=True):
        for k in range(len(t.image)):
            xy = (t.box[k, :2] + 0.5) / 2
            wh = torch.sqrt(t.box[k, 2:] / t.anchor_wh[k]) / 2
            cell = raw[t.image[k], t.anchor[k], t.gj[k], t.gi[k]]
            cell[:2] = torch.logit(xy)
            cell[2:4] = torch.logit(wh)
            cell[4] = 30.0
            cell[5 + t.class_id[k]] = 30.0
    return maps


def test_object_loss_is_low_for_a_perfect_prediction_and_higher_for_a_blank_one(detect):
    image_hw = (128, 256)
    targets = torch.tensor([[0.0, 2, 100, 60, 30, 60], [0.0, 0, 200, 90, 12, 20]])
    perfect = [m.requires_grad_(True) for m in _perfect_raw_maps(detect, targets, image_hw, 3)]
    low, parts = object_loss(perfect, targets, detect.anchors, detect.stride, image_hw)
    blank = [torch.zeros_like(m) for m in perfect]
    high, _ = object_loss(blank, targets, detect.anchors, detect.stride, image_hw)
    assert low < 1e-4 and high > 100 * max(low.item(), 1e-6)
    assert parts["box"] < 1e-4
    low.backward()
    assert all(torch.isfinite(m.grad).all() for m in perfect)


def test_object_loss_without_targets_only_pushes_objectness_down(detect):
    image_hw = (64, 96)
    raw = [torch.zeros(2, 3, 64 // s, 96 // s, 8, requires_grad=True) for s in (8, 16, 32)]
    total, parts = object_loss(raw, torch.zeros(0, 6), detect.anchors, detect.stride, image_hw)
    assert parts["box"] == 0 and parts["cls"] == 0
    assert total.item() == pytest.approx(parts["obj"].item()) and total > 0
    total.backward()
    assert (raw[0].grad[..., 4] > 0).all() and (raw[0].grad[..., :4] == 0).all()
    assert math.isfinite(total.item())


def test_class_balance_weights_lift_rare_classes_and_keep_the_mean_over_boxes():
    counts = [900, 100, 0]
    weights = class_balance_weights(counts, 0.5)
    assert weights[1] / weights[0] == pytest.approx(3.0)  # sqrt(900 / 100)
    assert (weights[:2] * torch.tensor([900.0, 100.0])).sum() / 1000 == pytest.approx(1.0)
    assert weights[2] == 1.0  # a class without boxes has no cell to weight
    assert class_balance_weights(counts, 1.0)[1] / class_balance_weights(counts, 1.0)[0] == pytest.approx(9.0)
    assert torch.equal(class_balance_weights(counts, 0.0), torch.ones(3))


def test_class_weights_scale_each_cells_classification_gradient_by_its_targets_class(detect):
    # Two boxes of the same size far apart (the same cells per anchor): class 0 frequent, class 1 rare.
    image_hw = (128, 256)
    targets = torch.tensor([[0.0, 0, 60, 60, 30, 60], [0.0, 1, 188, 60, 30, 60]])
    grids = [(128 // s, 256 // s) for s in (8, 16, 32)]
    levels = build_targets(targets, detect.anchors, detect.stride, grids)

    def class_gradient(weights):
        raw = [torch.zeros(1, 3, ny, nx, 8, requires_grad=True) for ny, nx in grids]
        total, parts = object_loss(raw, targets, detect.anchors, detect.stride, image_hw, class_weights=weights)
        parts["cls"].backward()
        per_class = torch.zeros(2)
        for m, t in zip(raw, levels, strict=True):
            per_class.index_add_(0, t.class_id, m.grad[t.image, t.anchor, t.gj, t.gi, 5:].abs().sum(1))
        return per_class, parts

    plain, plain_parts = class_gradient(None)
    assert plain[1] / plain[0] == pytest.approx(1.0)  # unweighted: both boxes pull alike
    weights = class_balance_weights([900, 100, 0], 0.5)
    balanced, balanced_parts = class_gradient(weights)
    assert balanced[1] / balanced[0] == pytest.approx(3.0, rel=1e-4)  # the rare class's cells pull 3x harder
    mean_weight = (weights[0] + weights[1]).item() / 2  # the same cells per box: the mean of the two weights
    assert balanced_parts["cls"].item() == pytest.approx(plain_parts["cls"].item() * mean_weight)
    assert balanced_parts["box"] == plain_parts["box"] and balanced_parts["obj"] == plain_parts["obj"]
