"""Mono VO with one scale: a two-view initialisation, then each step by PnP against the tracked keypoints'
triangulated points (refined jointly with them where the frame pair's motion was ambiguous) or by the last two
frames' two-view motion scaled to them, new points from tracks with enough parallax; re-initialisation (a scale
restart) after a loss."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from yolopoint_ros.camera import Camera
from yolopoint_ros.features.base import Features
from yolopoint_ros.geometry import (
    invert_transform,
    nearest_rigid,
    pose_from_projection,
    rotation_vector,
    scaled_motion,
)
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.local_refinement import refine_pose_and_points
from yolopoint_ros.vo.matching import Matches, match_features, mutual_nearest_pairs, pair_distances
from yolopoint_ros.vo.motion import MotionEstimate, estimate_pnp
from yolopoint_ros.vo.stereo import expand_runs
from yolopoint_ros.vo.two_view import check_points, initialize_two_view, normalized, triangulate
from yolopoint_ros.vo.types import TrackingState

# An unseen map point is looked for this many frames after its keypoint was last matched, within this many
# reprojection thresholds of its projection.
_UNSEEN_FRAMES = 5
_SEARCH_RADIUS_PX_PER_THRESHOLD = 2.0
# The two-view motion of a step is taken when it reprojects at least this share of the map points that PnP's
# pose reprojects (measured on urban seed 0: the ambiguous two-view motions, 2-5 deg off, reach under 0.4).
_TWO_VIEW_MAP_SUPPORT = 0.5
# Where the two-view motion and PnP's pose turn more than _DISAGREEMENT_DEG apart, the one whose translation is
# nearer the last agreed direction of travel is taken (measured on main's runs of the development seeds, urban 0, 3,
# 7, 51 and highway 2, 5, 52: of the 19 frames where they differ by over 0.4 deg and the map supports the two-view
# motion, the nearer one is the better in 17; the wrong two-view motions of urban s51 and s63, 1-2 deg off, turn
# their translation 15-77 deg away, the wrong PnP poses of highway 25-60 deg).
_DISAGREEMENT_DEG = 0.4
# A re-initialisation's rotation may differ from the lost frames' steps since its keyframe by this much per frame
# (measured on urban seed 51: those steps err 0.1-0.4 deg each; a wrong re-initialisation was 6.4 deg off over 3).
_REINIT_ROTATION_DEG_PER_FRAME = 1.0
# A lost frame's two-view motion may turn this much away from the previous frame's step; beyond, the previous step
# (constant velocity) is taken. The synthetic ego's turn rate changes by at most 2.62 deg per frame (urban 0, 3, 7, 51,
# 81, highway 2, 5, 52); urban s81's lost frames, one frame's parallax below 0.5 deg, gave wrong motions 10.9 deg.
_LOST_ROTATION_CHANGE_DEG = 4.0


@dataclass(frozen=True)
class MonoStep:
    """One mono frame: state, T_prev_cam in the map's scale, the current keypoints that are inliers of the
    pose, the map points of the current keypoints (N×3, map frame, NaN rows: none), their track ids, and
    whether this frame started a new scale (an initialisation after a loss)."""

    state: TrackingState
    T_prev_cam: np.ndarray
    inliers: np.ndarray
    points_map: np.ndarray
    track_ids: np.ndarray  # the frame's track ids, with those of map points found again by projection
    scale_restarted: bool


@dataclass
class _Keyframe:
    """The frame that an initialisation triangulates against."""

    features: Features
    T_map_cam: np.ndarray
    frame: int


@dataclass
class _Tracks:
    """Per keypoint: its map point (map frame, NaN: none), and the first observation of its track
    (normalised coordinates and that frame's 3×4 cam_from_map; NaN: none)."""

    points: np.ndarray
    first_x: np.ndarray
    first_P: np.ndarray

    @staticmethod
    def empty(count: int) -> _Tracks:
        return _Tracks(np.full((count, 3), np.nan), np.full((count, 2), np.nan), np.full((count, 3, 4), np.nan))

    def carried(self, temporal: Matches, count: int) -> _Tracks:
        """This state moved onto the `count` keypoints of the next frame that `temporal` matches."""
        tracks = _Tracks.empty(count)
        if len(temporal) and len(self.points):
            self.move(temporal.index_a, tracks, temporal.index_b)
        return tracks

    def move(self, index: np.ndarray, target: _Tracks, target_index: np.ndarray) -> None:
        target.points[target_index] = self.points[index]
        target.first_x[target_index] = self.first_x[index]
        target.first_P[target_index] = self.first_P[index]

    def subset(self, index: np.ndarray) -> _Tracks:
        return _Tracks(self.points[index], self.first_x[index], self.first_P[index])


@dataclass
class _Unseen:
    """Map points whose keypoint was not matched in the following frame (not detected, or no mutual match):
    kept a few frames with their descriptor and track id, to be found again by projection."""

    tracks: _Tracks
    descriptors: Features  # the last keypoints that saw them (their descriptors are what is compared)
    track_ids: np.ndarray
    last_seen: np.ndarray  # frame counter

    @staticmethod
    def empty(features: Features) -> _Unseen:
        none = np.zeros(0, np.int64)
        return _Unseen(_Tracks.empty(0), features.subset(none), none, none)

    def joined(self, other: _Unseen, frame: int) -> _Unseen:
        """Both sets, without those unseen for more than _UNSEEN_FRAMES frames."""
        keep = np.r_[self.last_seen, other.last_seen] >= frame - _UNSEEN_FRAMES
        descriptors = self.descriptors.joined(other.descriptors).subset(keep)
        tracks = _Tracks(*(np.concatenate([x, y])[keep] for x, y in
                           ((self.tracks.points, other.tracks.points), (self.tracks.first_x, other.tracks.first_x),
                            (self.tracks.first_P, other.tracks.first_P))))
        return _Unseen(tracks, descriptors, np.r_[self.track_ids, other.track_ids][keep],
                       np.r_[self.last_seen, other.last_seen][keep])


class MonoMap:
    """Map points kept per tracked keypoint, in the frame of the first camera (the map frame) at the scale of
    the first initialisation (config.mono_initial_baseline_m per baseline).

    `step` takes each frame's rectified static keypoints, their matches with the previous frame's keypoints
    and their track ids.
    """

    def __init__(self, camera: Camera, config: VOConfig):
        self.camera = camera
        # The PnP of the stereo path, at the mono threshold.
        self.config = dataclasses.replace(config, pnp_reprojection_px=config.mono_reprojection_px)
        self.reset()

    def reset(self) -> None:
        """Forget the map and the scale: the next frame becomes the reference of a first initialisation."""
        self._T_map_cam = np.eye(4)
        self._last_step = np.eye(4)  # the last tracked (OK or WEAK) step
        self._previous_step = np.eye(4)  # the previous frame's step, whatever its state
        self._keyframe: _Keyframe | None = None
        self._tracks = _Tracks.empty(0)
        self._previous: tuple[Features, np.ndarray] | None = None  # the last frame's keypoints and track ids
        self._unseen: _Unseen | None = None
        self._agreed_direction: np.ndarray | None = None  # T_prev_cam's translation, the last step PnP agreed with
        self._initialized = False
        self._ever_initialized = False
        self._frames = 0

    @property
    def T_map_cam(self) -> np.ndarray:
        """Pose of the last frame's camera in the map frame (the map's scale)."""
        return self._T_map_cam

    def step(self, features: Features, temporal: Matches, track_ids: np.ndarray) -> MonoStep:
        """Track the current frame; `track_ids` of the keypoints may change where a map point is found again."""
        self._frames += 1
        x_cur = normalized(features.keypoints_px, self.camera)
        tracks = self._tracks.carried(temporal, len(features))
        if not self._initialized:
            return self._initialize(features, x_cur, track_ids, self._lost_step(features, temporal))
        unseen = self._unseen_points(temporal)
        known = np.flatnonzero(np.isfinite(tracks.points[:, 0]))
        estimate, ambiguous_pair = None, False
        if len(known) >= self.config.lost_inliers:
            T_prev_map = invert_transform(self._T_map_cam)
            points_prev = tracks.points[known] @ T_prev_map[:3, :3].T + T_prev_map[:3, 3]
            estimate, ambiguous_pair = self._estimate_step(features, temporal, points_prev,
                                                           features.keypoints_px[known])
        if estimate is None or estimate.num_inliers < self.config.lost_inliers:
            return self._lose(features, track_ids, self._lost_step(features, temporal))
        T_map_cur = self._T_map_cam @ estimate.T_prev_cam
        inliers = known[estimate.inliers]
        if ambiguous_pair and self.config.mono_local_refinement:
            T_map_cur = self._refined_pose(T_map_cur, tracks, inliers, x_cur, temporal)
        P_cur = invert_transform(T_map_cur)[:3, :]
        outliers = np.setdiff1d(known, inliers)
        # A point that stops fitting is dropped; its track restarts from here (it may now follow another point).
        tracks.points[outliers] = np.nan
        tracks.first_x[outliers], tracks.first_P[outliers] = x_cur[outliers], P_cur
        track_ids = self._find_unseen(unseen, features, tracks, track_ids, P_cur)
        self._triangulate(tracks, x_cur, P_cur)
        state = TrackingState.OK if estimate.num_inliers >= self.config.min_inliers else TrackingState.WEAK
        return self._advance(state, T_map_cur, inliers, tracks, features, track_ids, False)

    def _estimate_step(self, features: Features, temporal: Matches, points_prev: np.ndarray,
                       keypoints_px: np.ndarray) -> tuple[MotionEstimate | None, bool]:
        """The step from the previous frame: PnP against the map points (N×3 in the previous camera frame, seen
        at keypoints_px), or the two-view motion of the last two frames where the map agrees with it; and whether
        the frame pair had a motion that was not taken (an ambiguous pair). On a fast forward motion the parallax
        of the frame pair fixes the motion better than the map's short-baseline depths do; a motion that fits the
        matches but not the depths (an epipolar ambiguity on a one-sided scene) reprojects few map points, and PnP
        is kept; so it is where the two turn apart and PnP keeps the direction of travel better
        (_nearer_agreed_direction)."""
        pnp = estimate_pnp(points_prev, keypoints_px, self.camera, self.config)
        two_view = self._two_view_step(features, temporal, points_prev, keypoints_px)
        if pnp is None or two_view is None:
            return (pnp if two_view is None else two_view), False
        turn = _rotation_deg(pnp.T_prev_cam, two_view.T_prev_cam)
        if turn <= _DISAGREEMENT_DEG:
            self._agreed_direction = two_view.T_prev_cam[:3, 3]
        if two_view.num_inliers < _TWO_VIEW_MAP_SUPPORT * pnp.num_inliers or (
                turn > _DISAGREEMENT_DEG and self._nearer_agreed_direction(pnp, two_view)):
            return pnp, True
        return two_view, False

    def _nearer_agreed_direction(self, pnp: MotionEstimate, two_view: MotionEstimate) -> bool:
        """Whether PnP's translation is nearer than the two-view motion's to the direction of the last step on
        which both agreed (a car's direction of travel in its camera changes little over a few frames; the
        wrong one of the two, an epipolar ambiguity of a one-sided scene or PnP on poor depths, trades its
        rotation error for a turned translation). Before any agreement: the last step's direction."""
        reference = self._last_step[:3, 3] if self._agreed_direction is None else self._agreed_direction
        if not np.any(reference):
            return False
        return _angle_deg(reference, pnp.T_prev_cam[:3, 3]) < _angle_deg(reference, two_view.T_prev_cam[:3, 3])

    def _refined_pose(self, T_map_cur: np.ndarray, tracks: _Tracks, inliers: np.ndarray, x_cur: np.ndarray,
                      temporal: Matches) -> np.ndarray:
        """T_map_cur refined jointly with the map points of its inliers (local_refinement) on their observations
        here, in the previous frame and in their track's first view, the two past poses held. Only the pose is
        kept: the points are triangulated again from their first view and this pose just after (keeping the
        refined points, or refining every step, lost on the highway development seeds: docs/experiments.md)."""
        assert self._previous is not None
        previous = self._previous[0]
        x_prev = np.full((len(x_cur), 2), np.nan)
        x_prev[temporal.index_b] = normalized(previous.keypoints_px[temporal.index_a], self.camera)
        views = [(tracks.first_P[inliers], tracks.first_x[inliers]),
                 (invert_transform(self._T_map_cam)[:3, :], x_prev[inliers])]
        P_cur, _ = refine_pose_and_points(invert_transform(T_map_cur)[:3, :], tracks.points[inliers], x_cur[inliers],
                                          views, self.config.mono_reprojection_px / self.camera.fx)
        return pose_from_projection(P_cur)

    def _two_view_step(self, features: Features, temporal: Matches, points_prev: np.ndarray,
                       keypoints_px: np.ndarray) -> MotionEstimate | None:
        """The step's motion from the two-view geometry of the last two frames (at any parallax: the map checks
        it), its length from the map points: the one scale that reprojects most of them within the threshold."""
        assert self._previous is not None
        previous = self._previous[0]
        # At any parallax: the map checks this motion (its support against PnP's, the direction of travel). With the
        # initialisation's bound the pairs under it took PnP against map points triangulated from poses that
        # under-turned, which copies their error on (`highway` s2: 73 of 295 steps, yaw error -0.245 x the true
        # yaw; now 3 steps; docs/experiments.md, "Mono: the PnP steps under-turned on map points that copy the
        # poses' error", also for what got worse: urban s0's r_rel 0.59 -> 0.96 deg/100 m).
        found = initialize_two_view(previous.keypoints_px[temporal.index_a], features.keypoints_px[temporal.index_b],
                                    self.camera, self.config, min_parallax_deg=0.0)
        if found is None:
            return None
        T_cur_prev = invert_transform(found.T_ref_cur)
        R, t = T_cur_prev[:3, :3], T_cur_prev[:3, 3]
        rotated = points_prev @ R.T
        x = normalized(keypoints_px, self.camera)
        # rotated + s t projects onto x: s (t_xy - x t_z) = x z - rotated_xy, per point.
        a = t[:2] - x * t[2]
        b = x * rotated[:, 2:] - rotated[:, :2]
        with np.errstate(divide="ignore", invalid="ignore"):
            candidates = np.sum(a * b, axis=1) / np.sum(a * a, axis=1)
        candidates = candidates[np.isfinite(candidates) & (candidates > 0)]
        if not len(candidates):
            return None

        def inliers_of(scale: np.ndarray) -> np.ndarray:
            moved = rotated[None] + scale[:, None, None] * t
            with np.errstate(divide="ignore", invalid="ignore"):
                error = np.linalg.norm(moved[..., :2] / moved[..., 2:] - x[None], axis=2) * self.camera.fx
            return (error <= self.config.pnp_reprojection_px) & (moved[..., 2] > 0)

        best = float(candidates[np.argmax(inliers_of(candidates).sum(axis=1))])
        inliers = np.flatnonzero(inliers_of(np.array([best]))[0])
        if len(inliers) < self.config.lost_inliers:
            return None
        # The least-squares scale of those points, and the points it reprojects.
        scale = float(np.sum(a[inliers] * b[inliers]) / np.sum(a[inliers] * a[inliers]))
        inliers = np.flatnonzero(inliers_of(np.array([scale]))[0])
        T_prev_cur = found.T_ref_cur.copy()
        T_prev_cur[:3, 3] *= scale
        return MotionEstimate(T_prev_cur, inliers.astype(np.int64))

    def _unseen_points(self, temporal: Matches) -> _Unseen | None:
        """The previous frame's map points that the current frame did not match, added to the unseen ones."""
        if self._previous is None:
            return None
        features, track_ids = self._previous
        lost = np.isfinite(self._tracks.points[:, 0])
        lost[temporal.index_a] = False
        index = np.flatnonzero(lost)
        newly = _Unseen(self._tracks.subset(index), features.subset(index), track_ids[index],
                        np.full(len(index), self._frames - 1))
        return newly if self._unseen is None else self._unseen.joined(newly, self._frames)

    def _find_unseen(self, unseen: _Unseen | None, features: Features, tracks: _Tracks, track_ids: np.ndarray,
                     P_cur: np.ndarray) -> np.ndarray:
        """Unseen map points projected with the current pose onto keypoints without a point, within the search
        radius and the descriptor distance (mutual best): they get their point and track id back."""
        self._unseen = unseen
        free = np.flatnonzero(np.isnan(tracks.points[:, 0]))
        if unseen is None or not len(unseen.track_ids) or not len(free):
            return track_ids
        in_cam = unseen.tracks.points @ P_cur[:, :3].T + P_cur[:, 3]
        in_front = in_cam[:, 2] > 0
        projected = self.camera.project(np.where(in_front[:, None], in_cam, np.nan))
        radius = _SEARCH_RADIUS_PX_PER_THRESHOLD * self.config.mono_reprojection_px
        free_px = features.keypoints_px[free]
        order = np.argsort(free_px[:, 0], kind="stable")
        low = np.searchsorted(free_px[order, 0], projected[:, 0] - radius, side="left")
        high = np.searchsorted(free_px[order, 0], projected[:, 0] + radius, side="right")
        low[~in_front], high[~in_front] = 0, 0
        index_unseen, position = expand_runs(low, high)
        index_free = order[position]
        near = np.abs(free_px[index_free, 1] - projected[index_unseen, 1]) <= radius
        index_unseen, index_free = index_unseen[near], index_free[near]
        distances = pair_distances(unseen.descriptors, features.subset(free), index_unseen, index_free)
        config = self.config
        found = mutual_nearest_pairs(index_unseen, index_free,
                                     distances, config.max_hamming_distance if features.binary
                                     else config.max_l2_distance)
        if not len(found):
            return track_ids
        current = free[found.index_b]
        unseen.tracks.move(found.index_a, tracks, current)
        track_ids = track_ids.copy()
        track_ids[current] = unseen.track_ids[found.index_a]
        keep = np.ones(len(unseen.track_ids), bool)
        keep[found.index_a] = False
        self._unseen = _Unseen(unseen.tracks.subset(keep), unseen.descriptors.subset(keep), unseen.track_ids[keep],
                               unseen.last_seen[keep])
        return track_ids

    def _triangulate(self, tracks: _Tracks, x_cur: np.ndarray, P_cur: np.ndarray) -> None:
        """(Re-)triangulate every track from its first observation and this one where the parallax is enough
        (the longest baseline gives the best depth); tracks seen for the first time start here."""
        new = np.isnan(tracks.first_x[:, 0])
        tracks.first_x[new], tracks.first_P[new] = x_cur[new], P_cur
        candidates = np.flatnonzero(~new)
        if not len(candidates):
            return
        triangulated = triangulate(tracks.first_P[candidates], P_cur, tracks.first_x[candidates], x_cur[candidates])
        good, angle = check_points(triangulated, tracks.first_P[candidates], P_cur, tracks.first_x[candidates],
                                   x_cur[candidates], self.config.pnp_reprojection_px, self.camera.fx)
        enough = angle >= self.config.mono_min_parallax_deg
        tracks.points[candidates[good & enough]] = triangulated[good & enough]
        # Enough parallax but no fit, and no point: the track changed point on the way, it starts again here.
        mismatched = candidates[~good & enough & np.isnan(tracks.points[candidates, 0])]
        tracks.first_x[mismatched], tracks.first_P[mismatched] = x_cur[mismatched], P_cur

    def _lost_step(self, features: Features, temporal: Matches) -> np.ndarray:
        """The step of a frame that no map places (after a loss; identity before the first initialisation): the
        last two frames' two-view motion at any parallax, at the last tracked step's length, or, without one or
        where it turns more than _LOST_ROTATION_CHANGE_DEG away from it, the previous frame's step (constant
        velocity). Its rotation holds where the parallax is too short to fix its translation's direction: urban
        seed 51, a turn starting, constant velocity 1.3–1.9° off per frame, the pair's motion 0.1–0.4°; but on a
        one-frame pair with under 0.5° of parallax RANSAC may settle on a motion that turns 10° (urban s81)."""
        if not self._ever_initialized:
            return np.eye(4)
        assert self._previous is not None
        previous = self._previous[0]
        found = initialize_two_view(previous.keypoints_px[temporal.index_a], features.keypoints_px[temporal.index_b],
                                    self.camera, self.config, min_parallax_deg=0.0)
        if found is None or _rotation_deg(found.T_ref_cur, self._previous_step) > _LOST_ROTATION_CHANGE_DEG:
            return self._previous_step
        step = found.T_ref_cur.copy()
        step[:3, 3] *= np.linalg.norm(self._last_step[:3, 3])
        return step

    def _initialize(self, features: Features, x_cur: np.ndarray, track_ids: np.ndarray,
                    lost_step: np.ndarray) -> MonoStep:
        """Before the first or after a lost frame: try the two-view initialisation against the keyframe."""
        guessing = self._ever_initialized  # after a loss the pose goes on by the lost frames' steps
        state = TrackingState.LOST if guessing else TrackingState.INITIALIZING
        T_guess = self._T_map_cam @ lost_step
        no_inliers = np.zeros(0, np.int64)
        nothing = _Tracks.empty(len(features))
        if self._keyframe is None:
            self._keyframe = _Keyframe(features, T_guess, self._frames)
            return self._advance(state, T_guess, no_inliers, nothing, features, track_ids, False)
        keyframe = self._keyframe
        config = self.config
        matches = match_features(keyframe.features, features, config.max_l2_distance, config.max_hamming_distance,
                                 config.ratio_test)
        found = initialize_two_view(keyframe.features.keypoints_px[matches.index_a],
                                    features.keypoints_px[matches.index_b], self.camera, config,
                                    inlier_support=guessing)
        if found is not None and guessing:
            turn = _rotation_deg(invert_transform(keyframe.T_map_cam) @ T_guess, found.T_ref_cur)
            if turn > _REINIT_ROTATION_DEG_PER_FRAME * (self._frames - keyframe.frame):
                found = None  # the lost frames' own steps turn otherwise: RANSAC settled on a wrong motion
        if found is None:
            if len(matches) < 2 * config.mono_init_min_points:  # the view moved on: start from this frame
                self._keyframe = _Keyframe(features, T_guess, self._frames)
            return self._advance(state, T_guess, no_inliers, nothing, features, track_ids, False)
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
        self._initialized = True
        self._keyframe = None
        self._unseen = None
        restarted, self._ever_initialized = self._ever_initialized, True
        inliers = np.flatnonzero(np.isfinite(tracks.points[:, 0]))
        state = TrackingState.OK if len(inliers) >= config.min_inliers else TrackingState.WEAK
        step = self._advance(state, T_map_cur, inliers, tracks, features, track_ids, restarted)
        # The constant-velocity guess is one frame's share of the baseline, which may span several frames.
        self._last_step = self._previous_step = scaled_motion(T_ref_cur, 1.0 / (self._frames - keyframe.frame))
        return step

    def _lose(self, features: Features, track_ids: np.ndarray, lost_step: np.ndarray) -> MonoStep:
        """Tracking failed: the map is dropped and this frame is the keyframe of the re-initialisation."""
        self._initialized = False
        T_guess = self._T_map_cam @ lost_step
        self._keyframe = _Keyframe(features, T_guess, self._frames)
        self._unseen = None
        return self._advance(TrackingState.LOST, T_guess, np.zeros(0, np.int64), _Tracks.empty(len(features)),
                             features, track_ids, False)

    def _advance(self, state: TrackingState, T_map_cur: np.ndarray, inliers: np.ndarray, tracks: _Tracks,
                 features: Features, track_ids: np.ndarray, scale_restarted: bool) -> MonoStep:
        T_map_cur = nearest_rigid(T_map_cur)
        T_prev_cam = invert_transform(self._T_map_cam) @ T_map_cur
        if state in (TrackingState.OK, TrackingState.WEAK):
            self._last_step = T_prev_cam
        self._previous_step = T_prev_cam
        self._T_map_cam = T_map_cur
        self._tracks = tracks
        self._previous = (features, track_ids)
        return MonoStep(state, T_prev_cam, inliers.astype(np.int64), tracks.points.copy(), track_ids,
                        scale_restarted)


def _rotation_deg(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """The angle between the rotations of two motions, in degrees."""
    return float(np.degrees(np.linalg.norm(rotation_vector(T_a[:3, :3].T @ T_b[:3, :3]))))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle between two vectors, in degrees."""
    cosine = float(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))
