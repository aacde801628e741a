"""Mono scale from the camera's height above the ground (VISO2-M; Song & Chandraker, CVPR 2014): per tracked frame,
the ground plane fitted to the map points below the camera, and the scale that puts it at the known height, filtered.

The mono map is similar-invariant (PnP, triangulation and every threshold work in pixels; no length in metres enters
after the first baseline), so scaling the map about the current camera changes no decision: the scale is applied to
the map's output (steps and points) instead, and the tracking stays the map scale's to the last bit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Ground candidates: map points whose ray runs at least this far below the optical axis (deg; a camera 1.65 m over
# the road sees it within ~19 m) and at most this far from the image's middle column (its tangent: x/z; the road and
# the sidewalks, not the facades).
_BELOW_AXIS_DEG = 5.0
_LATERAL_TAN = 1.0
# RANSAC over three-point planes: hypotheses, the normal's largest angle from the camera's down axis (deg), the
# inlier band as a share of the plane's distance (the sidewalks stand 0.12 m, 7 % of 1.65 m, above the road).
_RANSAC_HYPOTHESES = 100
_MAX_TILT_DEG = 10.0
_INLIER_BAND = 0.03
# A fit needs this many inliers, and this share of the candidates.
_MIN_GROUND_POINTS = 10
_MIN_INLIER_SHARE = 0.3


@dataclass(frozen=True)
class GroundPlane:
    """The ground plane in the camera frame: n·X = distance (n unit, towards the ground), in the map's unit; the
    candidates it was fitted to and its inliers."""

    normal: np.ndarray
    distance: float
    candidates: int
    inliers: int


def ground_candidates(points_cam: np.ndarray) -> np.ndarray:
    """Indices of the finite points (camera frame, y down, z forward) that may lie on the ground."""
    finite = np.isfinite(points_cam).all(axis=1) & (points_cam[:, 2] > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        below = points_cam[:, 1] / points_cam[:, 2] > np.tan(np.radians(_BELOW_AXIS_DEG))
        central = np.abs(points_cam[:, 0] / points_cam[:, 2]) < _LATERAL_TAN
    return np.flatnonzero(finite & below & central)


def fit_ground_plane(points_cam: np.ndarray) -> GroundPlane | None:
    """The ground plane of the points below the camera by RANSAC (fixed seed: the same points give the same plane),
    refined on its inliers by least squares; None without enough ground points or with a bad fit."""
    index = ground_candidates(points_cam)
    if len(index) < _MIN_GROUND_POINTS:
        return None
    points = points_cam[index]
    rng = np.random.default_rng(0)
    samples = np.stack([rng.choice(len(points), 3, replace=False) for _ in range(_RANSAC_HYPOTHESES)])
    a, b, c = points[samples[:, 0]], points[samples[:, 1]], points[samples[:, 2]]
    normals = np.cross(b - a, c - a)
    lengths = np.linalg.norm(normals, axis=1)
    valid = lengths > 0
    normals[valid] /= lengths[valid, None]
    normals *= np.where(normals[:, 1] < 0, -1.0, 1.0)[:, None]  # towards the ground (camera y down)
    distances = np.einsum("hi,hi->h", normals, a)
    cos_tilt = np.cos(np.radians(_MAX_TILT_DEG))
    valid &= (normals[:, 1] >= cos_tilt) & (distances > 0)
    if not valid.any():
        return None
    residuals = np.abs(points @ normals[valid].T - distances[valid])  # points × hypotheses
    counts = (residuals <= _INLIER_BAND * distances[valid]).sum(axis=0)
    best = int(np.argmax(counts))
    normal, distance = normals[valid][best], float(distances[valid][best])
    for _ in range(2):  # least squares on the inliers, then its own inliers again
        inliers = np.abs(points @ normal - distance) <= _INLIER_BAND * distance
        if inliers.sum() < 3:
            return None
        centroid = points[inliers].mean(axis=0)
        refined = np.linalg.svd(points[inliers] - centroid)[2][2]
        refined = refined if refined[1] > 0 else -refined
        if refined[1] < cos_tilt:
            break  # keep the hypothesis's normal: the inliers alone do not fix the tilt
        normal, distance = refined, float(refined @ centroid)
    inliers = np.abs(points @ normal - distance) <= _INLIER_BAND * distance
    count = int(inliers.sum())
    if count < _MIN_GROUND_POINTS or count < _MIN_INLIER_SHARE * len(points) or distance <= 0:
        return None
    return GroundPlane(normal, distance, len(points), count)


class GroundScale:
    """The mono map's metres per map unit from the camera's height: each accepted ground plane measures
    camera_height_m / distance, and the estimate moves toward it by `gain` in log scale (the first measurements
    averaged: gain 1/k for the k-th while that is larger). 1 until the first plane."""

    def __init__(self, camera_height_m: float, gain: float):
        self.camera_height_m = camera_height_m
        self.gain = gain
        self.reset()

    def reset(self) -> None:
        self.scale = 1.0
        self.measurements = 0

    def update(self, points_cam: np.ndarray) -> GroundPlane | None:
        """Measure on a tracked frame's map points (camera frame, the map's unit); the plane, or None."""
        plane = fit_ground_plane(points_cam)
        if plane is None:
            return None
        self.measurements += 1
        gain = max(self.gain, 1.0 / self.measurements)
        measured = np.log(self.camera_height_m / plane.distance)
        self.scale = float(np.exp(np.log(self.scale) + gain * (measured - np.log(self.scale))))
        return plane
