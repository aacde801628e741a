"""The YOLOPoint frontend: images -> one network pass per batch -> Features in original-image pixels."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping, Sequence

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from yolopoint_ros.errors import ConfigError
from yolopoint_ros.features.base import Features
from yolopoint_ros.features.postprocess import (
    box_nms,
    extract_keypoints,
    keypoint_heatmap,
    refine_keypoints,
    sample_descriptors,
)
from yolopoint_ros.features.preprocess import ImageTransform, frontend_encoding, preprocess_batch
from yolopoint_ros.features.yolopoint_config import WEIGHT_SETTINGS, YoloPointConfig, weights_config
from yolopoint_ros.model import YOLOPoint, load_checkpoint
from yolopoint_ros.model.checkpoint import IGNORED_CLASS
from yolopoint_ros.model.device import resolve_device
from yolopoint_ros.model.optimize import OnnxNetwork, OpenvinoNetwork, prepare_network, resolve_backend


@contextlib.contextmanager
def _torch_threads(count: int | None) -> Iterator[None]:
    """torch's intra-op thread count set to `count` inside the block (None: left as it is)."""
    if count is None:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


class YoloPointFrontend:
    """Frontend (features/base.py) running a YOLOPoint network: keypoints, descriptors and boxes in one pass.

    `class_names` lists one name per Detect class channel as the checkpoint stores them; `DontCare` is
    dropped (its channel never yields a box) and `self.class_names` is the rest, index = class_id.
    The model is moved to `device`, put in eval mode and, with config.fp16 on CUDA, converted to half;
    `self.model` is then its inference form for config.backend (model/optimize.py), which is what runs.
    `from_weights` takes the settings a checkpoint carries (features/yolopoint_config.py, WEIGHT_SETTINGS).
    """

    name = "yolopoint"

    def __init__(self, model: YOLOPoint, class_names: Sequence[str], config: YoloPointConfig | None = None,
                 device: str | torch.device = "auto"):
        self.config = config or YoloPointConfig()
        # Where each of WEIGHT_SETTINGS came from (from_weights sets it from the checkpoint).
        self.settings_origin: dict[str, str] = {
            name: "package defaults" if config is None else "explicit" for name in WEIGHT_SETTINGS}
        if len(class_names) != model.num_classes:
            raise ConfigError(
                f"{len(class_names)} class names for a YOLOPoint with {model.num_classes} classes: "
                "pass one name per class of the checkpoint"
            )
        self.device = resolve_device(device)
        self.half = self.config.fp16 and self.device.type == "cuda"
        model = model.to(self.device).eval()
        if self.half:
            model.half()
        self.backend = resolve_backend(self.config.backend, self.device)  # what runs the network
        self.model = prepare_network(model, self.backend, self.device)
        # With ONNX Runtime (or OpenVINO) running the network on its own threads, torch's OpenMP threads in the pre- and
        # post-processing fight them for the cores: one stereo pair took 868 ms with 2 torch threads and
        # 115-174 ms with 1 on the loaded 2-core machine (bench/README.md).
        self._torch_threads = 1 if isinstance(self.model, (OnnxNetwork, OpenvinoNetwork)) else None
        if self._torch_threads:
            # The same for numpy's BLAS (OpenBLAS), process-wide: its idle threads spin for a while after each call
            # of the VO step, and the next network run lost a core to them (77 -> 93 ms, bench/README.md). The VO's
            # matrices are small: one BLAS thread costs it nothing measurable.
            threadpool_limits(1, user_api="blas")
        kept = [i for i, n in enumerate(class_names) if n != IGNORED_CLASS]
        self.class_names: tuple[str, ...] = tuple(class_names[i] for i in kept)
        # The classes that NMS labels boxes with: the kept ones only, so a DontCare box can neither be reported
        # nor suppress a real one.
        self._box_classes = torch.tensor(kept, device=self.device)

    @classmethod
    def from_weights(cls, path: str | os.PathLike, device: str | torch.device = "auto",
                     settings: Mapping[str, object] | None = None) -> YoloPointFrontend:
        """Load a YOLOPoint checkpoint (official .pth.tar or ours) and wrap it, with the settings it carries (official
        ones: the official inference values) and `settings` (YoloPointConfig overrides) on top: those always win."""
        model, info = load_checkpoint(path)
        config, origins = weights_config(info.inference, settings, str(info.path))
        frontend = cls(model, info.file_names, config, device)
        frontend.settings_origin = origins
        return frontend

    @property
    def backend_description(self) -> str:
        """'onnx (auto)' or 'openvino_bf16': the backend that runs the network, and whether 'auto' chose it."""
        return f"{self.backend} (auto)" if self.config.backend == "auto" else self.backend

    @property
    def descriptor_dim(self) -> int:
        return self.model.descriptor_dim

    def detect(self, images: list[np.ndarray], boxes: Sequence[bool] | None = None) -> list[Features]:
        """H×W (mono) or H×W×3 BGR uint8 images -> one Features each; same-size images share one forward pass.

        boxes: per image, whether to detect its objects (None: all). The others (a stereo pair's right image)
        go through the keypoint part of the network only and get no boxes.
        """
        wanted = [True] * len(images) if boxes is None else list(boxes)
        if len(wanted) != len(images):
            raise ConfigError(f"{len(images)} images but {len(wanted)} box flags: give one flag per image")
        groups: dict[tuple, list[int]] = {}
        for index, image in enumerate(images):
            groups.setdefault((tuple(getattr(image, "shape", ())[:2]), wanted[index]), []).append(index)
        results: list[Features | None] = [None] * len(images)
        for (_, with_boxes), indices in groups.items():
            for index, features in zip(indices, self._detect_batch([images[i] for i in indices], with_boxes),
                                       strict=True):
                results[index] = features
        return results  # type: ignore[return-value]  (every slot is filled)

    def _detect_batch(self, images: list[np.ndarray], with_boxes: bool) -> list[Features]:
        with torch.inference_mode(), _torch_threads(self._torch_threads):
            return self._run_batch(images, with_boxes)

    def _run_batch(self, images: list[np.ndarray], with_boxes: bool) -> list[Features]:
        cfg = self.config
        encodings = [frontend_encoding(image) for image in images]
        x, transforms = preprocess_batch(images, encodings, cfg.resize_mode, self.device)
        x = x.half() if self.half else x
        outputs = self.model(x) if with_boxes else self.model.keypoints(x)
        return self._features(outputs, transforms, with_boxes)

    def _features(self, outputs: dict, transforms: list[ImageTransform], with_boxes: bool) -> list[Features]:
        """The network's outputs for a batch -> one Features each, by config's post-processing."""
        cfg = self.config
        heatmap = keypoint_heatmap(outputs["semi"])
        keypoints = [(refine_keypoints(image_heatmap, keypoints_px) if cfg.subpixel else keypoints_px, scores)
                     for image_heatmap, (keypoints_px, scores)
                     in zip(heatmap, extract_keypoints(heatmap, cfg.nms_radius, cfg.detection_threshold,
                                                       cfg.remove_borders, cfg.max_keypoints,
                                                       transforms[0].valid_hw), strict=True)]
        if with_boxes:
            boxes = box_nms(outputs["objects"][0], cfg.conf_thres_box, cfg.iou_thres_box, cfg.agnostic_nms,
                            cfg.max_det, classes=self._box_classes)
        else:
            boxes = [torch.zeros((0, 6), device=heatmap.device)] * len(transforms)
        return [
            self._to_features(keypoints_px, scores, sample_descriptors(keypoints_px, dense), image_boxes, transform)
            for (keypoints_px, scores), dense, image_boxes, transform
            in zip(keypoints, outputs["desc"], boxes, transforms, strict=True)
        ]

    @staticmethod
    def _to_features(keypoints_px: torch.Tensor, scores: torch.Tensor, descriptors: torch.Tensor,
                     boxes: torch.Tensor, transform: ImageTransform) -> Features:
        return Features(
            transform.keypoints_to_original(keypoints_px).cpu().numpy().astype(np.float32),
            scores.cpu().numpy().astype(np.float32),
            descriptors.cpu().numpy().astype(np.float32),
            transform.boxes_to_original(boxes).cpu().numpy().astype(np.float32),
        )
