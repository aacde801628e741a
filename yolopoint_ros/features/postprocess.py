"""YOLOPoint outputs -> keypoints, descriptors and boxes: small torch functions that stay on the model's device.

Keypoints follow the SuperPoint protocol (softmax, depth-to-space, greedy NMS, threshold, border, top-k), optionally
moved to sub-pixel positions (`refine_keypoints`);
boxes follow YOLOv5's non_max_suppression, written without torchvision.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F

CELL = 8  # pixels per side of a heatmap cell and stride of the dense descriptor map


def keypoint_heatmap(semi: torch.Tensor) -> torch.Tensor:
    """B×65×h×w logits -> B×(8h)×(8w) keypoint probabilities (softmax, dustbin dropped, depth-to-space)."""
    probabilities = semi.float().softmax(dim=1)[:, :-1]
    batch, _, h, w = probabilities.shape
    # Depth-to-space (pixel_shuffle's order: channel 8·dy + dx is pixel (8y + dy, 8x + dx)) as one reshaping
    # copy: about twice as fast as F.pixel_shuffle on this CPU (bench/README.md), the same numbers.
    return probabilities.reshape(batch, CELL, CELL, h, w).permute(0, 3, 1, 4, 2).reshape(batch, h * CELL, w * CELL)


def square_max(x: torch.Tensor, radius: int) -> torch.Tensor:
    """B×H×W float or bool -> the maximum over each (2r+1)×(2r+1) square around a pixel (cut at the border)."""
    if x.device.type == "cpu":
        # OpenCV's dilation (separable, SIMD) is ~30× faster than max_pool2d on a 2-core CPU (bench/README.md).
        kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
        planes = x.contiguous().numpy()
        if x.dtype == torch.bool:
            planes = planes.view(np.uint8)
        dilated = np.empty_like(planes)
        for plane, out in zip(planes, dilated, strict=True):
            cv2.dilate(plane, kernel, dst=out)
        dilated = torch.from_numpy(dilated)
        return dilated.view(torch.bool) if x.dtype == torch.bool else dilated
    k = 2 * radius + 1  # a square max is a row max of column maxes: 2k, not k², work
    planes = x.unsqueeze(1).float() if x.dtype == torch.bool else x.unsqueeze(1)
    rows = F.max_pool2d(planes, kernel_size=(1, k), stride=1, padding=(0, radius))
    squares = F.max_pool2d(rows, kernel_size=(k, 1), stride=1, padding=(radius, 0)).squeeze(1)
    return squares > 0 if x.dtype == torch.bool else squares


def extract_keypoints(heatmap: torch.Tensor, nms_radius: int, detection_threshold: float, remove_borders: int,
                      max_keypoints: int = -1, valid_hw: tuple[int, int] | None = None,
                      ) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """B×H×W heatmap (probabilities) -> per image (N×2 float (u, v) input pixels, N scores), best score first.

    Greedy NMS in (2r+1)×(2r+1) squares among the points at or above the threshold (those below could never
    suppress a stronger point, so this equals threshold-after-NMS), then the border and top-k. Past one square
    maximum of the map, only the candidates are worked on (`greedy_nms`). `valid_hw` limits points to the
    top-left region holding image pixels (pad mode): the border is measured from it. Scores of 0 never count.
    """
    height, width = valid_hw or heatmap.shape[-2:]
    heatmap = heatmap[:, :height, :width].contiguous()  # the padding never holds nor suppresses a point
    index = _flat_nonzero(heatmap >= detection_threshold if detection_threshold > 0 else heatmap > 0)  # increasing
    image, ys, xs = index // (height * width), index // width % height, index % width
    scores = heatmap.view(-1)[index]
    b = remove_borders
    keep = (ys >= b) & (ys < height - b) & (xs >= b) & (xs < width - b)
    if nms_radius > 0:
        keep &= greedy_nms(heatmap, index, scores, nms_radius)
    results = []
    for i in range(heatmap.shape[0]):
        chosen = keep & (image == i)
        point_scores = scores[chosen]
        k = len(point_scores) if max_keypoints < 0 else min(max_keypoints, len(point_scores))
        point_scores, order = torch.topk(point_scores, k)  # sorted, best first
        keypoints_px = torch.stack((xs[chosen][order], ys[chosen][order]), dim=1).float()
        results.append((keypoints_px, point_scores))
    return results


def _flat_nonzero(mask: torch.Tensor) -> torch.Tensor:
    """The flat indices of a bool tensor's True elements, increasing. On the CPU numpy's flatnonzero: about three
    times faster than torch.nonzero for a KITTI pair's heatmaps (bench/README.md)."""
    if mask.device.type == "cpu":
        return torch.from_numpy(np.flatnonzero(mask.numpy()))
    return torch.nonzero(mask.view(-1)).squeeze(1)


