"""The YOLOPoint training losses: detector cell cross-entropy, sparse descriptor hinge (DeepFEPE), YOLOv5 objects."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from yolopoint_ros.classes import IGNORED_REGION
from yolopoint_ros.features.postprocess import CELL, sample_descriptors

# --------------------------------------------------------------------------------------------- detector


def cell_labels(keypoint_map: torch.Tensor) -> torch.Tensor:
    """B×H×W {0,1} keypoint map -> B×H/8×W/8 class per 8×8 cell: the labelled pixel 0..63, or 64 (dustbin) if none.

    A cell holding several labelled pixels takes one of them by a fixed pseudo-random priority per pixel (SuperPoint
    uses label noise): no spatial bias, and no draw from the global RNG, so a resumed run repeats exactly.
    """
    cells = F.pixel_unshuffle(keypoint_map[:, None].float(), CELL)  # B×64×h×w
    priority = torch.rand(cells.shape[1:], generator=torch.Generator().manual_seed(0)).to(cells)
    ranked = cells * (1.0 + priority)
    with_dustbin = torch.cat((ranked, torch.full_like(ranked[:, :1], 0.5)), dim=1)
    return with_dustbin.argmax(dim=1)


def valid_cells(valid_mask: torch.Tensor) -> torch.Tensor:
    """B×H×W {0,1} pixel mask -> B×H/8×W/8: 1 where all 64 pixels of the cell are valid."""
    return -F.max_pool2d(-valid_mask[:, None].float(), CELL).squeeze(1)


def detector_loss(semi: torch.Tensor, keypoint_map: torch.Tensor, valid_mask: torch.Tensor | None = None,
                  num_valid_cells: torch.Tensor | None = None) -> torch.Tensor:
    """SuperPoint's detector loss: mean 65-way cross-entropy of the B×65×h×w logits against each cell's label.

    Cells with a pixel where `valid_mask` is 0 (outside a warped image) do not count. The paper writes L_det as
    a BCE over the H×W heatmap; a mean BCE is dominated by the ~0.01 % positive pixels and trains a detector
    that predicts nothing (measured on synthetic shapes: heatmap 5e-4 at the corners after 700 steps), while the
    per-cell cross-entropy weighs every cell alike. `num_valid_cells`: the count the sum is divided by (default
    this batch's valid cells); a step split over processes or micro-batches passes the count of the whole step.
    """
    ce = F.cross_entropy(semi.float(), cell_labels(keypoint_map), reduction="none")  # B×h×w
    if valid_mask is None:
        return ce.mean()
    cell_valid = valid_cells(valid_mask)
    count = cell_valid.sum() if num_valid_cells is None else num_valid_cells
    return (ce * cell_valid).sum() / count.clamp(min=1.0)


# ------------------------------------------------------------------------------------------- descriptor


@dataclass(frozen=True)
class DescriptorLossConfig:
    """Sparse hinge loss settings. m_p and m_n are SuperPoint's margins (1 and 0.2) on dot products of unit vectors.

    A pair is non-matching when its points lie at least `min_distance_px` apart (Chebyshev) in the warped image.
    """

    num_matches: int = 256
    num_non_matches: int = 256
    positive_margin: float = 1.0
    negative_margin: float = 0.2
    min_distance_px: float = 16.0


DEFAULT_DESCRIPTOR_LOSS = DescriptorLossConfig()


def descriptor_loss(desc: torch.Tensor, warped_desc: torch.Tensor, correspondence: torch.Tensor,
                    correspondence_valid: torch.Tensor, config: DescriptorLossConfig = DEFAULT_DESCRIPTOR_LOSS,
                    generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(L_corr, L_ncorr) over a batch of dense maps B×D×h×w of two images related by a correspondence map.

    correspondence: B×H×W×2, the (u, v) in the second image of each first-image pixel; correspondence_valid:
    B×H×W, 1 where that pixel is seen in the second image (train/correspondence.py makes both, for homography,
    stereo and temporal pairs). L_corr = mean max(0, m_p − dᵀd') over pixels drawn uniformly among the valid
    ones; L_ncorr = mean max(0, dᵀd'_other − m_n) over random pairs of those points lying far apart.
    """
    batch, _, h, w = desc.shape
    height, width = h * CELL, w * CELL
    corr, ncorr = [], []
    for b in range(batch):
        index = torch.randint(height * width, (config.num_matches,), device=desc.device, generator=generator)
        index = index[correspondence_valid[b].reshape(-1)[index] > 0]
        if len(index) < 2:
            continue
        points = torch.stack((index % width, index // width), dim=1).to(desc.dtype)
        warped = correspondence[b].reshape(-1, 2)[index].to(desc.dtype)
        d = sample_descriptors(points, desc[b])
        d_warped = sample_descriptors(warped, warped_desc[b])
        corr.append(F.relu(config.positive_margin - (d * d_warped).sum(1)))
        i = torch.randint(len(points), (config.num_non_matches,), device=desc.device, generator=generator)
        j = torch.randint(len(points), (config.num_non_matches,), device=desc.device, generator=generator)
        far = (warped[i] - warped[j]).abs().amax(dim=1) >= config.min_distance_px
        ncorr.append(F.relu((d[i[far]] * d_warped[j[far]]).sum(1) - config.negative_margin))
    zero = desc.sum() * 0.0  # keeps the graph when a batch has no usable point
    l_corr = torch.cat(corr).mean() if corr and sum(len(c) for c in corr) else zero
    l_ncorr = torch.cat(ncorr).mean() if ncorr and sum(len(c) for c in ncorr) else zero
    return l_corr, l_ncorr


# ----------------------------------------------------------------------------------------------- objects

ANCHOR_RATIO_LIMIT = 4.0  # YOLOv5 anchor_t: a target matches anchors whose w and h ratios are all below it
OBJECTNESS_BALANCE = (4.0, 1.0, 0.4)  # per level P3, P4, P5
NEIGHBOUR_OFFSETS = ((0, 0), (1, 0), (0, 1), (-1, 0), (0, -1))  # centre, left, up, right, down (subtracted × 0.5)


@dataclass(frozen=True)
class LevelTargets:
    """The prediction cells assigned to targets at one level; box = (x − gi, y − gj, w, h) in grid units."""

    image: torch.Tensor
    anchor: torch.Tensor
    gj: torch.Tensor
    gi: torch.Tensor
    box: torch.Tensor
    anchor_wh: torch.Tensor
    class_id: torch.Tensor


def build_targets(targets: torch.Tensor, anchors: torch.Tensor, strides: torch.Tensor,
                  grid_shapes: list[tuple[int, int]]) -> list[LevelTargets]:
    """YOLOv5 assignment. targets: T×6 (image, class_id, cx, cy, w, h) in pixels; anchors L×A×2 in grid units.

    A target goes to every anchor whose width and height ratios stay below ANCHOR_RATIO_LIMIT, in its own cell
    and in the two neighbouring cells nearest its centre (so up to three cells per anchor).
    """
    num_anchors = anchors.shape[1]
    offsets = targets.new_tensor(NEIGHBOUR_OFFSETS) * 0.5
    levels = []
    for level, (ny, nx) in enumerate(grid_shapes):
        scaled = targets.clone()
        scaled[:, 2:6] /= strides[level]
        anchor_index = torch.arange(num_anchors, device=targets.device).repeat_interleave(len(targets))
        t = scaled.repeat(num_anchors, 1)
        ratio = t[:, 4:6] / anchors[level][anchor_index]
        match = torch.max(ratio, 1 / ratio).amax(dim=1) < ANCHOR_RATIO_LIMIT
        t, anchor_index = t[match], anchor_index[match]
        gxy = t[:, 2:4]
        gxy_inverse = gxy.new_tensor([nx, ny]) - gxy
        left, up = ((gxy % 1 < 0.5) & (gxy > 1)).T
        right, down = ((gxy_inverse % 1 < 0.5) & (gxy_inverse > 1)).T
        chosen = torch.stack((torch.ones_like(left), left, up, right, down))  # 5×T'
        t = t.repeat(5, 1, 1)[chosen]
        anchor_index = anchor_index.repeat(5, 1)[chosen]
        cell_offsets = (torch.zeros_like(gxy)[None] + offsets[:, None])[chosen]
        gxy = t[:, 2:4]
        gij = (gxy - cell_offsets).long()
        gi, gj = gij[:, 0].clamp(0, nx - 1), gij[:, 1].clamp(0, ny - 1)
        levels.append(LevelTargets(t[:, 0].long(), anchor_index, gj, gi,
                                   torch.cat((gxy - torch.stack((gi, gj), 1), t[:, 4:6]), 1),
                                   anchors[level][anchor_index], t[:, 1].long()))
    return levels


def bbox_ciou(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Complete IoU of matching rows of two N×4 (cx, cy, w, h) box tables."""
    a_min, a_max = a[:, :2] - a[:, 2:] / 2, a[:, :2] + a[:, 2:] / 2
    b_min, b_max = b[:, :2] - b[:, 2:] / 2, b[:, :2] + b[:, 2:] / 2
    intersection = (torch.minimum(a_max, b_max) - torch.maximum(a_min, b_min)).clamp(min=0).prod(1)
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - intersection + eps
    iou = intersection / union
    enclosing = torch.maximum(a_max, b_max) - torch.minimum(a_min, b_min)
    diagonal_sq = (enclosing ** 2).sum(1) + eps
    centre_sq = ((a[:, :2] - b[:, :2]) ** 2).sum(1)
    v = (4 / math.pi ** 2) * (torch.atan(b[:, 2] / (b[:, 3] + eps)) - torch.atan(a[:, 2] / (a[:, 3] + eps))) ** 2
    with torch.no_grad():
        alpha = v / (v - iou + (1 + eps))
    return iou - (centre_sq / diagonal_sq + v * alpha)


def outside_regions(regions: torch.Tensor, shape: torch.Size, stride: float) -> torch.Tensor:
    """B×A×ny×nx float weights: 0 for the cells whose centre lies in one of the regions of their image (R×6 rows
    image, class, cx, cy, w, h pixels), 1 elsewhere."""
    batch, num_anchors, ny, nx = shape
    centre_x = (torch.arange(nx, device=regions.device) + 0.5) * stride
    centre_y = (torch.arange(ny, device=regions.device) + 0.5) * stride
    x0, x1 = (regions[:, 2] - regions[:, 4] / 2)[:, None], (regions[:, 2] + regions[:, 4] / 2)[:, None]
    y0, y1 = (regions[:, 3] - regions[:, 5] / 2)[:, None], (regions[:, 3] + regions[:, 5] / 2)[:, None]
    inside = (((centre_y >= y0) & (centre_y <= y1))[:, :, None] & ((centre_x >= x0) & (centre_x <= x1))[:, None, :])
    covered = torch.zeros(batch, ny, nx, device=regions.device).index_add_(0, regions[:, 0].long(), inside.float())
    return (covered == 0).float()[:, None].expand(batch, num_anchors, ny, nx).clone()


@dataclass(frozen=True)
class ObjectLossGains:
    """YOLOv5's hyp.scratch gains for 3 levels; cls scales with nc/80 and obj with the image area / 640²."""

    box: float = 0.05
    obj: float = 1.0
    cls: float = 0.5


DEFAULT_OBJECT_GAINS = ObjectLossGains()


def class_balance_weights(counts: Sequence[int], power: float) -> torch.Tensor:
    """Per-class weights of the classification loss from the training set's boxes per class: (1 / count)^power,
    scaled so that the boxes' mean weight is 1 (the loss keeps its size; power 0: all 1, 0.5: square-root
    inverse frequency, 1: inverse frequency). A class without boxes gets 1 (it has no cell to weight)."""
    n = torch.as_tensor(counts, dtype=torch.float64)
    present = n > 0
    weights = torch.ones_like(n)
    weights[present] = n[present] ** -power
    weights[present] *= n[present].sum() / (n[present] * weights[present]).sum()
    return weights.float()


def object_loss(raw_maps: list[torch.Tensor], targets: torch.Tensor, anchors: torch.Tensor, strides: torch.Tensor,
                image_hw: tuple[int, int], gains: ObjectLossGains = DEFAULT_OBJECT_GAINS,
                class_weights: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The YOLOv5 loss of raw Detect maps (L × B×A×ny×nx×(5+nc)) against T×6 pixel targets (see build_targets).

    CIoU box loss, BCE objectness against the detached IoU of each assigned cell (balance 4/1/0.4), BCE
    classes (one-hot, only when nc > 1; with class_weights (nc, see class_balance_weights) each assigned cell's
    BCE row is weighted by its target's class). Unlike YOLOv5 the sum is not multiplied by the batch size: the
    other YOLOPoint losses are means too. Targets of class IGNORED_REGION (KITTI DontCare, COCO crowd) are no
    objects, and the cells whose centres they cover are not background either: they are left out of the
    objectness loss unless a real target is assigned to them. Returns (total, {'box', 'obj', 'cls'}).
    """
    num_classes = raw_maps[0].shape[-1] - 5
    ignored = targets[:, 1] == IGNORED_REGION
    regions, targets = targets[ignored], targets[~ignored]
    assigned = build_targets(targets, anchors, strides, [tuple(m.shape[2:4]) for m in raw_maps])
    zero = raw_maps[0].sum() * 0.0
    l_box, l_obj, l_cls = zero, zero, zero
    for level, (prediction, t) in enumerate(zip(raw_maps, assigned, strict=True)):
        prediction = prediction.float()
        objectness_target = torch.zeros_like(prediction[..., 4])
        weight = outside_regions(regions, prediction.shape[:4], float(strides[level])) if len(regions) else None
        if len(t.image):
            cell = prediction[t.image, t.anchor, t.gj, t.gi]
            xy = cell[:, :2].sigmoid() * 2 - 0.5
            wh = (cell[:, 2:4].sigmoid() * 2) ** 2 * t.anchor_wh
            iou = bbox_ciou(torch.cat((xy, wh), 1), t.box)
            l_box = l_box + (1.0 - iou).mean()
            objectness_target[t.image, t.anchor, t.gj, t.gi] = iou.detach().clamp(min=0).to(objectness_target)
            if weight is not None:
                weight[t.image, t.anchor, t.gj, t.gi] = 1.0
            if num_classes > 1:
                class_target = torch.zeros_like(cell[:, 5:])
                class_target[torch.arange(len(t.class_id)), t.class_id] = 1.0
                row_weight = None if class_weights is None else class_weights.to(cell)[t.class_id, None]
                l_cls = l_cls + F.binary_cross_entropy_with_logits(cell[:, 5:], class_target, row_weight)
        l_obj = l_obj + OBJECTNESS_BALANCE[level] * F.binary_cross_entropy_with_logits(prediction[..., 4],
                                                                                      objectness_target, weight)
    area_gain = image_hw[0] * image_hw[1] / 640.0 ** 2
    parts = {"box": l_box * gains.box, "obj": l_obj * gains.obj * area_gain,
             "cls": l_cls * gains.cls * num_classes / 80}
    return parts["box"] + parts["obj"] + parts["cls"], parts
