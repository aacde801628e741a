"""The YOLOv5 building blocks of YOLOPoint (Conv, Bottleneck, C3, SPPF, Detect), named as in the checkpoints."""

from __future__ import annotations

import torch
from torch import nn

# BatchNorm settings of the official network (YOLOv5's): they change the function, not the state_dict.
BN_EPS = 1e-3
BN_MOMENTUM = 0.03

# YOLOv5's default anchors in pixels, three (w, h) pairs per level at strides 8, 16, 32.
ANCHORS_PX = (
    (10, 13, 16, 30, 33, 23),
    (30, 61, 62, 45, 59, 119),
    (116, 90, 156, 198, 373, 326),
)
STRIDES = (8, 16, 32)


class Conv(nn.Module):
    """Conv2d (no bias) -> BatchNorm2d -> SiLU, 'same' padding k//2 unless given."""

    def __init__(self, c_in: int, c_out: int, k: int = 1, s: int = 1, p: int | None = None):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, k, s, k // 2 if p is None else p, bias=False)
        self.bn = nn.BatchNorm2d(c_out, eps=BN_EPS, momentum=BN_MOMENTUM)
        self.act = nn.SiLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class Bottleneck(nn.Module):
    """1×1 Conv -> 3×3 Conv with a residual add (in == out inside C3)."""

    def __init__(self, c: int):
        super().__init__()
        self.cv1 = Conv(c, c, 1, 1)
        self.cv2 = Conv(c, c, 3, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.cv2(self.cv1(x))


class C3(nn.Module):
    """CSP bottleneck with three convolutions: cv3(cat(m(cv1(x)), cv2(x)))."""

    def __init__(self, c_in: int, c_out: int, n: int = 1):
        super().__init__()
        hidden = int(c_out * 0.5)
        self.cv1 = Conv(c_in, hidden, 1, 1)
        self.cv2 = Conv(c_in, hidden, 1, 1)
        self.cv3 = Conv(2 * hidden, c_out, 1)
        self.m = nn.Sequential(*(Bottleneck(hidden) for _ in range(n)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.cv3(torch.cat((self.m(self.cv1(x)), self.cv2(x)), dim=1))


class SPPF(nn.Module):
    """Spatial pyramid pooling, fast: three chained 5×5 max-pools concatenated with their input."""

    def __init__(self, c_in: int, c_out: int, k: int = 5):
        super().__init__()
        hidden = c_in // 2
        self.cv1 = Conv(c_in, hidden, 1, 1)
        self.cv2 = Conv(hidden * 4, c_out, 1, 1)
        self.m = nn.MaxPool2d(kernel_size=k, stride=1, padding=k // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.cv1(x)
        y1 = self.m(x)
        y2 = self.m(y1)
        return self.cv2(torch.cat((x, y1, y2, self.m(y2)), dim=1))


class Detect(nn.Module):
    """YOLOv5 detection head over P3/P4/P5; `anchors` is stored in grid units (pixels / stride).

    Training mode returns the raw maps B×3×H×W×(5+nc); eval mode returns (decoded B×N×(5+nc) with
    xywh in input pixels and sigmoid objectness/class scores, raw maps).
    """

    def __init__(self, num_classes: int, channels: tuple[int, int, int]):
        super().__init__()
        self.num_classes = num_classes
        self.num_outputs = num_classes + 5
        self.num_anchors = len(ANCHORS_PX[0]) // 2
        self.register_buffer("stride", torch.tensor(STRIDES, dtype=torch.float32), persistent=False)
        anchors_px = torch.tensor(ANCHORS_PX, dtype=torch.float32).view(len(STRIDES), -1, 2)
        self.register_buffer("anchors", anchors_px / self.stride.view(-1, 1, 1))
        self.m = nn.ModuleList(nn.Conv2d(c, self.num_outputs * self.num_anchors, 1) for c in channels)

    def forward(self, features: list[torch.Tensor]):
        raw, decoded = [], []
        for level, (conv, x) in enumerate(zip(self.m, features, strict=True)):
            x = conv(x)
            batch, _, ny, nx = x.shape
            x = x.view(batch, self.num_anchors, self.num_outputs, ny, nx).permute(0, 1, 3, 4, 2).contiguous()
            raw.append(x)
            if not self.training:
                decoded.append(self._decode(x, level).view(batch, -1, self.num_outputs))
        return raw if self.training else (torch.cat(decoded, 1), raw)

    def _decode(self, x: torch.Tensor, level: int) -> torch.Tensor:
        _, _, ny, nx, _ = x.shape
        stride = self.stride[level]
        yv, xv = torch.meshgrid(
            torch.arange(ny, device=x.device, dtype=x.dtype),
            torch.arange(nx, device=x.device, dtype=x.dtype),
            indexing="ij",
        )
        grid = torch.stack((xv, yv), 2).view(1, 1, ny, nx, 2)
        anchor_px = (self.anchors[level] * stride).view(1, self.num_anchors, 1, 1, 2).to(x.dtype)
        y = x.sigmoid()
        xy = (y[..., 0:2] * 2 - 0.5 + grid) * stride
        wh = (y[..., 2:4] * 2) ** 2 * anchor_px
        return torch.cat((xy, wh, y[..., 4:]), -1)
