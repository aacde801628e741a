"""Mono scale from the camera's height above the ground (VISO2-M; Song & Chandraker, CVPR 2014): per tracked frame,
the ground plane fitted to the map points below the camera, and the scale that puts it at the known height, filtered.

The mono map is similarity-invariant (PnP, triangulation and every threshold work in pixels; no length in metres enters
after the first baseline), so scaling the map about the current camera changes no decision: the scale is applied to
the map's output (steps and points) instead, and the tracking stays the map scale's to the last bit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from yolopoint_ros.errors import ConfigError
from yolopoint_ros.geometry import rotation_vector

# Ground candidates: map points whose ray runs at least this far below the optical axis (deg; a camera 1.65 m over
# the road sees it within ~31 m) and at most this far from the image's middle column (its tangent: x/z; the road and
# the sidewalks, not the facades).
_BELOW_AXIS_DEG = 3.0
_LATERAL_TAN = 1.0
# The ground's points lie within this share of its distance from it (the sidewalks stand 0.12 m, 7 % of 1.65 m,
# above the road); a plane needs this many of them, and this share of the candidates.
_INLIER_BAND = 0.05
_MIN_GROUND_POINTS = 8
_MIN_INLIER_SHARE = 0.3
# The heights are taken along the mounting's up axis only where the optical axis is at least this far from it (deg):
# nearer, the camera sees no ground ahead.
_MIN_GROUND_VIEW_DEG = 10.0


@dataclass(frozen=True)
class GroundPlane:
    """The ground plane under the camera, `distance` from it along the ground's downward normal, in the map's unit;
    the candidates it was found among and its inliers."""

    distance: float
    candidates: int
    inliers: int


# The ground's downward normal in the frame of a camera level with it (optical axes: y down).
LEVEL_DOWN = np.array([0.0, 1.0, 0.0])


def down_axis_of_mounting(T_base_cam: np.ndarray) -> np.ndarray:
    """The ground's downward normal in the camera frame, for a camera mounted on a base whose z axis is the ground's
    normal (REP-103: base_link / base_footprint on a robot or a car that stands on it)."""
    return T_base_cam[:3, :3].T @ np.array([0.0, 0.0, -1.0])


def _ground_axes(down_cam: np.ndarray) -> np.ndarray:
    """3×3 rows: the camera's lateral, downward and forward directions level with the ground (x right, y down, z
    forward for a level camera): the optical axis with its downward part taken out, and their cross product."""
    down = down_cam / np.linalg.norm(down_cam)
    forward = np.array([0.0, 0.0, 1.0]) - down[2] * down
    forward /= np.linalg.norm(forward)
    return np.stack([np.cross(down, forward), down, forward])


def _candidates(level: np.ndarray) -> np.ndarray:
    """Indices of the finite points (lateral, down, forward coordinates level with the ground) that may lie on it:
    ahead of the camera, at least _BELOW_AXIS_DEG below the level through it and within _LATERAL_TAN of the
    straight-ahead direction."""
    finite = np.isfinite(level).all(axis=1) & (level[:, 2] > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        below = level[:, 1] / level[:, 2] > np.tan(np.radians(_BELOW_AXIS_DEG))
        central = np.abs(level[:, 0] / level[:, 2]) < _LATERAL_TAN
    return np.flatnonzero(finite & below & central)


def fit_ground_plane(points_cam: np.ndarray, down_cam: np.ndarray = LEVEL_DOWN) -> GroundPlane | None:
    """The ground plane under the camera, its normal `down_cam` (the ground's downward normal in the camera frame:
    the camera's y axis for a camera level with the road, else from its mounting, `down_axis_of_mounting`): the
    height along it that most candidates lie within the band of (a one-point RANSAC over all of them), then the
    median height of those; None without enough ground points. A plane with its own normal (three-point RANSAC
    within 10° of the down axis, refined on its inliers) measured the scale 1.7x noisier on `urban` s0 and found one
    on 8 of 296 `highway` s2 frames: ~10 ground points 8-30 m ahead do not fix a tilt (docs/experiments.md, "Mono:
    a metric scale from the camera's height")."""
    level = points_cam @ _ground_axes(down_cam).T  # lateral, down, forward
    index = _candidates(level)
    if len(index) < _MIN_GROUND_POINTS:
        return None
    heights = level[index, 1]
    support = (np.abs(heights[None, :] - heights[:, None]) <= _INLIER_BAND * heights[:, None]).sum(axis=1)
    best = heights[np.argmax(support)]
    distance = float(np.median(heights[np.abs(heights - best) <= _INLIER_BAND * best]))
    inliers = np.abs(heights - distance) <= _INLIER_BAND * distance
    count = int(inliers.sum())
    if count < _MIN_GROUND_POINTS or count < _MIN_INLIER_SHARE * len(index):
        return None
    return GroundPlane(float(np.median(heights[inliers])), len(index), count)


class GroundScale:
    """The mono map's metres per map unit from the camera's height: each accepted ground plane measures
    camera_height_m / distance, and the estimate moves toward it by `gain` in log scale (the first measurements
    averaged: gain 1/k for the k-th while that is larger; again from k = 1 after the map's scale restarted). 1 until
    the first plane."""

    def __init__(self, camera_height_m: float, gain: float):
        self.camera_height_m = camera_height_m
        self.gain = gain
        self.down_cam = LEVEL_DOWN  # the ground's downward normal in the camera frame (set_mounting)
        self.reset()

    def set_mounting(self, T_base_cam: np.ndarray) -> None:
        """Measure the heights along the z axis of the base the camera is mounted on (REP-103: the ground's normal);
        a ConfigError for a camera that sees no ground ahead (its optical axis near that normal)."""
        down = down_axis_of_mounting(T_base_cam)
        if abs(down[2]) > np.cos(np.radians(_MIN_GROUND_VIEW_DEG)):
            raise ConfigError(f"scale_source camera_height: the camera's optical axis is within "
                              f"{_MIN_GROUND_VIEW_DEG:g}° of the ground's normal (mounting rotation vector "
                              f"{np.round(rotation_vector(T_base_cam[:3, :3]), 3).tolist()} rad), so it sees no "
                              "ground ahead to take the scale from: use scale_source map, or check camera_mount_rpy")
        self.down_cam = down

    def reset(self) -> None:
        self.scale = 1.0
        self.measurements = 0

    def restart(self) -> None:
        """The map re-initialised with a new scale (its speed guessed over the lost frames): the next planes are
        averaged from the first again, the estimate kept until then."""
        self.measurements = 0

    def update(self, points_cam: np.ndarray) -> GroundPlane | None:
        """Measure on a tracked frame's map points (camera frame, the map's unit); the plane, or None."""
        plane = fit_ground_plane(points_cam, self.down_cam)
        if plane is None:
            return None
        self.measurements += 1
        gain = max(self.gain, 1.0 / self.measurements)
        measured = np.log(self.camera_height_m / plane.distance)
        self.scale = float(np.exp(np.log(self.scale) + gain * (measured - np.log(self.scale))))
        return plane
