"""A map of static landmarks from tracked 3-D keypoints: every observation in the map frame, the per-track
median as the map point, and the spread (how far observations lie from their track's median)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAP_POINT_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("track_id", "<i4"),
                            ("observations", "<u4")])


@dataclass(frozen=True)
class MapPoints:
    """One row per track: its id, the per-axis median of its observations (map frame, m), their count."""

    track_ids: np.ndarray  # (M,) int
    points: np.ndarray  # (M, 3)
    observations: np.ndarray  # (M,) int
    spread_m: np.ndarray  # distances of each observation of a track seen >= 2 times from that track's point

    def as_vertices(self) -> np.ndarray:
        """MAP_POINT_DTYPE rows (x, y, z, track_id, observations), e.g. for a PLY."""
        vertices = np.empty(len(self.track_ids), MAP_POINT_DTYPE)
        vertices["x"], vertices["y"], vertices["z"] = self.points.T
        vertices["track_id"], vertices["observations"] = self.track_ids, self.observations
        return vertices


class LandmarkMap:
    """Accumulates observations of tracked points (camera frame) through T_map_camera, and the camera path."""

    def __init__(self) -> None:
        self._track_ids: list[np.ndarray] = []
        self._points: list[np.ndarray] = []
        self.trajectory: list[tuple[int, np.ndarray]] = []  # (stamp_ns, camera origin in the map frame)

    def add(self, stamp_ns: int, T_map_camera: np.ndarray, track_ids: np.ndarray, points_camera: np.ndarray) -> None:
        """One cloud: N track ids and N×3 points in the camera frame, seen at stamp_ns from T_map_camera."""
        points_camera = np.asarray(points_camera, dtype=float).reshape(-1, 3)
        finite = np.all(np.isfinite(points_camera), axis=1)
        self._track_ids.append(np.asarray(track_ids, dtype=np.int64)[finite])
        self._points.append(points_camera[finite] @ T_map_camera[:3, :3].T + T_map_camera[:3, 3])
        self.trajectory.append((int(stamp_ns), T_map_camera[:3, 3].copy()))

    @property
    def observation_count(self) -> int:
        return sum(len(ids) for ids in self._track_ids)

    def trajectory_xyz(self) -> np.ndarray:
        """(K, 3) camera origins in stamp order."""
        ordered = sorted(self.trajectory, key=lambda sample: sample[0])
        return np.array([origin for _, origin in ordered]).reshape(-1, 3)

    def map_points(self) -> MapPoints:
        track_ids = np.concatenate(self._track_ids) if self._track_ids else np.zeros(0, np.int64)
        points = np.concatenate(self._points) if self._points else np.zeros((0, 3))
        order = np.argsort(track_ids, kind="stable")
        track_ids, points = track_ids[order], points[order]
        unique_ids, starts, counts = np.unique(track_ids, return_index=True, return_counts=True)
        medians = np.empty((len(unique_ids), 3))
        spread = []
        for row, (start, count) in enumerate(zip(starts, counts, strict=True)):
            observations = points[start:start + count]
            medians[row] = np.median(observations, axis=0)
            if count >= 2:
                spread.append(np.linalg.norm(observations - medians[row], axis=1))
        return MapPoints(unique_ids, medians, counts, np.concatenate(spread) if spread else np.zeros(0))


def spread_summary(spread_m: np.ndarray) -> dict:
    """Median and p90 of the spread in metres (None without any track seen twice)."""
    if len(spread_m) == 0:
        return {"spread_median_m": None, "spread_p90_m": None}
    median, p90 = np.percentile(spread_m, [50, 90])
    return {"spread_median_m": float(median), "spread_p90_m": float(p90)}
