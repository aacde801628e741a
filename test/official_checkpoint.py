"""Checkpoint files in the official YOLOPoint layout, as the official training code writes them: no `inference`
entry, and the training config's keypoint values (0.015, NMS 4), which are not the inference ones."""

from pathlib import Path

import torch

from yolopoint_ros.model import YOLOPoint


def write_official_checkpoint(path: Path, model: YOLOPoint, names: list[str] | tuple[str, ...],
                              **training_state: object) -> Path:
    """`model` saved at `path` as an official checkpoint; `training_state` adds epoch, optimizer state..."""
    names = list(names)
    config = {"model": {"name": "YOLOPoint", "version": model.variant,
                        "superpoint": {"detection_threshold": 0.015, "nms": 4}}, "names": names}
    torch.save({"model_state_dict": model.state_dict(), "names": names, "version": model.variant,
                "model_name": "YOLOPoint", "config": config, **training_state}, path)
    return path
