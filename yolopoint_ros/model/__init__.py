"""The YOLOPoint network and its checkpoint I/O (official .pth.tar layout)."""

from yolopoint_ros.model.checkpoint import CheckpointInfo, load_checkpoint, save_checkpoint
from yolopoint_ros.model.network import VARIANTS, YOLOPoint, build_model

__all__ = ["VARIANTS", "CheckpointInfo", "YOLOPoint", "build_model", "load_checkpoint", "save_checkpoint"]