def refine_keypoints(heatmap: torch.Tensor, keypoints_px: torch.Tensor) -> torch.Tensor:
    """N×2 integer (u, v) peaks of an H×W probability heatmap -> N×2 sub-pixel positions within half a pixel.

    Per axis, the vertex of the parabola through the log probabilities of the peak and its two neighbours: exact
    for a Gaussian peak. Only the kept points are worked on; a point on the map's edge keeps its position across it.
    """
    if len(keypoints_px) == 0:
        return keypoints_px
    height, width = heatmap.shape
    u, v = keypoints_px[:, 0].long(), keypoints_px[:, 1].long()
    steps = torch.tensor([-1, 0, 1], device=heatmap.device)
    log_u = heatmap[v[:, None], (u[:, None] + steps).clamp(0, width - 1)].double().clamp(min=1e-12).log()
    log_v = heatmap[(v[:, None] + steps).clamp(0, height - 1), u[:, None]].double().clamp(min=1e-12).log()
    before = torch.stack((log_u[:, 0], log_v[:, 0]), dim=1)
    at = torch.stack((log_u[:, 1], log_v[:, 1]), dim=1)
    after = torch.stack((log_u[:, 2], log_v[:, 2]), dim=1)
    curvature = before - 2.0 * at + after  # < 0 at a strict maximum
    inside = torch.stack(((u > 0) & (u < width - 1), (v > 0) & (v < height - 1)), dim=1)
    offsets = torch.where((curvature < 0) & inside, 0.5 * (before - after) / curvature.clamp(max=-1e-12), 0.0)
    return keypoints_px + offsets.clamp(-0.5, 0.5).to(keypoints_px.dtype)


def greedy_nms(heatmap: torch.Tensor, index: torch.Tensor, scores: torch.Tensor, radius: int) -> torch.Tensor:
    """Which candidates greedy NMS keeps (take the best, suppress its (2r+1)² square, repeat): `index` holds
    their flat indices into the contiguous B×H×W map in increasing order, `scores` their values (> 0); every
    pixel scoring above a candidate must be a candidate too (a threshold does that). A bool per candidate.

    The first round is dense: the square maxima of the map are kept and suppress their squares. That settles
    all but a few hundred of the ~10 000 candidates of a trained network's heatmap at threshold 0.005; the
    others (`_settle`) repeat the round among themselves until nothing changes. Every round only adds points
    greedy NMS keeps, and at the fixed point every point is kept or within reach of a kept one, so the result
    is greedy NMS's when scores are distinct (equal neighbouring maxima are both kept).
    """
    keep = scores == square_max(heatmap, radius).view(-1)[index]
    kept = torch.zeros(heatmap.numel(), dtype=torch.bool, device=heatmap.device)
    kept[index[keep]] = True
    unresolved = ~square_max(kept.view(heatmap.shape), radius).view(-1)[index]
    count = int(unresolved.sum())
    if count > heatmap.numel() // 64:  # a dense map (e.g. threshold 0): the rounds are cheaper on the map
        return _settle_on_map(heatmap, index, scores, kept.view(heatmap.shape), radius)
    if count:
        keep[unresolved] = _settle(index[unresolved], scores[unresolved], heatmap.shape, radius)
    return keep


def _settle_on_map(heatmap: torch.Tensor, index: torch.Tensor, scores: torch.Tensor, keep: torch.Tensor,
                   radius: int) -> torch.Tensor:
    """The rounds after the first on the whole map (what `_settle` does on the list), for dense candidates."""
    candidates = torch.zeros(heatmap.numel(), dtype=heatmap.dtype, device=heatmap.device)
    candidates[index] = scores
    candidates = candidates.view(heatmap.shape)
    while True:
        suppressed = square_max(keep, radius)
        free = candidates.masked_fill(suppressed, float("-inf"))
        new_keep = keep | ((free == square_max(free, radius)) & ~suppressed & (candidates > 0))
        if torch.equal(new_keep, keep):
            return keep.view(-1)[index]
        keep = new_keep


