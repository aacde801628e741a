"""Settings of the YOLOPoint frontend, checked on creation; defaults suit the bundled model.

Kept free of torch so the node can declare its parameters from it without loading the network.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

from yolopoint_ros.errors import ConfigError

RESIZE_MODES = ("crop", "pad")
# How the network runs (model/optimize.py). 'auto' = the fastest correct one measured in bench/README.md:
# onnx on CPU when onnxruntime is installed, else fused (BatchNorm folded into the convolutions). onnx_int8 (ONNX
# Runtime, int8 weights and activations calibrated on synthetic frames) and openvino_bf16 (OpenVINO, bfloat16 on
# CPUs that have it) are faster but not within fp32 tolerance: options only.
BACKENDS = ("auto", "eager", "fused", "channels_last", "onnx", "onnx_int8", "openvino_bf16")


@dataclass(frozen=True)
class YoloPointConfig:
    """Pre- and post-processing settings.

    detection_threshold 0.005 and nms_radius 4 are SuperGlue's SuperPoint settings; with the bundled model they
    gave t_rel 0.30 % on held-out `urban` against 0.49 % at the official training values (0.015, 4) (README).
    Official weights were tuned with the official `configs/kitti_inference.yaml` values (0.12, 8); the box
    settings and max_det 1000 are that file's (YOLOv5's max_det is 300).
    """

    detection_threshold: float = 0.005  # keypoint heatmap probability to keep a point
    nms_radius: int = 4  # px; a kept point suppresses its (2r+1)×(2r+1) square
    remove_borders: int = 4  # px; points this close to the image border are dropped
    max_keypoints: int = -1  # best-scoring points kept per image; -1 keeps all
    conf_thres_box: float = 0.4  # objectness × class score to keep a box
    iou_thres_box: float = 0.45  # boxes overlapping a better one by more than this IoU are dropped
    agnostic_nms: bool = True  # box NMS across classes (True in the KITTI inference config)
    max_det: int = 1000  # boxes kept per image
    resize_mode: str = "crop"  # 'crop': official centre crop to multiples of 32; 'pad': pad bottom/right
    fp16: bool = False  # half-precision network on CUDA (ignored on CPU)
    backend: str = "auto"  # one of BACKENDS; all but onnx_int8 and openvino_bf16 match eager within fp32 tolerance

    def __post_init__(self) -> None:
        for name in ("detection_threshold", "conf_thres_box", "iou_thres_box"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
                raise ConfigError(f"YoloPointConfig.{name}={value!r} is out of range: use a number in [0, 1]")
        for name, minimum in (("nms_radius", 0), ("remove_borders", 0), ("max_det", 1), ("max_keypoints", -1)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
                raise ConfigError(f"YoloPointConfig.{name}={value!r} is out of range: use an integer >= {minimum}")
        if self.max_keypoints == 0:
            raise ConfigError("YoloPointConfig.max_keypoints=0 would drop every point: use -1 (all) or >= 1")
        if self.resize_mode not in RESIZE_MODES:
            raise ConfigError(
                f"YoloPointConfig.resize_mode={self.resize_mode!r} is unknown: use one of {', '.join(RESIZE_MODES)}"
            )
        if self.backend not in BACKENDS:
            raise ConfigError(f"YoloPointConfig.backend={self.backend!r} is unknown: use one of {', '.join(BACKENDS)}")

    def merged(self, overrides: Mapping[str, object] | None) -> YoloPointConfig:
        """A copy with `overrides` applied; unknown keys are refused with the list of known ones."""
        overrides = dict(overrides or {})
        known = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ConfigError(
                f"unknown YOLOPoint setting(s) {', '.join(unknown)}: use one of {', '.join(sorted(known))}"
            )
        return dataclasses.replace(self, **overrides)


DEFAULTS: dict[str, object] = {f.name: f.default for f in dataclasses.fields(YoloPointConfig)}


def parse_settings(items: list[str] | None) -> dict[str, object]:
    """Command-line `NAME=VALUE` items -> YoloPointConfig overrides, each VALUE read as its field's type."""
    settings: dict[str, object] = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        if not sep or name not in DEFAULTS:
            raise ConfigError(f"--yolopoint {item!r}: write NAME=VALUE with NAME one of {', '.join(DEFAULTS)}")
        kind = type(DEFAULTS[name])
        try:
            if kind is bool:
                if text.lower() not in ("true", "false"):
                    raise ValueError(text)
                settings[name] = text.lower() == "true"
            else:
                settings[name] = kind(text)
        except ValueError:
            raise ConfigError(f"--yolopoint {item!r}: {name} takes a {kind.__name__}") from None
    return settings
