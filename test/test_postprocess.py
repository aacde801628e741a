"""Post-processing of YOLOPoint outputs: NMS against slow greedy references, coordinates, descriptors, boxes."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from yolopoint_ros.errors import ConfigError, InputError
from yolopoint_ros.features.postprocess import (
    box_iou,
    box_nms,
    extract_keypoints,
    greedy_box_nms,
    keypoint_heatmap,
    refine_keypoints,
    sample_descriptors,
)
from yolopoint_ros.features.preprocess import plan_input, preprocess
from yolopoint_ros.features.yolopoint_config import YoloPointConfig


def greedy_point_nms(scores: np.ndarray, radius: int) -> set[tuple[int, int]]:
    """The slow reference: take the best remaining point, suppress its (2r+1)² square, repeat."""
    alive = np.ones_like(scores, dtype=bool)
    kept = set()
    for flat in np.argsort(-scores, axis=None):
        y, x = np.unravel_index(flat, scores.shape)
        if alive[y, x]:
            kept.add((int(y), int(x)))
            alive[max(y - radius, 0):y + radius + 1, max(x - radius, 0):x + radius + 1] = False
    return kept


@pytest.mark.parametrize("radius", [1, 2, 4, 8])
def test_nms_keeps_exactly_the_greedy_points(radius):
    generator = torch.Generator().manual_seed(radius)
    heatmaps = torch.rand(3, 40, 56, generator=generator, dtype=torch.float64)  # distinct with certainty
    for heatmap, (keypoints_px, scores) in zip(heatmaps.numpy(), extract_keypoints(heatmaps, radius, 0.0, 0),
                                               strict=True):
        kept = {(int(y), int(x)) for x, y in keypoints_px.tolist()}
        assert kept == greedy_point_nms(heatmap, radius)
        assert np.array_equal(scores.numpy(), heatmap[keypoints_px[:, 1].long(), keypoints_px[:, 0].long()])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nms_of_a_sparse_clustered_heatmap_keeps_the_greedy_points_above_the_threshold(seed):
    # Like a trained network's heatmap at threshold 0.005: ~2 % of pixels, in clusters of touching squares,
    # where most points are settled by the first round and the rest by rounds on the candidate list.
    generator = torch.Generator().manual_seed(seed)
    blobs = (torch.rand(2, 1, 30, 80, generator=generator, dtype=torch.float64) > 0.93).double()
    clusters = torch.nn.functional.interpolate(blobs, scale_factor=4, mode="nearest")[:, 0]
    heatmaps = clusters * torch.rand(2, 120, 320, generator=generator, dtype=torch.float64) * 0.1
    threshold = 0.02
    for heatmap, (keypoints_px, _) in zip(heatmaps.numpy(), extract_keypoints(heatmaps, 4, threshold, 0),
                                          strict=True):
        kept = {(int(y), int(x)) for x, y in keypoints_px.tolist()}
        assert len(kept) > 50
        assert kept == greedy_point_nms(np.where(heatmap >= threshold, heatmap, 0.0), 4) - {
            (int(y), int(x)) for y, x in zip(*np.nonzero(heatmap < threshold), strict=True)}


def test_heatmap_puts_cell_channel_c_at_row_c_div_8_column_c_mod_8():
    semi = torch.full((1, 65, 3, 4), -20.0)
    semi[0, 64] = 0.0  # dustbin wins everywhere ...
    semi[0, 8 * 5 + 2, 1, 3] = 20.0  # ... except cell (1, 3), sub-pixel row 5, column 2
    heatmap = keypoint_heatmap(semi)
    assert heatmap.shape == (1, 24, 32)
    assert tuple(torch.nonzero(heatmap[0] > 0.5)[0].tolist()) == (8 + 5, 24 + 2)
    logits = torch.randn(2, 65, 5, 7, generator=torch.Generator().manual_seed(0)) * 4
    reference = F.pixel_shuffle(logits.softmax(dim=1)[:, :-1], 8).squeeze(1)  # SuperPoint's depth-to-space
    assert torch.equal(keypoint_heatmap(logits), reference)


def semi_with_peaks(input_hw, points_yx) -> torch.Tensor:
    """Logits whose heatmap is ~1 at the given input pixels and ~0 elsewhere."""
    semi = torch.full((1, 65, input_hw[0] // 8, input_hw[1] // 8), -10.0)
    semi[0, 64] = 10.0
    for y, x in points_yx:
        semi[0, (y % 8) * 8 + x % 8, y // 8, x // 8] = 30.0
    return semi


@pytest.mark.parametrize("resize_mode", ["crop", "pad"])
def test_keypoints_come_back_at_their_original_pixels(resize_mode):
    # 150×170 is no multiple of 32: the crop keeps 128×160 from offset (x 5, y 11), the pad adds 10×22.
    rng = np.random.default_rng(3)
    image = np.zeros((150, 170), np.uint8)
    grid_v, grid_u = np.meshgrid(np.arange(2, 150, 12), np.arange(3, 170, 13), indexing="ij")
    original_uv = np.stack((grid_u.ravel() + rng.integers(0, 3, grid_u.size),
                            grid_v.ravel() + rng.integers(0, 3, grid_v.size)), axis=1)
    image[original_uv[:, 1], original_uv[:, 0]] = 255
    x, transform = preprocess(image, "mono8", resize_mode)
    input_points = torch.nonzero(x[0, 0] > 0.5).tolist()  # where the bright pixels landed in the input
    border = 4
    (keypoints_px, _), = extract_keypoints(keypoint_heatmap(semi_with_peaks(transform.input_hw, input_points)),
                                          nms_radius=2, detection_threshold=0.5, remove_borders=border,
                                          valid_hw=transform.valid_hw)
    found = {tuple(p) for p in transform.keypoints_to_original(keypoints_px).round().int().tolist()}
    h, w = transform.valid_hw
    x0, y0 = transform.offset_x, transform.offset_y
    expected = {(u, v) for u, v in original_uv.tolist()
                if x0 + border <= u < x0 + w - border and y0 + border <= v < y0 + h - border}
    assert len(expected) > 50
    assert found == expected


def test_kitti_size_plans_the_official_centre_crop():
    crop = plan_input(376, 1241, "crop")
    assert crop.input_hw == (352, 1216)
    assert (crop.offset_x, crop.offset_y) == (13, 12)  # the demo cuts ceil(25/2) on the left, floor on the right
    pad = plan_input(376, 1241, "pad")
    assert pad.input_hw == (384, 1248) and pad.valid_hw == (376, 1241)
    with pytest.raises(InputError, match="smaller than"):
        plan_input(31, 500)


def test_pad_region_and_its_edge_give_no_keypoints():
    transform = plan_input(100, 130, "pad")  # input 128×160, image pixels in the top-left 100×130
    heatmap = torch.rand(1, *transform.input_hw, generator=torch.Generator().manual_seed(0))
    heatmap[0, 100:, :] = 2.0  # strong responses in the padding must neither be kept nor suppress
    (keypoints_px, _), = extract_keypoints(heatmap, 4, 0.0, 4, valid_hw=transform.valid_hw)
    assert keypoints_px[:, 0].max() < 130 - 4 and keypoints_px[:, 1].max() < 100 - 4
    assert keypoints_px.min() >= 4


def test_threshold_border_and_top_k():
    heatmap = torch.rand(2, 64, 96, generator=torch.Generator().manual_seed(1))
    everything = extract_keypoints(heatmap, 2, 0.0, 4)
    strong = extract_keypoints(heatmap, 2, 0.9, 4)
    top = extract_keypoints(heatmap, 2, 0.0, 4, max_keypoints=10)
    for (all_kp, all_s), (strong_kp, strong_s), (top_kp, top_s) in zip(everything, strong, top, strict=True):
        # thresholding before NMS must keep what thresholding after it would
        assert 0 < len(strong_s) < len(all_s) and torch.equal(strong_kp, all_kp[all_s >= 0.9])
        assert all_kp.min() >= 4 and all_kp[:, 0].max() < 92 and all_kp[:, 1].max() < 60
        assert torch.equal(top_s, all_s[:10]) and torch.equal(top_kp, all_kp[:10])  # best first
        assert bool((all_s[:-1] >= all_s[1:]).all())


def gaussian_peaks(hw, centres_uv, sigma_px):
    """H×W float64 heatmap: a Gaussian bump of height 0.3 at each (u, v) centre (sub-pixel)."""
    v, u = torch.meshgrid(torch.arange(hw[0], dtype=torch.float64), torch.arange(hw[1], dtype=torch.float64),
                          indexing="ij")
    return sum(0.3 * torch.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * sigma_px**2)) for cu, cv in centres_uv)


@pytest.mark.parametrize("sigma_px", [0.7, 1.0, 1.5])
def test_refinement_recovers_a_sub_pixel_gaussian_peak(sigma_px):
    offsets = [-0.45, -0.3, -0.1, 0.0, 0.2, 0.4, 0.49]
    centres = [(12 + 14 * i + du, 10 + 12 * (i % 3) - du / 2) for i, du in enumerate(offsets)]
    heatmap = gaussian_peaks((48, 110), centres, sigma_px)
    (keypoints_px, _), = extract_keypoints(heatmap[None], 4, 0.01, 4)
    assert len(keypoints_px) == len(centres)
    refined = refine_keypoints(heatmap, keypoints_px)
    expected = torch.tensor(centres, dtype=refined.dtype)
    order = torch.cdist(refined, expected).argmin(dim=1)
    assert torch.equal(order.sort().values, torch.arange(len(centres)))
    assert float((refined - expected[order]).abs().max()) < 0.05
    assert float((keypoints_px - expected[order]).abs().max()) > 0.4  # the integer peak alone is not


def test_refined_keypoints_stay_within_half_a_pixel_of_their_peak():
    heatmap = torch.rand(1, 50, 70, generator=torch.Generator().manual_seed(4))
    heatmap[0, :, 0] = 1.0  # peaks on the border: not moved across it (nor along it: equal neighbours)
    heatmap[0, 20:23, 30:33] = 0.0  # a peak among zeros: log 0 is clamped, not -inf
    heatmap[0, 21, 31] = 0.5
    (keypoints_px, _), = extract_keypoints(heatmap, 2, 0.0, 0)
    refined = refine_keypoints(heatmap[0], keypoints_px)
    shift = (refined - keypoints_px).abs()
    assert 0.1 < float(shift.max()) <= 0.5 and bool(torch.isfinite(refined).all())
    assert refined.dtype == keypoints_px.dtype and refined.shape == keypoints_px.shape
    on_border = keypoints_px[:, 0] == 0
    assert bool(on_border.any()) and bool((refined[on_border] == keypoints_px[on_border]).all())
    isolated = (keypoints_px == torch.tensor([31.0, 21.0])).all(dim=1)
    assert bool((refined[isolated] == keypoints_px[isolated]).all())  # symmetric neighbours: no shift
    assert refine_keypoints(heatmap[0], keypoints_px[:0]).shape == (0, 2)


def test_descriptor_at_a_cell_centre_is_that_cell_and_descriptors_are_unit_length():
    dense = torch.randn(64, 6, 7, generator=torch.Generator().manual_seed(2))
    cells_ij = [(0, 0), (0, 6), (5, 0), (5, 6), (2, 3)]  # corners included: that is where alignment drifts
    centres_px = torch.tensor([[8 * j + 3.5, 8 * i + 3.5] for i, j in cells_ij])
    sampled = sample_descriptors(centres_px, dense)
    expected = torch.stack([dense[:, i, j] / dense[:, i, j].norm() for i, j in cells_ij])
    torch.testing.assert_close(sampled, expected, rtol=0, atol=1e-6)
    halfway = sample_descriptors(torch.tensor([[8 * 3 + 3.5 + 4, 8 * 2 + 3.5]]), dense)[0]
    mean = (dense[:, 2, 3] + dense[:, 2, 4]) / 2
    torch.testing.assert_close(halfway, mean / mean.norm(), rtol=0, atol=1e-6)
    anywhere = sample_descriptors(torch.rand(500, 2) * torch.tensor([56.0, 48.0]), dense)
    torch.testing.assert_close(anywhere.norm(dim=1), torch.ones(500), rtol=0, atol=1e-5)


def greedy_box_reference(boxes: np.ndarray, threshold: float) -> list[int]:
    kept: list[int] = []
    for i in range(len(boxes)):
        if all(box_iou(torch.tensor(boxes[[k]]), torch.tensor(boxes[[i]])).item() <= threshold for k in kept):
            kept.append(i)
    return kept


def test_box_nms_equals_sequential_greedy_on_random_boxes():
    rng = np.random.default_rng(4)
    top_left = rng.uniform(0, 200, (300, 2))
    boxes = np.hstack((top_left, top_left + rng.uniform(10, 60, (300, 2)))).astype(np.float32)
    for threshold in (0.2, 0.45, 0.7):
        assert greedy_box_nms(torch.from_numpy(boxes), threshold).tolist() == greedy_box_reference(boxes, threshold)


def prediction(x_min, y_min, x_max, y_max, objectness, class_scores):
    return [(x_min + x_max) / 2, (y_min + y_max) / 2, x_max - x_min, y_max - y_min, objectness, *class_scores]


def test_box_nms_drops_overlaps_keeps_the_best_and_respects_classes():
    predictions = torch.tensor([[
        prediction(10, 10, 110, 110, 0.9, [0.1, 0.8]),  # 0.72 class 1: worse than its overlap below
        prediction(20, 10, 120, 110, 0.95, [0.1, 0.9]),  # 0.855 class 1: the best
        prediction(20, 20, 120, 120, 0.9, [0.9, 0.2]),  # 0.81 class 0: IoU 0.82 with the best
        prediction(300, 300, 340, 340, 0.9, [0.6, 0.1]),  # 0.54 class 0: alone
        prediction(400, 10, 450, 60, 0.3, [1.0, 1.0]),  # objectness below 0.4: never a candidate
        prediction(500, 10, 550, 60, 0.5, [0.7, 0.1]),  # 0.35 after multiplying: dropped
    ]])
    agnostic, = box_nms(predictions, 0.4, 0.45, agnostic=True)
    aware, = box_nms(predictions, 0.4, 0.45, agnostic=False)
    torch.testing.assert_close(agnostic[:, 4], torch.tensor([0.855, 0.54]))
    torch.testing.assert_close(agnostic[0, :4], torch.tensor([20.0, 10.0, 120.0, 110.0]))
    assert agnostic[:, 5].tolist() == [1.0, 0.0]
    torch.testing.assert_close(aware[:, 4], torch.tensor([0.855, 0.81, 0.54]))
    assert aware[:, 5].tolist() == [1.0, 0.0, 0.0]
    assert len(box_nms(predictions, 0.4, 0.45, agnostic=False, max_det=2)[0]) == 2
    assert box_nms(predictions[:, :0], 0.4, 0.45)[0].shape == (0, 6)
    # Only class 0 labels boxes (class 1 is, say, DontCare): its scores decide, class_id is a position in `classes`.
    only_first, = box_nms(predictions, 0.4, 0.45, agnostic=False, classes=torch.tensor([0]))
    torch.testing.assert_close(only_first[:, 4], torch.tensor([0.81, 0.54]))
    assert only_first[:, 5].tolist() == [0.0, 0.0]
    second, = box_nms(predictions, 0.4, 0.45, agnostic=False, classes=torch.tensor([1]))
    torch.testing.assert_close(second[:, 4], torch.tensor([0.855]))  # the 0.72 box overlaps it; the rest score < 0.4
    assert second[:, 5].tolist() == [0.0]


def test_config_refuses_bad_values_by_name():
    with pytest.raises(ConfigError, match="detection_threshold"):
        YoloPointConfig(detection_threshold=1.5)
    with pytest.raises(ConfigError, match="nms_radius"):
        YoloPointConfig(nms_radius=-1)
    with pytest.raises(ConfigError, match="resize_mode"):
        YoloPointConfig(resize_mode="stretch")
    with pytest.raises(ConfigError, match="nms_radus"):
        YoloPointConfig().merged({"nms_radus": 4})
    assert YoloPointConfig().merged({"nms_radius": 4}).nms_radius == 4