def _settle(index: torch.Tensor, values: torch.Tensor, shape: torch.Size, radius: int) -> torch.Tensor:
    """Greedy NMS among points that no kept point suppresses: only the unresolved points of their squares
    matter to them (the rest is suppressed or below the threshold), so the rounds run on this list alone."""
    height, width = shape[-2:]
    padded_w = width + 2 * radius  # a key per pixel of the map padded by the radius: no square wraps a row
    row = index // width
    key = (row + (row // height) * 2 * radius + radius) * padded_w + index % width + radius  # increasing
    # Each row of a point's square is one run of keys, [centre - r, centre + r]: pairs (point, a point in its square).
    centres = (key[:, None] + torch.arange(-radius, radius + 1, device=index.device) * padded_w).reshape(-1)
    low = torch.searchsorted(key, centres - radius)
    counts = torch.searchsorted(key, centres + radius, right=True) - low
    count = len(values)
    point = torch.arange(count, device=index.device).repeat_interleave(counts.view(count, -1).sum(dim=1))
    starts = torch.cumsum(counts, 0) - counts
    other = (low - starts).repeat_interleave(counts) + torch.arange(len(point), device=index.device)
    keep = torch.zeros(count, dtype=torch.bool, device=index.device)
    while True:
        suppressed = torch.zeros(count, dtype=torch.bool, device=index.device).index_put_((point,), keep[other],
                                                                                          accumulate=True)
        free = values.masked_fill(suppressed, float("-inf"))
        square = free.scatter_reduce(0, point, free[other], "amax", include_self=True)
        new_keep = keep | (~suppressed & (free == square))
        if torch.equal(new_keep, keep):
            return keep
        keep = new_keep


def sample_descriptors(keypoints_px: torch.Tensor, dense: torch.Tensor, cell: int = CELL) -> torch.Tensor:
    """N×2 (u, v) input pixels, D×h×w dense map -> N×D unit descriptors, bilinear between cell centres.

    Descriptor cell (i, j) sits at the centre of its 8×8 patch, pixel (8j + 3.5, 8i + 3.5): the
    normalised grid coordinate is (2u + 1) / (8w) - 1 with align_corners=False, i.e. cell coordinate
    (u - 3.5) / 8 exactly. SuperPoint/LightGlue's (u - s/2 + 0.5) / (w·s - s/2 - 0.5) with
    align_corners=True agrees at the first cell and drifts to 0.44 cell at the last one; the official
    demo's u / (W/2) - 1 is off by up to half a cell. Points outside the outer centres take the edge value.
    """
    depth, h, w = dense.shape
    size = keypoints_px.new_tensor([w * cell, h * cell])
    grid = (2 * keypoints_px + 1) / size - 1
    sampled = F.grid_sample(dense[None].float(), grid.view(1, 1, -1, 2), mode="bilinear",
                            padding_mode="border", align_corners=False)
    return F.normalize(sampled.view(depth, -1).t(), p=2, dim=1)


def xywh_to_xyxy(boxes: torch.Tensor) -> torch.Tensor:
    """N×4 (x_center, y_center, w, h) -> N×4 (x_min, y_min, x_max, y_max)."""
    centre, half = boxes[:, :2], boxes[:, 2:4] / 2
    return torch.cat((centre - half, centre + half), dim=1)


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """N×4 and M×4 xyxy boxes -> N×M intersection over union."""
    top_left = torch.maximum(a[:, None, :2], b[None, :, :2])
    bottom_right = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    intersection = (bottom_right - top_left).clamp(min=0).prod(dim=2)
    area_a = (a[:, 2:] - a[:, :2]).prod(dim=1)
    area_b = (b[:, 2:] - b[:, :2]).prod(dim=1)
    return intersection / (area_a[:, None] + area_b[None, :] - intersection).clamp(min=1e-9)


def greedy_box_nms(boxes: torch.Tensor, iou_threshold: float, groups: torch.Tensor | None = None) -> torch.Tensor:
    """Indices kept by greedy NMS over N×4 xyxy boxes already sorted best first (torchvision.ops.nms semantics).

    A box is dropped when a kept, better box of the same group overlaps it by IoU > threshold. Solved as a
    fixed point on the GPU (Cluster-NMS): box j's fate depends only on better boxes, so each round settles
    at least one more box and the fixed point is the greedy answer.
    """
    overlaps = (box_iou(boxes, boxes) > iou_threshold).triu(diagonal=1)
    if groups is not None:
        overlaps &= groups[:, None] == groups[None, :]
    keep = torch.ones(len(boxes), dtype=torch.bool, device=boxes.device)
    while True:
        new_keep = ~(overlaps & keep[:, None]).any(dim=0)
        if torch.equal(new_keep, keep):
            return torch.nonzero(keep).squeeze(1)
        keep = new_keep


def box_nms(predictions: torch.Tensor, conf_threshold: float, iou_threshold: float, agnostic: bool = True,
            max_det: int = 1000, max_candidates: int = 4096, classes: torch.Tensor | None = None,
            ) -> list[torch.Tensor]:
    """Decoded B×N×(5+nc) YOLO predictions -> per image M×6 (x_min, y_min, x_max, y_max, score, class_id).

    YOLOv5's non_max_suppression with one label per box: objectness > conf, score = objectness × best class
    score > conf, best first, then greedy NMS per class (or across classes when agnostic), at most max_det.
    At most `max_candidates` best boxes enter NMS (its IoU matrix is quadratic). `classes` (indices into the
    nc class scores) limits the labels to those: class_id is then a position in `classes`. Only the boxes above
    the objectness threshold are read past their objectness.
    """
    results = []
    for image_predictions in predictions:
        candidates = image_predictions[image_predictions[:, 4] > conf_threshold].float()
        class_scores = candidates[:, 5:] if classes is None else candidates[:, 5:].index_select(1, classes)
        score, class_id = (class_scores * candidates[:, 4:5]).max(dim=1)
        confident = score > conf_threshold
        score, class_id, boxes = score[confident], class_id[confident], xywh_to_xyxy(candidates[confident, :4])
        order = score.argsort(descending=True)[:max_candidates]
        score, class_id, boxes = score[order], class_id[order], boxes[order]
        kept = greedy_box_nms(boxes, iou_threshold, None if agnostic else class_id)[:max_det]
        results.append(torch.cat((boxes[kept], score[kept, None], class_id[kept, None].float()), dim=1))
    return results
