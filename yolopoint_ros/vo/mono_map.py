"""Mono VO with one scale: a two-view initialisation, then PnP against the tracked keypoints' triangulated
points, new points from tracks with enough parallax; re-initialisation (a scale restart) after a loss."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from yolopoint_ros.camera import Camera
from yolopoint_ros.features.base import Features
from yolopoint_ros.geometry import invert_transform
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.matching import Matches, match_features
from yolopoint_ros.vo.motion import estimate_pnp
from yolopoint_ros.vo.two_view import check_points, initialize_two_view, normalized, triangulate
from yolopoint_ros.vo.types import TrackingState


@dataclass(frozen=True)
class MonoStep:
    """One mono frame: state, T_prev_cam in the map's scale, the current keypoints that are inliers of the
    pose, the map points of the current keypoints (N×3, map frame, NaN rows: none), and whether this frame
    started a new scale (an initialisation after a loss)."""

    state: TrackingState
    T_prev_cam: np.ndarray
    inliers: np.ndarray
    points_map: np.ndarray
    scale_restarted: bool


@dataclass
class _Keyframe:
    """The frame that an initialisation triangulates against."""

    features: Features
    T_map_cam: np.ndarray
    frame: int


@dataclass
class _Tracks:
    """Per keypoint of a frame: its map point (NaN: none) and the parallax it was triangulated with, and the
    first observation of its track (normalised coordinates and that frame's 3×4 cam_from_map; NaN: none)."""

    points: np.ndarray
    parallax: np.ndarray
    first_x: np.ndarray
    first_P: np.ndarray

    @staticmethod
    def empty(count: int) -> _Tracks:
        return _Tracks(np.full((count, 3), np.nan), np.full(count, np.nan), np.full((count, 2), np.nan),
                       np.full((count, 3, 4), np.nan))

    def carried(self, temporal: Matches, count: int) -> _Tracks:
        """This state moved onto the `count` keypoints of the next frame that `temporal` matches."""
        tracks = _Tracks.empty(count)
        if len(temporal) and len(self.points):
            for name in ("points", "parallax", "first_x", "first_P"):
                getattr(tracks, name)[temporal.index_b] = getattr(self, name)[temporal.index_a]
        return tracks


class MonoMap:
    """Map points kept per tracked keypoint, in the frame of the first camera (the map frame) at the scale of
    the first initialisation (config.mono_initial_baseline_m per baseline).

    `step` takes each frame's rectified static keypoints and their matches with the previous frame's.
    """

    def __init__(self, camera: Camera, config: VOConfig):
        self.camera = camera
        # The PnP of the stereo path, at the mono threshold.
        self.config = dataclasses.replace(config, pnp_reprojection_px=config.mono_reprojection_px)
        self.reset()

    def reset(self) -> None:
        """Forget the map and the scale: the next frame becomes the reference of a first initialisation."""
        self._T_map_cam = np.eye(4)
        self._last_step = np.eye(4)
        self._keyframe: _Keyframe | None = None
        self._tracks = _Tracks.empty(0)
        self.initialized = False
        self._ever_initialized = False
        self._frames = 0

    @property
    def T_map_cam(self) -> np.ndarray:
        """Pose of the last frame's camera in the map frame (the map's scale)."""
        return self._T_map_cam

    def step(self, features: Features, temporal: Matches) -> MonoStep:
        """Track the current frame (rectified keypoints `features`, `temporal` from the previous frame's)."""
        self._frames += 1
        x_cur = normalized(features.keypoints_px, self.camera)
        tracks = self._tracks.carried(temporal, len(features))
        if not self.initialized:
            return self._initialize(features, x_cur, tracks)
        known = np.flatnonzero(np.isfinite(tracks.points[:, 0]))
        estimate = None
        if len(known) >= self.config.lost_inliers:
            T_prev_map = invert_transform(self._T_map_cam)
            points_prev = tracks.points[known] @ T_prev_map[:3, :3].T + T_prev_map[:3, 3]
            estimate = estimate_pnp(points_prev, features.keypoints_px[known], self.camera, self.config)
        if estimate is None or estimate.num_inliers < self.config.lost_inliers:
            return self._lose(features)
        T_map_cur = self._T_map_cam @ estimate.T_prev_cam
        P_cur = invert_transform(T_map_cur)[:3, :]
        inliers = known[estimate.inliers]
        outliers = np.setdiff1d(known, inliers)
        # A point that stops fitting is dropped; its track restarts from here (it may now follow another point).
        tracks.points[outliers], tracks.parallax[outliers] = np.nan, np.nan
        tracks.first_x[outliers], tracks.first_P[outliers] = x_cur[outliers], P_cur
        self._triangulate(tracks, x_cur, P_cur)
        state = TrackingState.OK if estimate.num_inliers >= self.config.min_inliers else TrackingState.WEAK
        return self._advance(state, T_map_cur, inliers, tracks, False)

    def _triangulate(self, tracks: _Tracks, x_cur: np.ndarray, P_cur: np.ndarray) -> None:
        """Triangulate every track from its first observation and this one where the parallax is enough, and
        where it is more than its point had (a longer baseline gives a better depth); tracks seen for the
        first time start here."""
        new = np.isnan(tracks.first_x[:, 0])
        tracks.first_x[new], tracks.first_P[new] = x_cur[new], P_cur
        candidates = np.flatnonzero(~new)
        if not len(candidates):
            return
        triangulated = triangulate(tracks.first_P[candidates], P_cur, tracks.first_x[candidates], x_cur[candidates])
        good, angle = check_points(triangulated, tracks.first_P[candidates], P_cur, tracks.first_x[candidates],
                                   x_cur[candidates], self.config.pnp_reprojection_px, self.camera.fx)
        enough = angle >= self.config.mono_min_parallax_deg
        better = good & enough
        tracks.points[candidates[better]] = triangulated[better]
        tracks.parallax[candidates[better]] = angle[better]
        # Enough parallax but no fit, and no point: the track changed point on the way, it starts again here.
        mismatched = candidates[~good & enough & np.isnan(tracks.points[candidates, 0])]
        tracks.first_x[mismatched], tracks.first_P[mismatched] = x_cur[mismatched], P_cur

    def _initialize(self, features: Features, x_cur: np.ndarray, tracks: _Tracks) -> MonoStep:
        """Before the first or after a lost frame: try the two-view initialisation against the keyframe."""
        guessing = self._ever_initialized  # after a loss the pose goes on by constant velocity
        state = TrackingState.LOST if guessing else TrackingState.INITIALIZING
        T_guess = self._T_map_cam @ (self._last_step if guessing else np.eye(4))
        no_inliers = np.zeros(0, np.int64)
        if self._keyframe is None:
            self._keyframe = _Keyframe(features, T_guess, self._frames)
            return self._advance(state, T_guess, no_inliers, _Tracks.empty(len(features)), False)
        keyframe = self._keyframe
        config = self.config
        matches = match_features(keyframe.features, features, config.max_l2_distance, config.max_hamming_distance,
                                 config.ratio_test)
        found = initialize_two_view(keyframe.features.keypoints_px[matches.index_a],
                                    features.keypoints_px[matches.index_b], self.camera, config)
        if found is None:
            if len(matches) < 2 * config.mono_init_min_points:  # the view moved on: start from this frame
                self._keyframe = _Keyframe(features, T_guess, self._frames)
            return self._advance(state, T_guess, no_inliers, _Tracks.empty(len(features)), False)
        # The scale: the first baseline has the configured length; after a loss, the length the last good
        # step's speed gives over the frames since the keyframe, so the scale restarts close to the old one.
        baseline = config.mono_initial_baseline_m
        if guessing:
            baseline = float(np.linalg.norm(self._last_step[:3, 3])) * (self._frames - keyframe.frame)
        T_ref_cur = found.T_ref_cur.copy()
        T_ref_cur[:3, 3] *= baseline
        T_map_cur = keyframe.T_map_cam @ T_ref_cur
        # The matched keypoints' tracks start at the keyframe, so later frames lengthen their baseline.
        tracks = _Tracks.empty(len(features))
        matched = matches.index_b
        tracks.first_x[matched] = normalized(keyframe.features.keypoints_px[matches.index_a], self.camera)
        tracks.first_P[matched] = invert_transform(keyframe.T_map_cam)[:3, :]
        self._triangulate(tracks, x_cur, invert_transform(T_map_cur)[:3, :])
        self.initialized = True
        self._keyframe = None
        restarted, self._ever_initialized = self._ever_initialized, True
        inliers = np.flatnonzero(np.isfinite(tracks.points[:, 0]))
        state = TrackingState.OK if len(inliers) >= config.min_inliers else TrackingState.WEAK
        return self._advance(state, T_map_cur, inliers, tracks, restarted)

    def _lose(self, features: Features) -> MonoStep:
        """Tracking failed: the map is dropped and this frame is the keyframe of the re-initialisation."""
        self.initialized = False
        T_guess = self._T_map_cam @ self._last_step
        self._keyframe = _Keyframe(features, T_guess, self._frames)
        return self._advance(TrackingState.LOST, T_guess, np.zeros(0, np.int64), _Tracks.empty(len(features)),
                             False)

    def _advance(self, state: TrackingState, T_map_cur: np.ndarray, inliers: np.ndarray, tracks: _Tracks,
                 scale_restarted: bool) -> MonoStep:
        T_prev_cam = invert_transform(self._T_map_cam) @ T_map_cur
        if state in (TrackingState.OK, TrackingState.WEAK):
            self._last_step = T_prev_cam
        self._T_map_cam = T_map_cur
        self._tracks = tracks
        return MonoStep(state, T_prev_cam, inliers.astype(np.int64), tracks.points.copy(), scale_restarted)
