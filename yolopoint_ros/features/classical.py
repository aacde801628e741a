"""Classical frontends: ORB (grid-bucketed, binary descriptors) and SIFT (RootSIFT, float descriptors)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from yolopoint_ros.errors import ConfigError, InputError
from yolopoint_ros.features.base import Features


def to_gray(image: np.ndarray) -> np.ndarray:
    """H×W uint8 from a mono or BGR uint8 image; anything else raises InputError naming the fix."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.size == 0:
        raise InputError(f"image must be a non-empty uint8 array (mono8 or bgr8), got "
                         f"{getattr(image, 'dtype', type(image))} {getattr(image, 'shape', '')}")
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim == 3 and image.shape[2] == 1:
        return image[:, :, 0]
    raise InputError(f"image of shape {image.shape} is neither H×W mono nor H×W×3 BGR; convert it first")


def _responses(keypoints: tuple) -> np.ndarray:
    # cv2.KeyPoint is an opaque binding object: one pass to read the scores is the only way out.
    return np.fromiter((k.response for k in keypoints), np.float32, len(keypoints))


def bucket_select(keypoints_px: np.ndarray, scores: np.ndarray, image_shape: tuple[int, int],
                  grid_rows: int, grid_cols: int, num_features: int) -> np.ndarray:
    """Indices of at most num_features keypoints taken round-robin over a grid: every cell's strongest,
    then every cell's second strongest, and so on (strongest first within a round). Keeps keypoints
    spread over the image instead of piled on one texture, and still fills the budget."""
    if len(scores) == 0:
        return np.zeros(0, np.int64)
    height, width = image_shape
    rows = np.clip((keypoints_px[:, 1] * grid_rows / height).astype(np.int64), 0, grid_rows - 1)
    cols = np.clip((keypoints_px[:, 0] * grid_cols / width).astype(np.int64), 0, grid_cols - 1)
    cell = rows * grid_cols + cols
    by_cell = np.lexsort((-scores, cell))  # by cell, strongest first inside a cell
    sorted_cells = cell[by_cell]
    rank_in_cell = np.empty(len(scores), np.int64)
    rank_in_cell[by_cell] = np.arange(len(by_cell)) - np.searchsorted(sorted_cells, sorted_cells, side="left")
    round_robin = np.lexsort((-scores, rank_in_cell))
    return np.sort(round_robin[:num_features])


class OrbFrontend:
    """ORB keypoints bucketed on a grid, with 256-bit descriptors packed in 32 uint8 (binary=True).

    ORB is asked for `oversample` × num_features candidates (low FAST threshold), then num_features are
    taken round-robin over a grid_rows × grid_cols grid (bucket_select): on street images this spreads
    keypoints over road, facades and far structure, which PnP needs.
    """

    name = "orb"
    class_names: tuple[str, ...] = ()

    def __init__(self, num_features: int = 2000, grid_rows: int = 8, grid_cols: int = 24, oversample: float = 4.0,
                 fast_threshold: int = 10, scale_factor: float = 1.2, num_levels: int = 8):
        if num_features < 1 or grid_rows < 1 or grid_cols < 1 or oversample < 1.0:
            raise ConfigError(
                f"OrbFrontend: num_features={num_features}, grid {grid_rows}x{grid_cols}, oversample={oversample} "
                "must all be >= 1"
            )
        self.num_features = num_features
        self.grid_rows = grid_rows
        self.grid_cols = grid_cols
        self._orb = cv2.ORB_create(nfeatures=int(num_features * oversample), scaleFactor=scale_factor,
                                   nlevels=num_levels, fastThreshold=fast_threshold)

    def detect(self, images: list[np.ndarray], boxes: Sequence[bool] | None = None) -> list[Features]:
        return [self._detect_one(to_gray(image)) for image in images]

    def _detect_one(self, gray: np.ndarray) -> Features:
        keypoints, descriptors = self._orb.detectAndCompute(gray, None)
        if descriptors is None or len(keypoints) == 0:
            return Features.empty(32, binary=True)
        keypoints_px = cv2.KeyPoint_convert(keypoints).astype(np.float32).reshape(-1, 2)
        scores = _responses(keypoints)
        keep = bucket_select(keypoints_px, scores, gray.shape, self.grid_rows, self.grid_cols, self.num_features)
        return Features(keypoints_px[keep], scores[keep], descriptors[keep], np.zeros((0, 6), np.float32), True)


class SiftFrontend:
    """SIFT keypoints with RootSIFT descriptors (L1-normalise, square root: unit L2 rows, binary=False),
    so the L2 mutual-NN matching of the VO engine applies unchanged."""

    name = "sift"
    class_names: tuple[str, ...] = ()

    def __init__(self, num_features: int = 2000, contrast_threshold: float = 0.02, edge_threshold: float = 10.0):
        if num_features < 1:
            raise ConfigError(f"SiftFrontend: num_features={num_features} must be >= 1")
        self._sift = cv2.SIFT_create(nfeatures=num_features, contrastThreshold=contrast_threshold,
                                     edgeThreshold=edge_threshold)

    def detect(self, images: list[np.ndarray], boxes: Sequence[bool] | None = None) -> list[Features]:
        return [self._detect_one(to_gray(image)) for image in images]

    def _detect_one(self, gray: np.ndarray) -> Features:
        keypoints, descriptors = self._sift.detectAndCompute(gray, None)
        if descriptors is None or len(keypoints) == 0:
            return Features.empty(128)
        keypoints_px = cv2.KeyPoint_convert(keypoints).astype(np.float32).reshape(-1, 2)
        descriptors = descriptors.astype(np.float32)
        descriptors /= np.maximum(descriptors.sum(axis=1, keepdims=True), 1e-12)
        descriptors = np.sqrt(descriptors)
        return Features(keypoints_px, _responses(keypoints), descriptors, np.zeros((0, 6), np.float32), False)
