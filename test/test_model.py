"""The network matches the official checkpoints' layout, parameter counts and output shapes."""

import json
from pathlib import Path

import pytest
import torch

from yolopoint_ros.model import VARIANTS, build_model

FIXTURE = json.loads((Path(__file__).parent / "data" / "official_yolopoint_state_dict.json").read_text())


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_state_dict_keys_and_shapes_equal_official(variant):
    model = build_model(variant, num_classes=len(FIXTURE["classes_kitti"]))
    mine = [[key, list(tensor.shape)] for key, tensor in model.state_dict().items()]
    assert mine == FIXTURE["state_dict"][variant]


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_parameter_count_equals_official(variant):
    model = build_model(variant, num_classes=7)
    assert sum(p.numel() for p in model.parameters()) == FIXTURE["parameter_counts"][variant]


def test_any_number_of_classes_changes_only_detect():
    base = build_model("n", 7).state_dict()
    other = build_model("n", 80).state_dict()
    differing = {k for k in base if base[k].shape != other[k].shape}
    assert differing == {f"model.Detect.m.{i}.{p}" for i in range(3) for p in ("weight", "bias")}
    assert other["model.Detect.m.0.bias"].numel() == 3 * (5 + 80)


def test_batchnorm_settings_are_yolov5s():
    bns = [m for m in build_model("n").modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert bns and all(m.eps == 1e-3 and m.momentum == 0.03 for m in bns)


def test_anchors_are_stored_in_grid_units():
    anchors = build_model("n").state_dict()["model.Detect.anchors"]
    assert torch.allclose(anchors[0, 0], torch.tensor([10 / 8, 13 / 8]))
    assert torch.allclose(anchors[2, 2], torch.tensor([373 / 32, 326 / 32]))


@pytest.mark.parametrize("variant,desc_dim", [("n", 64), ("s", 128)])
def test_output_shapes_at_384x1248(variant, desc_dim):
    torch.manual_seed(0)
    model = build_model(variant, 7).eval()
    with torch.inference_mode():
        out = model(torch.rand(1, 3, 384, 1248))
    assert out["semi"].shape == (1, 65, 48, 156)
    assert out["desc"].shape == (1, desc_dim, 48, 156)
    decoded, raw = out["objects"]
    assert decoded.shape == (1, 3 * (48 * 156 + 24 * 78 + 12 * 39), 12) == (1, 29484, 12)
    assert [tuple(r.shape) for r in raw] == [(1, 3, 48, 156, 12), (1, 3, 24, 78, 12), (1, 3, 12, 39, 12)]
    norms = out["desc"].norm(dim=1)
    assert torch.allclose(norms, torch.ones_like(norms), atol=1e-5)


def test_detect_decoding_is_yolov5():
    """Decoded boxes follow xy = (2σ − 0.5 + grid)·stride, wh = (2σ)²·anchor_px from the raw maps."""
    torch.manual_seed(1)
    model = build_model("n", 3).eval()
    with torch.inference_mode():
        decoded, raw = model(torch.rand(1, 3, 64, 96))["objects"]
    p3 = raw[0]  # 1×3×8×12×8 at stride 8
    gy, gx, a = 5, 7, 2
    y = p3[0, a, gy, gx].sigmoid()
    expect_xy = (y[:2] * 2 - 0.5 + torch.tensor([gx, gy])) * 8
    expect_wh = (y[2:4] * 2) ** 2 * torch.tensor([33.0, 23.0])
    row = decoded[0, a * 8 * 12 + gy * 12 + gx]
    assert torch.allclose(row[:2], expect_xy, atol=1e-5)
    assert torch.allclose(row[2:4], expect_wh, atol=1e-4)
    assert torch.allclose(row[4:], y[4:], atol=1e-6)


def test_train_mode_returns_raw_maps():
    model = build_model("n", 7).train()
    out = model(torch.rand(2, 3, 64, 64))
    assert isinstance(out["objects"], list) and out["objects"][0].shape == (2, 3, 8, 8, 12)
