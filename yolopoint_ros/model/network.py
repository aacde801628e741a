"""YOLOPoint: a YOLOv5 CSPDarknet backbone shared by SuperPoint-style keypoint/descriptor heads and a YOLO head."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from yolopoint_ros.model.blocks import C3, SPPF, Conv, Detect

# Variant -> (width multiple, depth multiple), as in the official code.
VARIANTS: dict[str, tuple[float, float]] = {
    "n": (0.25, 0.33),
    "s": (0.50, 0.33),
    "m": (0.75, 0.67),
    "l": (1.00, 1.00),
}


def make_divisible(x: float, divisor: int = 8) -> int:
    """The smallest multiple of `divisor` that is >= x."""
    return int(math.ceil(x / divisor) * divisor)


def scaled_sizes(variant: str) -> tuple[tuple[int, ...], tuple[int, int, int]]:
    """Channels c1..c5 and repeats n1..n3 of a variant."""
    width, depth = VARIANTS[variant]
    channels = tuple(make_divisible(2**k * width, 8) for k in range(6, 11))
    repeats = tuple(max(round(k * depth), 1) for k in (3, 6, 9))
    return channels, repeats


class YOLOPointNet(nn.Module):
    """The network proper; module names equal the official state_dict (after its `model.` prefix)."""

    def __init__(self, variant: str, num_classes: int, in_channels: int = 3):
        super().__init__()
        (c1, c2, c3, c4, c5), (n1, n2, n3) = scaled_sizes(variant)
        self.descriptor_dim = c3
        # Shared backbone (definition order = the checkpoints' key order).
        self.Conv1 = Conv(in_channels, c1, 6, 2, 2)
        self.Conv2 = Conv(c1, c2, 3, 2)
        self.Bottleneck1 = C3(c2, c2, n1)
        self.Conv3 = Conv(c2, c3, 3, 2)
        self.Bottleneck2 = C3(c3, c3, n2)
        # Backbone used by the detector only.
        self.Conv4 = Conv(c3, c4, 3, 2)
        self.Bottleneck3 = C3(c4, c4, n3)
        self.Conv5 = Conv(c4, c5, 3, 2)
        self.Bottleneck4 = C3(c5, c5, n1)
        self.SPPooling = SPPF(c5, c5, 5)
        # Object head (PANet neck + Detect).
        self.Conv6 = Conv(c5, c4, 1, 1, 0)
        self.Bottleneck5 = C3(c5, c4, n1)
        self.Conv7 = Conv(c4, c3, 1, 1, 0)
        self.Bottleneck6 = C3(c4, c3, n1)
        self.Conv8 = Conv(c3, c3, 3, 2, 1)
        self.Bottleneck7 = C3(c4, c4, n1)
        self.Conv9 = Conv(c4, c4, 3, 2, 1)
        self.Bottleneck8 = C3(c5, c5, n1)
        self.Detect = Detect(num_classes, (c3, c4, c5))
        # Keypoint head: 64 cells of an 8×8 patch + a dustbin.
        self.BottleneckDet = C3(c3, c3, n1)
        self.ConvDet = nn.Conv2d(c3, 65, 1, 1, 0, bias=False)
        # Descriptor head: stride-4 and stride-16 features fused at stride 8.
        self.ConvDescB = Conv(c3, c2, 3, 2, 1)
        self.ConvDescA = Conv(c2, c2, 3, 2, 1)
        self.BottleneckDesc = C3(c3, c3, n1)
        self.ConvDesc = nn.Conv2d(c3, c3, 3, 1, 1, bias=False)

    def forward(self, x: torch.Tensor) -> dict:
        semi, desc, xb = self._stride8(x)
        xc = self.Bottleneck3(self.Conv4(xb))  # stride 16
        x = self.SPPooling(self.Bottleneck4(self.Conv5(xc)))  # stride 32
        xd = self.Conv6(x)
        xe = self.Conv7(self.Bottleneck5(torch.cat((_upsample2x(xd), xc), dim=1)))
        xf = self.Bottleneck6(torch.cat((_upsample2x(xe), xb), dim=1))  # P3
        xg = self.Bottleneck7(torch.cat((self.Conv8(xf), xe), dim=1))  # P4
        xh = self.Bottleneck8(torch.cat((self.Conv9(xg), xd), dim=1))  # P5
        return {"semi": semi, "desc": desc, "objects": self.Detect([xf, xg, xh])}

    def keypoints(self, x: torch.Tensor) -> dict:
        """The keypoint and descriptor heads only (`semi`, `desc`): the stride-8 part, no detector."""
        semi, desc, _ = self._stride8(x)
        return {"semi": semi, "desc": desc}

    def _stem(self, x: torch.Tensor) -> torch.Tensor:
        """Conv1. A grey image may come as one channel (B×1×H×W): the network's input is then that image in all
        three channels, so Conv1's kernel is summed over them (`grey_kernel`), a third of the stem's work."""
        conv = self.Conv1.conv
        if x.shape[1] == 1 and conv.in_channels == 3:
            x = F.conv2d(x, grey_kernel(conv), conv.bias, conv.stride, conv.padding)
            return self.Conv1.act(self.Conv1.bn(x))
        return self.Conv1(x)

    def with_grey_input(self) -> None:
        """Make Conv1 take the 1-channel grey image only, its kernel summed once (`_stem` sums it per call)."""
        conv = self.Conv1.conv
        grey = nn.Conv2d(1, conv.out_channels, conv.kernel_size, conv.stride, conv.padding, bias=conv.bias is not None)
        with torch.no_grad():
            grey.weight.copy_(grey_kernel(conv))
            if conv.bias is not None:
                grey.bias.copy_(conv.bias)
        self.Conv1.conv = grey.to(conv.weight)

    def _stride8(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(semi, unit desc, the stride-8 features the detector goes on from)."""
        x = self.Conv2(self._stem(x))
        xa = self.Bottleneck1(x)  # stride 4
        x = self.Conv3(xa)  # stride 8
        semi = self.ConvDet(self.BottleneckDet(x))
        xb = self.Bottleneck2(x)
        desc_a = self.ConvDescA(xa)
        desc_b = _upsample2x(self.ConvDescB(xb))
        desc = self.ConvDesc(self.BottleneckDesc(torch.cat((desc_a, desc_b), dim=1)))
        return semi, desc / torch.norm(desc, p=2, dim=1, keepdim=True), xb


