"""HPatches-format folders made up from images: i_* sequences (photometric changes, identity homography) and
v_* sequences (random perspective homographies), deterministic for a seed.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.data.image_file import read_image_file, write_image_file
from yolopoint_ros.errors import ConfigError, DatasetError
from yolopoint_ros.eval.hpatches import IMAGES_PER_SEQUENCE, inside
from yolopoint_ros.geometry import warp_points

# Image 1 is the centre of a canvas CANVAS_SCALE times its size, so a warped view still has content everywhere.
CANVAS_SCALE = 2


def procedural_texture(shape_hw: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A BGR uint8 image of smooth shading, filled polygons, ellipses, lines and small checkers: corners and
    blobs at many scales, so every detector finds points, and no repeated pattern that makes matching trivial."""
    height, width = shape_hw
    low = rng.uniform(0, 255, (max(height // 64, 2), max(width // 64, 2), 3)).astype(np.float32)
    canvas = cv2.resize(low, (width, height), interpolation=cv2.INTER_CUBIC)
    area_scale = np.sqrt(height * width)
    for _ in range(int(area_scale / 4)):
        colour = tuple(float(c) for c in rng.uniform(0, 255, 3))
        kind = rng.integers(4)
        centre = rng.uniform((0, 0), (width, height))
        size = area_scale * rng.uniform(0.01, 0.08)
        if kind == 0:
            angles = np.sort(rng.uniform(0, 2 * np.pi, rng.integers(3, 7)))
            radii = size * rng.uniform(0.5, 1.5, len(angles))
            polygon = centre + np.stack((np.cos(angles), np.sin(angles)), 1) * radii[:, None]
            cv2.fillPoly(canvas, [polygon.astype(np.int32)], colour, cv2.LINE_AA)
        elif kind == 1:
            axes = (int(size), int(size * rng.uniform(0.3, 1.0)))
            cv2.ellipse(canvas, tuple(centre.astype(int)), axes, float(rng.uniform(0, 180)), 0, 360, colour, -1,
                        cv2.LINE_AA)
        elif kind == 2:
            end = centre + rng.normal(0, size * 2, 2)
            cv2.line(canvas, tuple(centre.astype(int)), tuple(end.astype(int)), colour,
                     int(rng.integers(1, 5)), cv2.LINE_AA)
        else:
            cell = int(rng.integers(3, 9))
            x0, y0 = centre.astype(int)
            rows, cols = rng.integers(2, 6, 2)
            for r in range(rows):
                for c in range(cols):
                    if (r + c) % 2 == 0:
                        top_left = (x0 + c * cell, y0 + r * cell)
                        cv2.rectangle(canvas, top_left, (top_left[0] + cell, top_left[1] + cell), colour, -1)
    canvas = cv2.GaussianBlur(canvas, (0, 0), 0.7)
    return np.clip(canvas, 0, 255).astype(np.uint8)


def photometric_change(image: np.ndarray, strength: float, rng: np.random.Generator) -> np.ndarray:
    """`image` under other light: gamma, gain with a colour cast, smooth shading, sensor noise; strength in [0, 1]."""
    height, width = image.shape[:2]
    x = image.astype(np.float32) / 255.0
    x = x ** np.exp(rng.uniform(-1, 1) * 0.5 * strength)
    gain = np.exp(rng.uniform(-1, 1) * 0.6 * strength) * np.exp(rng.uniform(-1, 1, 3) * 0.1 * strength)
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    direction = rng.normal(size=2)
    ramp = (direction[0] * (u / width - 0.5) + direction[1] * (v / height - 0.5)) / np.linalg.norm(direction)
    blob_u, blob_v = rng.uniform(0, 1, 2)
    blob = np.exp(-((u / width - blob_u) ** 2 + (v / height - blob_v) ** 2) / 0.08)
    shading = np.clip(1.0 + strength * (0.8 * ramp + rng.uniform(-0.5, 0.5) * blob), 0.2, 2.0)
    x = x * gain[None, None, :] * shading[:, :, None]
    x = x + rng.normal(0.0, (1.0 + 4.0 * strength) / 255.0, x.shape)
    return np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _shared_fraction(H: np.ndarray, shape_hw: tuple[int, int]) -> float:
    v, u = np.mgrid[0:shape_hw[0]:8, 0:shape_hw[1]:8]
    return float(inside(warp_points(np.stack((u.ravel(), v.ravel()), 1).astype(np.float64), H), shape_hw).mean())


def random_homography(shape_hw: tuple[int, int], strength: float, rng: np.random.Generator,
                      min_shared: float = 0.4) -> np.ndarray:
    """A plausible 3×3 H (image 1 -> image k): rotation, scale, shift and corner perspective that grow with
    strength in [0, 1]; image k seen through H stays inside the canvas and shares >= min_shared of image 1."""
    height, width = shape_hw
    corners = np.array([[0, 0], [width, 0], [width, height], [0, height]], np.float64)
    centre = np.array([width / 2, height / 2])
    margin = (CANVAS_SCALE - 1) / 2  # canvas extends this many image sizes beyond each side of image 1
    for attempt in range(50):
        t = strength * 0.95 ** attempt
        angle = np.deg2rad(rng.uniform(-1, 1) * 30.0 * t)
        scale = np.exp(rng.uniform(-1, 1) * 0.35 * t)
        R = scale * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        shift = rng.uniform(-1, 1, 2) * 0.1 * t * np.array([width, height])
        perspective = rng.uniform(-1, 1, (4, 2)) * 0.15 * t * np.array([width, height])
        target = centre + (corners - centre) @ R.T + shift + perspective
        H = cv2.getPerspectiveTransform(corners.astype(np.float32), target.astype(np.float32))
        seen = warp_points(corners, np.linalg.inv(H))
        within_canvas = np.all(seen >= -margin * np.array([width, height])) and np.all(
            seen <= (1 + margin) * np.array([width, height]))
        if within_canvas and np.linalg.det(H[:2, :2]) > 0 and _shared_fraction(H, shape_hw) >= min_shared:
            return H / H[2, 2]
    raise ConfigError(f"random_homography: no homography shares {min_shared:.0%} of a {width}x{height} image "
                      "within the canvas: lower min_shared")


def _canvas_from_source(source: np.ndarray, canvas_hw: tuple[int, int]) -> np.ndarray:
    """The source scaled to cover canvas_hw (aspect kept) and centre-cropped; mono becomes BGR."""
    if source.ndim == 2:
        source = cv2.cvtColor(source, cv2.COLOR_GRAY2BGR)
    height, width = canvas_hw
    scale = max(height / source.shape[0], width / source.shape[1])
    size = (max(width, round(source.shape[1] * scale)), max(height, round(source.shape[0] * scale)))
    resized = cv2.resize(source, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC)
    top, left = (resized.shape[0] - height) // 2, (resized.shape[1] - width) // 2
    return resized[top:top + height, left:left + width]


def _read_source(source: np.ndarray | str | os.PathLike) -> np.ndarray:
    if isinstance(source, np.ndarray):
        image = source
    else:
        image = read_image_file(source, cv2.IMREAD_COLOR)
        if image is None:
            raise DatasetError(f"source image {source} cannot be read: pass a PNG/JPEG/PPM file or a uint8 array")
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or min(image.shape[:2]) < 16:
        raise DatasetError(f"source image of dtype {image.dtype} shape {image.shape}: use H×W or H×W×3 uint8, "
                           "at least 16 px a side")
    return image


def make_sequence(canvas: np.ndarray, viewpoint: bool, rng: np.random.Generator,
                  ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Six images and the five H_1_k of one sequence cut from a canvas CANVAS_SCALE times the image size."""
    height, width = canvas.shape[0] // CANVAS_SCALE, canvas.shape[1] // CANVAS_SCALE
    offset = np.array([[1, 0, -(canvas.shape[1] - width) / 2], [0, 1, -(canvas.shape[0] - height) / 2], [0, 0, 1]])
    first = cv2.warpPerspective(canvas, offset, (width, height), flags=cv2.INTER_LINEAR)
    images, homographies = [first], []
    for k in range(2, IMAGES_PER_SEQUENCE + 1):
        strength = (k - 1) / (IMAGES_PER_SEQUENCE - 1)
        if viewpoint:
            H = random_homography((height, width), strength, rng)
            images.append(cv2.warpPerspective(canvas, H @ offset, (width, height), flags=cv2.INTER_LINEAR))
        else:
            H = np.eye(3)
            images.append(photometric_change(first, strength, rng))
        homographies.append(H)
    return images, homographies


def make_hpatches_like(out_dir: str | os.PathLike, num_sequences: int, seed: int = 0,
                       source_images: Sequence[np.ndarray | str | os.PathLike] | None = None,
                       image_hw: tuple[int, int] = (480, 640)) -> list[Path]:
    """Write an HPatches-format folder: out_dir/{i,v}_synth_NNN/{1..6}.ppm and H_1_2 .. H_1_6 (text, 3×3).

    Sequences alternate i_ (photometric changes, identity H) and v_ (perspective H) starting with i_. Each
    is cut from a procedural texture, or from source_images[j % len] when given. The same seed gives the
    same bytes. The folder appears complete or not at all. Returns the sequence folders.
    """
    if num_sequences < 1:
        raise ConfigError(f"num_sequences={num_sequences}: ask for at least 1 sequence")
    if min(image_hw) < 32:
        raise ConfigError(f"image_hw={image_hw}: images must be at least 32 px a side")
    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise DatasetError(f"{out_dir} already exists and is not an empty folder: choose a new path or remove it")
    sources = [_read_source(s) for s in source_images] if source_images else []
    canvas_hw = (image_hw[0] * CANVAS_SCALE, image_hw[1] * CANVAS_SCALE)
    names = []
    with atomic_path(out_dir) as tmp:
        tmp.mkdir()
        for index in range(num_sequences):
            rng = np.random.default_rng((seed, index))
            viewpoint = index % 2 == 1
            canvas = (_canvas_from_source(sources[index % len(sources)], canvas_hw) if sources
                      else procedural_texture(canvas_hw, rng))
            images, homographies = make_sequence(canvas, viewpoint, rng)
            name = f"{'v' if viewpoint else 'i'}_synth_{index:03d}"
            folder = tmp / name
            folder.mkdir()
            for k, image in enumerate(images, start=1):
                write_image_file(folder / f"{k}.ppm", image)
            for k, H in enumerate(homographies, start=2):
                np.savetxt(folder / f"H_1_{k}", H, fmt="%.12g")
            names.append(name)
    return [out_dir / name for name in names]
