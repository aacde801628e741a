"""Random homographies (SuperPoint style) and the warping of points, images and valid-pixel masks by them.

A homography H_b_a maps pixel (u, v) of image a to image b; pixel centres sit at integer coordinates, as in
OpenCV's warpPerspective, so warping an image and warping its points agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class HomographyConfig:
    """How far a random homography may move the image: a patch of the image is stretched onto the output.

    patch_ratio: patch side / image side before scaling; perspective: corner displacement as a fraction of
    the patch; scale and rotation about the patch centre; the patch always stays inside the image, so every
    output pixel has a source pixel.
    """

    patch_ratio: float = 0.85
    perspective: float = 0.2
    scale_range: tuple[float, float] = (0.8, 1.15)
    max_rotation_deg: float = 25.0
    translation: bool = True


DEFAULT_HOMOGRAPHY = HomographyConfig()


def sample_homography(rng: np.random.Generator, height: int, width: int,
                      config: HomographyConfig = DEFAULT_HOMOGRAPHY, attempts: int = 50) -> np.ndarray:
    """A random 3×3 H_warped_image that maps an image of height×width onto an output of the same size."""
    margin = (1.0 - config.patch_ratio) / 2.0
    base = np.array([[margin, margin], [margin, 1 - margin], [1 - margin, 1 - margin], [1 - margin, margin]])
    patch = base
    for _ in range(attempts):
        corners = base.copy()
        shift = config.perspective * config.patch_ratio
        # SuperPoint's perspective: the left and right edges shrink or grow independently.
        dy_left, dy_right = rng.uniform(-shift, shift, 2)
        dx = rng.uniform(-shift, shift) / 2
        corners += np.array([[dx, dy_left], [-dx, -dy_left], [dx, -dy_right], [-dx, dy_right]])
        centre = corners.mean(axis=0)
        corners = (corners - centre) * rng.uniform(*config.scale_range) + centre
        angle = math.radians(rng.uniform(-config.max_rotation_deg, config.max_rotation_deg))
        rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
        # Rotation in pixel units, so that a non-square image is not sheared.
        aspect = np.array([width, height], dtype=float)
        corners = ((corners - centre) * aspect) @ rotation.T / aspect + centre
        if config.translation:
            low, high = -corners.min(axis=0), 1 - corners.max(axis=0)
            if np.all(low <= high):
                corners = corners + rng.uniform(np.minimum(low, high), np.maximum(low, high))
        if np.all(corners >= 0) and np.all(corners <= 1):
            patch = corners
            break
    size = np.array([width - 1, height - 1], dtype=float)
    source = (patch * size).astype(np.float32)
    target = (np.array([[0, 0], [0, 1], [1, 1], [1, 0]]) * size).astype(np.float32)
    return cv2.getPerspectiveTransform(source, target).astype(np.float64)


def inside(points_px: np.ndarray, height: int, width: int) -> np.ndarray:
    """Boolean mask of the points whose nearest pixel lies in a height×width image."""
    rounded = np.rint(points_px)
    return (rounded[:, 0] >= 0) & (rounded[:, 0] <= width - 1) & (rounded[:, 1] >= 0) & (rounded[:, 1] <= height - 1)


def warp_image(image: np.ndarray, H: np.ndarray, out_hw: tuple[int, int],
               interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """The image seen through H (output pixel p takes the input at H⁻¹ p); outside pixels are 0."""
    return cv2.warpPerspective(image, H, (out_hw[1], out_hw[0]), flags=interpolation,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def valid_mask(in_hw: tuple[int, int], H: np.ndarray, out_hw: tuple[int, int], erode_px: int = 0) -> np.ndarray:
    """uint8 out_hw mask, 1 where the warped pixel comes from inside the input image, eroded by erode_px."""
    return erode_mask(warp_image(np.ones(in_hw, np.uint8), H, out_hw, cv2.INTER_NEAREST), erode_px)


def erode_mask(mask: np.ndarray, erode_px: int) -> np.ndarray:
    """uint8 mask with every 0 grown by erode_px (a (2r+1)² square); the image border counts as valid."""
    if erode_px <= 0:
        return mask
    return cv2.erode(mask, np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8), borderValue=1)