def _upsample2x(x: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, scale_factor=2.0, mode="nearest")


class YOLOPoint(nn.Module):
    """The official wrapper: the network under `model`, so state_dict keys start with `model.`.

    forward(x: B×3×H×W in [0,1], BGR, H and W multiples of 32) returns a dict with `semi`
    (B×65×H/8×W/8 logits), `desc` (B×D×H/8×W/8, unit norm) and `objects` (see Detect).
    """

    def __init__(self, variant: str = "n", num_classes: int = 7):
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError(f"unknown YOLOPoint variant {variant!r}: choose one of {', '.join(VARIANTS)}")
        if num_classes < 1:
            raise ValueError(f"num_classes must be >= 1, got {num_classes}")
        self.variant = variant
        self.num_classes = num_classes
        self.model = YOLOPointNet(variant, num_classes)
        _init_like_yolov5(self)

    @property
    def descriptor_dim(self) -> int:
        return self.model.descriptor_dim

    def forward(self, x: torch.Tensor) -> dict:
        return self.model(x)

    def keypoints(self, x: torch.Tensor) -> dict:
        """`semi` and `desc` as forward gives them, without the detector (the right image of a stereo pair)."""
        return self.model.keypoints(x)


def grey_kernel(conv: nn.Conv2d) -> torch.Tensor:
    """A first convolution's kernel for a grey image in one channel: summed over the three channels it is in."""
    return conv.weight.sum(dim=1, keepdim=True)


def _init_like_yolov5(model: YOLOPoint) -> None:
    """Detect biases as YOLOv5 initialises them (about 8 objects per 640² image, uniform classes)."""
    detect = model.model.Detect
    with torch.no_grad():
        for conv, stride in zip(detect.m, detect.stride.tolist(), strict=True):
            bias = conv.bias.view(detect.num_anchors, -1)
            bias[:, 4] += math.log(8 / (640 / stride) ** 2)
            bias[:, 5:] += math.log(0.6 / (detect.num_classes - 0.999999))


def build_model(variant: str = "n", num_classes: int = 7) -> YOLOPoint:
    """A freshly initialised YOLOPoint of variant n/s/m/l with `num_classes` object classes."""
    return YOLOPoint(variant, num_classes)
