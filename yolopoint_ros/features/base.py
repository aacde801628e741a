"""What every frontend returns (`Features`) and the interface it implements (`Frontend`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

# Columns of Features.boxes.
BOX_COLUMNS = ("x_min", "y_min", "x_max", "y_max", "score", "class_id")


@dataclass(frozen=True)
class Features:
    """Keypoints, descriptors and object boxes of one image, in original-image pixels.

    keypoints_px: N×2 float32 (u, v); scores: N float32; descriptors: N×D, float32 unit-norm rows
    (binary=False) or uint8 packed bits (binary=True, e.g. ORB); boxes: M×6 float32, columns BOX_COLUMNS.
    """

    keypoints_px: np.ndarray
    scores: np.ndarray
    descriptors: np.ndarray
    boxes: np.ndarray
    binary: bool = False

    def __post_init__(self) -> None:
        n = len(self.keypoints_px)
        if self.keypoints_px.shape != (n, 2) or self.scores.shape != (n,) or len(self.descriptors) != n:
            raise ValueError(
                f"Features: inconsistent shapes keypoints {self.keypoints_px.shape}, "
                f"scores {self.scores.shape}, descriptors {self.descriptors.shape}"
            )
        if self.boxes.ndim != 2 or self.boxes.shape[1] != len(BOX_COLUMNS):
            raise ValueError(f"Features: boxes must be M×6, got {self.boxes.shape}")

    def __len__(self) -> int:
        return len(self.keypoints_px)

    @property
    def descriptor_dim(self) -> int:
        return int(self.descriptors.shape[1]) if self.descriptors.ndim == 2 else 0

    def subset(self, keep: np.ndarray) -> Features:
        """The same image's features restricted to a boolean mask or index array over keypoints."""
        return Features(self.keypoints_px[keep], self.scores[keep], self.descriptors[keep], self.boxes,
                        self.binary)

    def joined(self, other: Features) -> Features:
        """These keypoints followed by `other`'s (of the same image, or of images with the same frontend); the
        boxes are these'."""
        return Features(np.concatenate([self.keypoints_px, other.keypoints_px]),
                        np.concatenate([self.scores, other.scores]),
                        np.concatenate([self.descriptors, other.descriptors]), self.boxes, self.binary)

    @staticmethod
    def empty(descriptor_dim: int, binary: bool = False) -> Features:
        dtype = np.uint8 if binary else np.float32
        return Features(np.zeros((0, 2), np.float32), np.zeros(0, np.float32),
                        np.zeros((0, descriptor_dim), dtype), np.zeros((0, 6), np.float32), binary)


class Frontend(Protocol):
    """Turns images into Features. Images are H×W uint8 (mono) or H×W×3 uint8 in BGR order.

    `detect` takes a batch (a stereo pair goes through in one call) and returns one Features per image;
    `boxes` says per image whether its objects are wanted (None: all), so a frontend may skip detection
    for the others (a stereo pair's right image). Keypoint-only frontends ignore it.
    """

    name: str
    class_names: tuple[str, ...]  # index = class_id of Features.boxes; empty for keypoint-only frontends

    def detect(self, images: list[np.ndarray], boxes: Sequence[bool] | None = None) -> list[Features]: ...
