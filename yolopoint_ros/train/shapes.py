"""Synthetic shapes with exact corner labels (MagicPoint's training set), rendered on the fly.

Every image holds one kind of primitive on a smooth background; the labels are the vertices where two
straight edges meet (ellipses and noise have none). Vertices are whole pixels, so a label is exact.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch

from yolopoint_ros.geometry import warp_points
from yolopoint_ros.train.datasets import image_to_tensor, keypoint_map, photometric_augment
from yolopoint_ros.train.homographies import (
    DEFAULT_HOMOGRAPHY,
    HomographyConfig,
    inside,
    sample_homography,
    valid_mask,
    warp_image,
)

PRIMITIVES = ("lines", "polygon", "star", "checkerboard", "cube", "ellipses", "stripes", "gaussian_noise")
MIN_CONTRAST = 50  # grey levels between a shape and what surrounds it, so every labelled corner is visible


def _background(rng: np.random.Generator, height: int, width: int) -> tuple[np.ndarray, int]:
    level = int(rng.integers(0, 256))
    # Smooth low-amplitude texture: it has no corners of its own.
    noise = cv2.GaussianBlur(rng.normal(0, 1, (height, width)).astype(np.float32), (0, 0), max(height, width) / 12)
    noise *= 5 / max(float(noise.std()), 1e-6)
    return np.clip(level + noise, 0, 255).astype(np.uint8), level


def _contrasting(rng: np.random.Generator, *others: int) -> int:
    """A grey level at least MIN_CONTRAST away from every level in `others`."""
    candidates = [v for v in range(256) if all(abs(v - o) >= MIN_CONTRAST for o in others)]
    return int(rng.choice(candidates)) if candidates else (0 if np.mean(others) > 127 else 255)


def _segments_cross(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray, clearance: float) -> bool:
    """Whether segments p and q intersect or pass within `clearance` px (sampled distance test)."""
    t = np.linspace(0, 1, 32)[:, None]
    a = p1 + t * (p2 - p1)
    b = q1 + t * (q2 - q1)
    return bool(np.min(np.linalg.norm(a[:, None] - b[None], axis=2)) < clearance)


def _lines(rng, image, level):
    h, w = image.shape
    wanted = int(rng.integers(1, 6))
    segments: list[tuple[np.ndarray, np.ndarray]] = []
    for _ in range(50):
        if len(segments) == wanted:
            break
        p1 = rng.integers([2, 2], [w - 2, h - 2]).astype(float)
        p2 = rng.integers([2, 2], [w - 2, h - 2]).astype(float)
        if np.linalg.norm(p2 - p1) < min(h, w) / 5:
            continue
        if any(_segments_cross(p1, p2, q1, q2, 6) for q1, q2 in segments):
            continue  # crossings would be unlabelled corners
        segments.append((p1, p2))
    for p1, p2 in segments:
        thickness = int(rng.integers(1, 4))
        cv2.line(image, tuple(int(v) for v in p1), tuple(int(v) for v in p2), _contrasting(rng, level), thickness)
    return [p for segment in segments for p in segment]


def _polygon_vertices(rng, centre, radius, count, max_angle_deg=150.0):
    """Vertices of a random convex polygon whose interior angles are all sharp enough to be corners."""
    for _ in range(100):
        angles = np.sort(rng.uniform(0, 2 * np.pi, count))
        radii = radius * rng.uniform(0.7, 1.0, count)
        vertices = np.rint(centre + np.stack((radii * np.cos(angles), radii * np.sin(angles)), 1))
        edges_in = vertices - np.roll(vertices, 1, axis=0)
        edges_out = np.roll(vertices, -1, axis=0) - vertices
        cross = edges_in[:, 0] * edges_out[:, 1] - edges_in[:, 1] * edges_out[:, 0]
        cosines = np.sum(-edges_in * edges_out, 1) / (
            np.linalg.norm(edges_in, axis=1) * np.linalg.norm(edges_out, axis=1) + 1e-9)
        turn_ok = np.all(cross > 0) or np.all(cross < 0)
        interior_deg = np.degrees(np.arccos(np.clip(cosines, -1, 1)))
        long_edges = np.all(np.linalg.norm(edges_out, axis=1) > max(8.0, 0.3 * radius))
        if turn_ok and long_edges and np.all(interior_deg < max_angle_deg):
            return vertices
    return None


def _polygon(rng, image, level):
    h, w = image.shape
    radius = rng.uniform(0.2, 0.45) * min(h, w)
    centre = rng.uniform([radius, radius], [w - radius, h - radius])
    vertices = _polygon_vertices(rng, centre, radius, int(rng.integers(3, 7)))
    if vertices is None:
        return []
    cv2.fillPoly(image, [vertices.astype(np.int32)], _contrasting(rng, level))
    return list(vertices)


def _star(rng, image, level):
    h, w = image.shape
    radius = rng.uniform(0.25, 0.45) * min(h, w)
    centre = np.rint(rng.uniform([radius, radius], [w - radius, h - radius]))
    count = int(rng.integers(3, 6))
    # Rays evenly spread with jitter: two rays never run almost parallel.
    angles = (np.arange(count) + rng.uniform(-0.25, 0.25, count)) * 2 * np.pi / count + rng.uniform(0, 2 * np.pi)
    radii = radius * rng.uniform(0.6, 1.0, count)
    ends = np.rint(centre + np.stack((radii * np.cos(angles), radii * np.sin(angles)), 1))
    colour, thickness = _contrasting(rng, level), int(rng.integers(1, 3))  # thicker rays blot out the centre
    for end in ends:
        cv2.line(image, (int(centre[0]), int(centre[1])), (int(end[0]), int(end[1])), colour, thickness)
    return [centre, *ends]


def _fit_into_image(rng, h, w, canonical):
    """Canonical 2-D points mapped into the image by a random rotation, shear, scale and shift; all inside."""
    angle, shear = rng.uniform(0, 2 * np.pi), rng.uniform(-0.3, 0.3)
    R = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    shape = (canonical - canonical.mean(axis=0)) @ (R @ np.array([[1, shear], [0, 1]])).T
    margin = 3
    # The largest scale that fits, then a random fraction of it.
    span = shape.max(axis=0) - shape.min(axis=0)
    scale = min((w - 2 * margin) / span[0], (h - 2 * margin) / span[1]) * rng.uniform(0.5, 0.95)
    shape = shape * scale
    low, high = margin - shape.min(axis=0), np.array([w, h]) - margin - 1 - shape.max(axis=0)
    return np.rint(shape + rng.uniform(low, np.maximum(low, high)))


def _checkerboard(rng, image, level):
    h, w = image.shape
    rows, cols = int(rng.integers(2, 6)), int(rng.integers(2, 6))
    grid = np.stack(np.meshgrid(np.arange(cols + 1), np.arange(rows + 1)), -1).astype(float)
    grid_px = _fit_into_image(rng, h, w, grid.reshape(-1, 2)).reshape(grid.shape)
    dark = _contrasting(rng, level)
    light = _contrasting(rng, level, dark)
    for r in range(rows):
        for c in range(cols):
            cell = grid_px[[r, r, r + 1, r + 1], [c, c + 1, c + 1, c]].astype(np.int32)
            cv2.fillPoly(image, [cell], dark if (r + c) % 2 else light)
    return list(grid_px.reshape(-1, 2))


def _cube(rng, image, level):
    h, w = image.shape
    vertices = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) - 0.5
    faces = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    # Rotations that show three faces; the camera looks along +z (orthographic).
    a, b, c = rng.uniform(0.35, 1.2), rng.uniform(0.35, 1.2), rng.uniform(0, 2 * np.pi)
    Rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    Ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    Rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    rotated = vertices @ (Rz @ Ry @ Rx).T
    scale = rng.uniform(0.35, 0.5) * min(h, w)
    centre = rng.uniform([0.4 * w, 0.4 * h], [0.6 * w, 0.6 * h])
    projected = np.rint(rotated[:, :2] * scale + centre)
    shades: list[int] = [level]
    visible: set[int] = set()
    for face in faces:
        outward = rotated[list(face)].mean(axis=0)
        if outward[2] >= -1e-6:  # faces pointing away from the camera (+z) are hidden
            continue
        shade = _contrasting(rng, *shades)
        shades.append(shade)
        cv2.fillPoly(image, [projected[list(face)].astype(np.int32)], shade)
        visible.update(face)
    return [projected[i] for i in sorted(visible)]


def _ellipses(rng, image, level):
    h, w = image.shape
    wanted = int(rng.integers(1, 5))
    placed: list[tuple[np.ndarray, float]] = []
    for _ in range(30):
        if len(placed) == wanted:
            break
        axes = rng.uniform(0.06, 0.25, 2) * min(h, w)
        centre = rng.uniform(axes.max(), [w - axes.max(), h - axes.max()])
        if any(np.linalg.norm(centre - c) < r + axes.max() + 3 for c, r in placed):
            continue  # ellipses that touched would make corners where they meet
        placed.append((centre, float(axes.max())))
        cv2.ellipse(image, (int(centre[0]), int(centre[1])), (int(axes[0]), int(axes[1])),
                    rng.uniform(0, 180), 0, 360, _contrasting(rng, level), -1)
    return []


def _stripes(rng, image, level):
    h, w = image.shape
    count = int(rng.integers(2, 6))
    length = 2 * count * rng.uniform(0.7, 1.5)
    stripes = np.array([[[2 * k, 0], [2 * k + 1, 0], [2 * k + 1, length], [2 * k, length]] for k in range(count)])
    quads = _fit_into_image(rng, h, w, stripes.reshape(-1, 2)).reshape(stripes.shape)
    colour = _contrasting(rng, level)
    for quad in quads:
        cv2.fillPoly(image, [quad.astype(np.int32)], colour)
    return list(quads.reshape(-1, 2))


def _gaussian_noise(rng, image, level):
    image[:] = np.clip(rng.normal(rng.uniform(60, 200), rng.uniform(20, 60), image.shape), 0, 255).astype(np.uint8)
    return []


_RENDERERS = {"lines": _lines, "polygon": _polygon, "star": _star, "checkerboard": _checkerboard,
              "cube": _cube, "ellipses": _ellipses, "stripes": _stripes, "gaussian_noise": _gaussian_noise}


def render_shapes(rng: np.random.Generator, height: int, width: int,
                  primitive: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One synthetic image: H×W uint8 and its corners, K×2 float32 (u, v) pixels inside the image."""
    if primitive is None:
        primitive = PRIMITIVES[int(rng.integers(len(PRIMITIVES)))]
    if primitive not in _RENDERERS:
        raise ValueError(f"unknown shapes primitive {primitive!r}: choose one of {', '.join(PRIMITIVES)}")
    image, level = _background(rng, height, width)
    corners = _RENDERERS[primitive](rng, image, level)
    points = np.array(corners, np.float32).reshape(-1, 2)
    return image, points[inside(points, height, width)]


