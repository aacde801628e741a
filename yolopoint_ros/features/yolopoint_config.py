"""Settings of the YOLOPoint frontend, checked on creation, and which of them follow the weights.

Kept free of torch so the node can declare its parameters from it without loading the network.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

from yolopoint_ros.errors import CheckpointError, ConfigError

RESIZE_MODES = ("crop", "pad")
# How the network runs (model/optimize.py). 'auto' = the fastest correct one measured in bench/README.md:
# onnx on CPU when onnxruntime is installed, else fused (BatchNorm folded into the convolutions). onnx_int8 (ONNX
# Runtime, int8 weights and activations calibrated on synthetic frames) and openvino_bf16 (OpenVINO, bfloat16 on
# CPUs that have it) are faster but not within fp32 tolerance: options only.
BACKENDS = ("auto", "eager", "fused", "channels_last", "onnx", "onnx_int8", "openvino_bf16")


@dataclass(frozen=True)
class YoloPointConfig:
    """Pre- and post-processing settings; the defaults are this package's own (PACKAGE_SETTINGS).

    A frontend loaded from weights does not start from these for WEIGHT_SETTINGS but from what the checkpoint
    carries (`weights_config`). detection_threshold 0.005 and nms_radius 4 are SuperGlue's SuperPoint settings;
    with the bundled model they gave t_rel 0.30 % on held-out `urban` against 0.49 % at the official training
    values (0.015, 4) (README). The box settings and max_det 1000 are the official `configs/kitti_inference.yaml`
    values (YOLOv5's max_det is 300).
    """

    detection_threshold: float = 0.005  # keypoint heatmap probability to keep a point
    nms_radius: int = 4  # px; a kept point suppresses its (2r+1)×(2r+1) square
    remove_borders: int = 4  # px; points this close to the image border are dropped
    max_keypoints: int = -1  # best-scoring points kept per image; -1 keeps all
    subpixel: bool = False  # each kept peak moved to its sub-pixel position (postprocess.refine_keypoints)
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

# The settings that follow the weights: the thresholds on the network's own scores (heatmap probability,
# objectness x class) and the keypoint NMS radius, which a network is tuned with. A checkpoint carries them in
# its `inference` entry (yolopoint_train and `yolopoint_weights strip` write it). The others (border, budgets,
# box IoU and NMS mode, image size, backend) belong to the application and are the same for every network.
WEIGHT_SETTINGS: tuple[str, ...] = ("detection_threshold", "nms_radius", "conf_thres_box")
# For checkpoints without an `inference` entry (the official ones): the official configs/kitti_inference.yaml
# (superpoint.detection_threshold, superpoint.nms, yolo.conf_thres_box).
OFFICIAL_SETTINGS: dict[str, object] = {"detection_threshold": 0.12, "nms_radius": 8, "conf_thres_box": 0.4}
# What this package's own networks are measured with (the YoloPointConfig defaults); yolopoint_train writes them.
PACKAGE_SETTINGS: dict[str, object] = {name: DEFAULTS[name] for name in WEIGHT_SETTINGS}


def weights_config(inference: Mapping[str, object] | None, overrides: Mapping[str, object] | None = None,
                   checkpoint: str = "checkpoint") -> tuple[YoloPointConfig, dict[str, str]]:
    """The settings for a checkpoint whose `inference` entry is `inference` (None: an official checkpoint, which
    gets OFFICIAL_SETTINGS), `overrides` on top (explicit settings always win), and where each WEIGHT_SETTINGS
    value came from: 'explicit', 'weights', 'official defaults' or 'package defaults' (a setting the entry lacks).
    A bad entry raises CheckpointError naming `checkpoint`; bad overrides raise ConfigError."""
    carried = dict(OFFICIAL_SETTINGS if inference is None else inference)
    try:
        unknown = sorted(set(carried) - set(WEIGHT_SETTINGS))
        if unknown:
            raise ConfigError(f"{', '.join(map(str, unknown))} cannot follow the weights "
                              f"(only {', '.join(WEIGHT_SETTINGS)} do)")
        from_weights = YoloPointConfig().merged(carried)
    except ConfigError as exc:
        raise CheckpointError(f"{checkpoint}: its inference settings are unusable: {exc}; rewrite them with "
                              "`yolopoint_weights strip IN OUT --yolopoint NAME=VALUE`") from None
    config = from_weights.merged(overrides)
    origin = "official defaults" if inference is None else "weights"
    origins = {name: "explicit" if name in (overrides or {}) else origin if name in carried else "package defaults"
               for name in WEIGHT_SETTINGS}
    return config, origins


def describe_settings(config: YoloPointConfig, origins: Mapping[str, str]) -> dict[str, str]:
    """WEIGHT_SETTINGS name -> 'VALUE (ORIGIN)', for logs and diagnostics."""
    return {name: f"{getattr(config, name)} ({origins[name]})" for name in WEIGHT_SETTINGS}


def settings_summary(config: YoloPointConfig, origins: Mapping[str, str]) -> str:
    """'detection_threshold 0.12 (official defaults), nms_radius 8 (...), ...': what a tool prints."""
    return ", ".join(f"{name} {text}" for name, text in describe_settings(config, origins).items())


def parse_settings(items: list[str] | None, defaults: Mapping[str, object] = DEFAULTS,
                   option: str = "--yolopoint") -> dict[str, object]:
    """Command-line `NAME=VALUE` items of `option` -> overrides of the fields in `defaults` (YoloPointConfig's
    unless told), each VALUE read as its field's type."""
    settings: dict[str, object] = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        if not sep or name not in defaults:
            raise ConfigError(f"{option} {item!r}: write NAME=VALUE with NAME one of {', '.join(defaults)}")
        kind = type(defaults[name])
        try:
            if kind is bool:
                if text.lower() not in ("true", "false"):
                    raise ValueError(text)
                settings[name] = text.lower() == "true"
            else:
                settings[name] = kind(text)
        except ValueError:
            raise ConfigError(f"{option} {item!r}: {name} takes a {kind.__name__}") from None
    return settings