class ShapesDataset(torch.utils.data.Dataset):
    """Endless synthetic shapes, item i drawn from seed (seed, i), with homographic + photometric augmentation.

    Items: `image` 3×H×W float in [0,1] (grey in all three BGR channels), `keypoint_map` H×W {0,1},
    `valid_mask` H×W {0,1} (pixels that came from inside the rendered image).
    """

    def __init__(self, height: int, width: int, seed: int = 0, length: int = 10**9,
                 homography: HomographyConfig | None = DEFAULT_HOMOGRAPHY, photometric: bool = True):
        self.height, self.width, self.seed, self.length = height, width, seed, length
        self.homography, self.photometric = homography, photometric

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.seed, index])
        hw = (self.height, self.width)
        image, points = render_shapes(rng, *hw)
        mask = np.ones(hw, np.uint8)
        if self.homography is not None:
            H = sample_homography(rng, *hw, self.homography)
            image = warp_image(image, H, hw)
            mask = valid_mask(hw, H, hw, erode_px=2)
            points = warp_points(points, H)
            points = points[inside(points, *hw)]
        if self.photometric:
            image = photometric_augment(rng, image)
        return {"image": image_to_tensor(image), "keypoint_map": keypoint_map(points, hw),
                "valid_mask": torch.from_numpy(mask.astype(np.float32))}
