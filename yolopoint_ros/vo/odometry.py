"""VisualOdometry: frame-to-frame VO (detect, dynamic filter, match, stereo PnP or mono map PnP)."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import cv2
import numpy as np

from yolopoint_ros.camera import Camera
from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.errors import ConfigError, InputError
from yolopoint_ros.features.base import Features, Frontend
from yolopoint_ros.geometry import invert_transform, nearest_rigid, scaled_motion
from yolopoint_ros.vo.box_motion import static_boxes, stereo_reprojection_errors_px
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.dynamic_filter import dynamic_box_mask, keypoints_in_boxes, keypoints_in_each_box
from yolopoint_ros.vo.ground_scale import GroundScale
from yolopoint_ros.vo.matching import Matches, match_features
from yolopoint_ros.vo.mono_map import MonoMap, MonoStep
from yolopoint_ros.vo.motion import (
    MotionEstimate,
    estimate_pnp,
    lost_step_covariance,
    step_covariance,
    unknown_scale_covariance,
)
from yolopoint_ros.vo.stereo import refine_disparities, stereo_matches, triangulate_rectified
from yolopoint_ros.vo.tracks import TrackIdAssigner
from yolopoint_ros.vo.types import Frame, FrameResult, TrackingState

# A dynamic keypoint is carried over to a keypoint of the next frame at most this far away (px, both axes).
CARRY_OVER_RADIUS_PX = 30.0
# Only the keypoints of a vehicle near the camera are carried over: in a dynamic box at least this share of the image
# tall (a truck in the next lane is 0.6-1.0), or carried over from one that was. Lower shares carried the background
# around farther, smaller boxes too and cost `urban` static points (docs/experiments.md, "A carry-over for near
# vehicles only").
NEAR_BOX_HEIGHT_SHARE = 0.5


@dataclass(frozen=True)
class _Tracked:
    """What the next frame matches against: the previous frame's static left keypoints."""

    features: Features
    track_ids: np.ndarray
    points_cam: np.ndarray  # N×3 in the previous camera frame, NaN rows without a stereo match (or mono)


@dataclass(frozen=True)
class _Dynamic:
    """The previous frame's dynamic left keypoints (image pixels), their stereo points (the box motion check's;
    NaN rows without one, or all NaN without the check), and which of them are on a near vehicle (the carry-over's)."""

    features: Features
    points_cam: np.ndarray
    near: np.ndarray


@dataclass(frozen=True)
class _Filtered:
    left: Features
    dynamic: Features  # the left keypoints the filter removed
    boxes: np.ndarray
    dynamic_box_mask: np.ndarray
    right: Features | None  # the right image's keypoints before the filter
    right_static: np.ndarray | None  # bool per right keypoint: one that `left`'s stereo matching sees
    carry_over: bool  # `left`'s stereo matching sees `dynamic` too (no right boxes)
    near: np.ndarray  # bool per `dynamic` keypoint: in a near vehicle's box (NEAR_BOX_HEIGHT_SHARE) or carried over


@dataclass(frozen=True)
class _StaticBoxes:
    """What the box motion check found: the dynamic keypoints that rejoin the static set, the boxes found static,
    and the temporal matches of the rejoining keypoints (match i: previous point points_prev[i], track id
    track_ids_prev[i] or -1, seen at rejoining keypoint matches.index_b[i]; matches.index_a[i] = i)."""

    rejoin: np.ndarray  # bool per dynamic keypoint
    static_box: np.ndarray  # bool per box of the frame
    matches: Matches
    points_prev: np.ndarray
    track_ids_prev: np.ndarray


# The motion prior check predicts from the last this many good steps (their medoid translation's step).
PRIOR_STEPS = 3
# Frame intervals this close (relative) count as equal: a good step predicts the next one as it is.
SAME_INTERVAL = 1e-6


@dataclass(frozen=True)
class _GoodStep:
    """An OK or WEAK step and the frame interval it spans (s; 0: unknown, the stamps did not advance)."""

    T_prev_cam: np.ndarray
    interval_s: float

    def over(self, interval_s: float) -> np.ndarray:
        """The step at constant velocity over interval_s (as it is where either interval is unknown or they are
        equal): a node that drops frames makes steps of 2-3 frame intervals."""
        same = self.interval_s <= 0 or interval_s <= 0 or abs(interval_s / self.interval_s - 1) <= SAME_INTERVAL
        return scaled_motion(self.T_prev_cam, 1.0 if same else interval_s / self.interval_s)


class VisualOdometry:
    """Visual odometry, as in the YOLOPoint paper: no bundle adjustment, no loop closure. Stereo is frame to
    frame; mono tracks the points it triangulated (MonoMap), so its scale holds from one initialisation on.

    `process` is called once per frame in time order; T_world_cam accumulates the steps from the first
    frame (the world frame) until `reset`.
    """

    def __init__(self, frontend: Frontend, camera: Camera, config: VOConfig | None = None):
        self.frontend = frontend
        self.camera = camera
        self.config = config if config is not None else VOConfig()
        if self.config.mode == "stereo" and not camera.is_stereo:
            raise ConfigError(
                f"VOConfig.mode='stereo' needs a stereo camera, but the camera has baseline "
                f"{camera.baseline_m} m: give the right camera's projection (P1 / right camera_info) or use mode='mono'"
            )
        self._tracks = TrackIdAssigner()
        self._mono = MonoMap(camera, self.config) if self.config.mode == "mono" else None
        self._ground = (GroundScale(self.config.mono_camera_height_m, self.config.mono_ground_gain)
                        if self._mono is not None and self.config.scale_source == "camera_height" else None)
        self.reset()

    def reset(self) -> None:
        """Forget the trajectory and the tracked keypoints: the next frame becomes the new origin."""
        self._T_world_cam = np.eye(4)
        self._good_steps: list[_GoodStep] = []  # the last PRIOR_STEPS good (OK or WEAK) steps, oldest first
        self._previous_stamp_s: float | None = None
        self._previous: _Tracked | None = None
        self._previous_dynamic: _Dynamic | None = None
        if self._mono is not None:
            self._mono.reset()
        if self._ground is not None:
            self._ground.reset()

    def set_mounting(self, T_base_cam: np.ndarray) -> None:
        """The camera's mounting on a base whose z axis is the ground's normal (REP-103): with scale_source
        'camera_height' the heights are measured along it (a level camera by default: the camera's y axis);
        a ConfigError for a camera that sees no ground ahead."""
        if self._ground is not None:
            self._ground.set_mounting(T_base_cam)

    @property
    def scale_source(self) -> str:
        """Where the translation scale comes from: 'stereo' (metric), or the mono scale_source ('map', 'gt',
        'camera_height')."""
        return "stereo" if self.config.mode == "stereo" else self.config.scale_source

    def process(self, frame: Frame, gt_step_length_m: float | None = None) -> FrameResult:
        """Estimate the motion from the previous frame to this one.

        gt_step_length_m: the ground-truth distance travelled since the previous frame; required in mono
        mode with scale_source 'gt', ignored otherwise.
        """
        stereo = self.config.mode == "stereo"
        self._check_frame(frame, stereo)
        if not stereo:
            self._check_step_length(gt_step_length_m)
        timings: dict[str, float] = {}
        interval_s = 0.0 if self._previous_stamp_s is None else max(frame.stamp_s - self._previous_stamp_s, 0.0)

        start = time.perf_counter()
        images = [frame.left, frame.right] if stereo else [frame.left]
        detected = self.frontend.detect(images, boxes=[True, self.config.stereo_right_boxes] if stereo else None)
        timings["frontend"] = _elapsed_ms(start)

        start = time.perf_counter()
        filtered = self._filter(detected, frame)
        timings["filter"] = _elapsed_ms(start)

        start = time.perf_counter()
        # Matching and geometry work in the rectified camera; the result keeps the image's own pixels.
        left = self._rectified(filtered.left, 0)
        points_cam = np.full((len(left), 3), np.nan)
        dynamic_points = np.full((len(filtered.dynamic), 3), np.nan)
        if stereo:
            points_cam, dynamic_points = self._stereo_points(filtered, frame)
        temporal = Matches.empty()
        if self._previous is not None:
            temporal = self._match(self._previous.features, left)
        track_ids = self._tracks.assign(len(left), None if self._previous is None else self._previous.track_ids,
                                        temporal)
        timings["matching"] = _elapsed_ms(start)

        start = time.perf_counter()
        if self._mono is not None:
            mono = self._mono.step(left, temporal, track_ids)
            state, step, inlier_keypoints, points_cam, ground_points = self._mono_step(mono, gt_step_length_m)
            track_ids, scale_restarted = mono.track_ids, mono.scale_restarted
        else:
            points_prev = self._points_of(temporal)
            state, step, inlier_keypoints = self._estimate_step(left.keypoints_px, points_prev, temporal.index_b,
                                                                interval_s)
            scale_restarted, ground_points = False, 0
        timings["pose"] = _elapsed_ms(start)

        features, dynamic, box_is_dynamic = filtered.left, filtered.dynamic, filtered.dynamic_box_mask
        near = filtered.near
        num_matches = len(temporal)
        if stereo and self.config.box_motion_check:
            start = time.perf_counter()
            found = self._static_boxes(filtered, dynamic_points, temporal, step) if state is TrackingState.OK \
                else None
            if found is not None and found.rejoin.any():
                # The rejoining keypoints follow the static ones; the pose is refined from the first one with them.
                rejoining = dynamic.subset(found.rejoin)
                index_cur = np.concatenate([temporal.index_b, len(features) + found.matches.index_b])
                features = features.joined(rejoining)
                left = left.joined(self._rectified(rejoining, 0))
                points_cam = np.concatenate([points_cam, dynamic_points[found.rejoin]])
                state, step, inlier_keypoints = self._estimate_step(
                    left.keypoints_px, np.concatenate([points_prev, found.points_prev]), index_cur, interval_s, step)
                track_ids = np.concatenate([track_ids, self._tracks.assign(len(rejoining), found.track_ids_prev,
                                                                           found.matches)])
                num_matches += len(found.matches)
                dynamic, dynamic_points, near = (dynamic.subset(~found.rejoin), dynamic_points[~found.rejoin],
                                                 near[~found.rejoin])
            if found is not None:
                box_is_dynamic = box_is_dynamic & ~found.static_box
            timings["filter"] += _elapsed_ms(start)
        num_inliers = len(inlier_keypoints)
        inlier_mask = np.zeros(len(left), bool)
        if state is not TrackingState.LOST:
            inlier_mask[inlier_keypoints] = True

        if state in (TrackingState.OK, TrackingState.WEAK):
            self._good_steps = [*self._good_steps[1 - PRIOR_STEPS:], _GoodStep(step, interval_s)]
        self._previous_stamp_s = frame.stamp_s
        self._T_world_cam = nearest_rigid(self._T_world_cam @ step)
        self._previous = _Tracked(left, track_ids, points_cam)
        self._previous_dynamic = _Dynamic(dynamic, dynamic_points, near)
        if state is TrackingState.LOST:
            covariance = lost_step_covariance(step, self.config)
        else:  # the first frame's identity step is exact by definition: give it the reference covariance
            covariance = step_covariance(self.config.reference_inliers if state is TrackingState.INITIALIZING
                                         else num_inliers, self.config)
            if self.scale_source == "map":
                covariance += unknown_scale_covariance(step)
        return FrameResult(
            stamp_s=frame.stamp_s, index=frame.index, T_world_cam=self._T_world_cam.copy(), T_prev_cam=step,
            state=state, features=features, track_ids=track_ids, dynamic_keypoints_px=dynamic.keypoints_px,
            boxes=filtered.boxes, dynamic_box_mask=box_is_dynamic, num_matches=num_matches,
            num_inliers=num_inliers, covariance=covariance, points_cam=points_cam, inlier_mask=inlier_mask,
            timings_ms=timings, map_points=int(np.isfinite(points_cam[:, 0]).sum()) if not stereo else 0,
            scale_restarted=scale_restarted, ground_points=ground_points,
            scale_correction=self._ground.scale if self._ground is not None else 1.0,
        )

    def _check_frame(self, frame: Frame, stereo: bool) -> None:
        images = [("left", frame.left)] + ([("right", frame.right)] if stereo else [])
        for side, image in images:
            if image is None:
                raise InputError(f"frame {frame.index}: stereo mode needs a {side} image (or use mode='mono')")
            if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3) \
                    or image.size == 0:
                raise InputError(
                    f"frame {frame.index}: {side} image must be a non-empty H×W or H×W×3 uint8 array, got "
                    f"{getattr(image, 'dtype', type(image))} {getattr(image, 'shape', '')}"
                )
        if stereo and frame.left.shape[:2] != frame.right.shape[:2]:
            raise InputError(f"frame {frame.index}: left {frame.left.shape} and right {frame.right.shape} "
                             "images differ in size; give a rectified pair")

    def _filter(self, detected: list[Features], frame: Frame) -> _Filtered:
        """Drop keypoints inside boxes of dynamic classes, from the chosen box source, in both images.

        The model's boxes of a near vehicle are carried over with dynamic_carry_over (stereo): a left keypoint that
        matches one that was dynamic and near in the previous frame stays dynamic (a truck beside the camera that the
        detector misses, or its part outside its box, stays masked while its keypoints are tracked). A stereo pair
        without the right image's boxes (stereo_right_boxes false) is always filtered so, and there the stereo
        matching sees the dynamic left keypoints too, so the right image's object keypoints pair with their own
        partners, then are dropped with them.
        """
        source = self.config.box_source
        right = detected[1] if len(detected) > 1 else None
        left_boxes = detected[0].boxes
        right_boxes = None if right is None else right.boxes
        class_names: tuple[str, ...] = tuple(self.frontend.class_names)
        if source == "gt":
            # The labels are image_0's (KITTI's and kitti_synth's), and they mask the right image unmoved: there an
            # object sits a disparity to the left of its box, so the box covers the part that overlaps it (all of
            # one cut by the left border) and drops the static partners in the disparity-wide strip right of it.
            # Masking the right image through the stereo pairing instead (as without the right image's boxes) keeps
            # those partners but lets object keypoints without a left partner pair with occluded static ones: it
            # measured worse on 7 of 11 t_rel lines, so it is not used (docs/experiments.md, "box_source gt").
            no_labels = frame.gt_boxes is None
            left_boxes = np.zeros((0, 6), np.float32) if no_labels else np.asarray(frame.gt_boxes, np.float32)
            right_boxes = left_boxes
            class_names = KITTI_CLASSES
        box_is_dynamic = dynamic_box_mask(left_boxes, class_names, self.config.dynamic_classes)
        if source == "none":
            left = detected[0]
            return _Filtered(left, left.subset(np.zeros(len(left), bool)), left_boxes, box_is_dynamic, right,
                             None if right is None else np.ones(len(right), bool), False, np.zeros(0, bool))
        margin = self.config.box_margin_px
        dynamic_boxes = left_boxes[box_is_dynamic]
        drop_left = keypoints_in_boxes(detected[0].keypoints_px, dynamic_boxes, margin)
        near_box = dynamic_boxes[:, 3] - dynamic_boxes[:, 1] >= NEAR_BOX_HEIGHT_SHARE * frame.left.shape[0]
        near = keypoints_in_boxes(detected[0].keypoints_px, dynamic_boxes[near_box], margin)
        right_static = None
        model_pair = right is not None and source == "model"
        carry_over = model_pair and not self.config.stereo_right_boxes
        if model_pair and self.config.carries_over:
            carried = self._carried_over(detected[0], drop_left)
            drop_left |= carried
            near |= carried
        if carry_over:
            right_static = np.ones(len(right), bool)
        elif right is not None:
            right_dynamic = dynamic_box_mask(right_boxes, class_names, self.config.dynamic_classes)
            right_static = ~keypoints_in_boxes(right.keypoints_px, right_boxes[right_dynamic], margin)
        return _Filtered(detected[0].subset(~drop_left), detected[0].subset(drop_left), left_boxes, box_is_dynamic,
                         right, right_static, carry_over, near[drop_left])

    def _carried_over(self, left: Features, in_boxes: np.ndarray) -> np.ndarray:
        """Bool per left keypoint outside the boxes: it matches (mutual NN among the pairs within
        CARRY_OVER_RADIUS_PX) one that was dynamic, on a near vehicle, in the previous frame."""
        carried = np.zeros(len(left), bool)
        if self._previous_dynamic is None or not self._previous_dynamic.near.any() or in_boxes.all():
            return carried
        previous = self._previous_dynamic.features.subset(self._previous_dynamic.near)
        outside = np.flatnonzero(~in_boxes)
        current = left.subset(outside)
        before, now = previous.keypoints_px, current.keypoints_px
        near = np.nonzero((np.abs(before[:, 0:1] - now[:, 0]) <= CARRY_OVER_RADIUS_PX)
                          & (np.abs(before[:, 1:2] - now[:, 1]) <= CARRY_OVER_RADIUS_PX))
        carried[outside[self._match(previous, current, near).index_b]] = True
        return carried

    def _rectified(self, features: Features, side: int) -> Features:
        """Features with their keypoints moved into the rectified camera (the same object for rectified images)."""
        if self.camera.is_rectified:
            return features
        return dataclasses.replace(features, keypoints_px=self.camera.rectify(features.keypoints_px, side))

    def _match(self, features_a: Features, features_b: Features,
               candidates: tuple[np.ndarray, np.ndarray] | None = None) -> Matches:
        config = self.config
        return match_features(features_a, features_b, config.max_l2_distance, config.max_hamming_distance,
                              config.ratio_test, candidates)

    def _stereo_points(self, filtered: _Filtered, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """The stereo points (NaN rows: none) of the static left keypoints, matched among the right keypoints outside
        the right image's dynamic boxes (with the dynamic ones in carry-over mode), and, for the box motion check,
        of the dynamic left keypoints, matched among all right keypoints (else all NaN)."""
        assert filtered.right is not None and filtered.right_static is not None
        left = filtered.left.joined(filtered.dynamic)
        is_static = np.arange(len(left)) < len(filtered.left)
        groups = [(np.ones(len(left), bool) if filtered.carry_over else is_static, filtered.right_static)]
        if self.config.box_motion_check:
            groups.append((~is_static, np.ones(len(filtered.right), bool)))
        points = self._triangulate(self._rectified(left, 0), self._rectified(filtered.right, 1), frame, groups)
        dynamic_points = points[1] if self.config.box_motion_check else np.full((len(filtered.dynamic), 3), np.nan)
        return points[0][:len(filtered.left)], dynamic_points

    def _triangulate(self, left: Features, right: Features, frame: Frame,
                     groups: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        """Per group (bool masks over the left and the right keypoints): N×3 points (previous-frame coordinates for
        the next step) of its left keypoints, each matched (mutual NN) among the group's right keypoints only; NaN
        rows without a usable stereo match (stereo_matches); the sub-pixel disparities are found in one pass."""
        config = self.config
        pairs = stereo_matches(left, right, config, groups)
        index_left, index_right = (np.concatenate([getattr(p, side) for p in pairs]) for side in ("index_a", "index_b"))
        group_of = np.repeat(np.arange(len(groups)), [len(p) for p in pairs])
        keypoints_left = left.keypoints_px[index_left]
        keypoints_right = right.keypoints_px[index_right]
        disparity = (keypoints_left[:, 0] - keypoints_right[:, 0]).astype(np.float64)
        usable = np.ones(len(index_left), bool)
        if config.stereo_patch_radius_px > 0 and self.camera.is_rectified:  # patches need rectified images
            disparity, usable = refine_disparities(_gray(frame.left), _gray(frame.right), keypoints_left,
                                                   keypoints_right, config.stereo_patch_radius_px,
                                                   config.stereo_search_radius_px)
        usable &= disparity >= config.min_disparity_px
        points = triangulate_rectified(self.camera, keypoints_left[usable], disparity[usable])
        near = points[:, 2] <= config.max_depth_m
        index_left, group_of = index_left[usable][near], group_of[usable][near]
        points_cam = [np.full((len(left), 3), np.nan) for _ in groups]
        for group, points_of_group in enumerate(points_cam):
            points_of_group[index_left[group_of == group]] = points[near][group_of == group]
        return [points_of_group[left_mask] for points_of_group, (left_mask, _) in zip(points_cam, groups, strict=True)]

    def _points_of(self, temporal: Matches) -> np.ndarray:
        """The previous frame's point (NaN: none) of each temporal match."""
        return np.zeros((0, 3)) if self._previous is None else self._previous.points_cam[temporal.index_a]

    def _estimate_step(self, keypoints_px: np.ndarray, points_prev: np.ndarray, index_cur: np.ndarray,
                       interval_s: float, initial_T_prev_cam: np.ndarray | None = None,
                       ) -> tuple[TrackingState, np.ndarray, np.ndarray]:
        """(state, T_prev_cam, the indices of the keypoints that are the estimate's inliers) of this stereo frame,
        interval_s after the previous one, from its correspondences: the previous frame's points (NaN rows: none)
        seen at keypoints_px[index_cur], by PnP RANSAC, or refined from initial_T_prev_cam; a LOST step is the
        configured guess. A RANSAC step that is WEAK and lies farther from the prediction than the platform can move
        in interval_s goes through the motion prior check."""
        no_inliers = np.zeros(0, np.int64)
        if self._previous is None:
            return TrackingState.INITIALIZING, np.eye(4), no_inliers
        config = self.config
        estimate: MotionEstimate | None = None
        has_depth = np.isfinite(points_prev).all(axis=1)
        used = index_cur[has_depth]  # the current keypoints of the correspondences given to PnP
        if has_depth.sum() >= config.lost_inliers:
            estimate = estimate_pnp(points_prev[has_depth], keypoints_px[used], self.camera, config,
                                    initial_T_prev_cam, regrow_consensus=True)
        max_step_change_m = self._step_change_bound(interval_s)
        refused: np.ndarray | None = None  # the prediction a step was refused against
        if estimate is not None and initial_T_prev_cam is None and estimate.num_inliers < config.min_inliers \
                and np.isfinite(max_step_change_m):
            prediction = self._prediction(interval_s)
            if _off_prediction(estimate.T_prev_cam, prediction, max_step_change_m):
                # A weak step the platform cannot make: most likely fitted to a moving object the boxes missed (a
                # van moving with the camera), whose points lie off the prediction, so the step is estimated again
                # from the prediction on the correspondences that fit it. A step with min_inliers inliers is trusted
                # as it is.
                refused = prediction
                estimate = estimate_pnp(points_prev[has_depth], keypoints_px[used], self.camera, config, prediction)
                # refined back onto the object: no step to trust
                if estimate is not None and _off_prediction(estimate.T_prev_cam, prediction, max_step_change_m):
                    estimate = None
        inliers = no_inliers if estimate is None else used[estimate.inliers]
        if estimate is None or estimate.num_inliers < config.lost_inliers:
            return TrackingState.LOST, self._lost_guess(interval_s, refused), inliers
        state = TrackingState.OK if estimate.num_inliers >= config.min_inliers else TrackingState.WEAK
        return state, estimate.T_prev_cam, inliers

    def _step_change_bound(self, interval_s: float) -> float:
        """How far (m) a step of interval_s may lie from the constant-velocity prediction: max_acceleration_mps2·dt²
        (inf: the check is off, no step was estimated yet, or the stamps do not advance)."""
        a_max = self.config.max_acceleration_mps2
        if a_max == 0 or not self._good_steps or interval_s <= 0:
            return np.inf
        return a_max * interval_s * interval_s

    def _prediction(self, interval_s: float) -> np.ndarray:
        """The motion prior check's constant-velocity prediction over interval_s: of the last PRIOR_STEPS good
        steps, each over interval_s, the one whose translation is nearest the others' (one wrong step, trusted for its
        inliers, does not become the prior)."""
        steps = [good.over(interval_s) for good in self._good_steps]
        translations = np.array([step[:3, 3] for step in steps])
        spread = np.linalg.norm(translations[:, None] - translations[None], axis=2).sum(axis=1)
        return steps[int(np.argmin(spread))]

    def _pool(self, temporal: Matches) -> tuple[Features, np.ndarray, np.ndarray]:
        """The previous keypoints a dynamic keypoint may match (descriptors, stereo points, track ids; -1: none):
        the previous static ones this frame's static keypoints did not match, then the previous dynamic ones."""
        assert self._previous is not None and self._previous_dynamic is not None
        unmatched = np.ones(len(self._previous.features), bool)
        unmatched[temporal.index_a] = False
        dynamic = self._previous_dynamic
        return (self._previous.features.subset(unmatched).joined(dynamic.features),
                np.concatenate([self._previous.points_cam[unmatched], dynamic.points_cam]),
                np.concatenate([self._previous.track_ids[unmatched], np.full(len(dynamic.features), -1, np.int32)]))

    def _static_boxes(self, filtered: _Filtered, dynamic_points: np.ndarray, temporal: Matches,
                      T_prev_cam: np.ndarray) -> _StaticBoxes | None:
        """The box motion check (stereo, after an OK pose from the static keypoints): which dynamic boxes move with
        the static world, and which dynamic keypoints rejoin the static set: inside such a box and no other dynamic
        box, or, with dynamic_carry_over, carried over from the previous frame (in no box) and fitting the motion
        itself (the static background a box's edge passed on; without it a carried keypoint stays dynamic)."""
        if self._previous_dynamic is None or len(filtered.dynamic) == 0:
            return None
        pool, pool_points, pool_track_ids = self._pool(temporal)
        matches = self._match(pool, filtered.dynamic)
        points_prev, points_cur = pool_points[matches.index_a], dynamic_points[matches.index_b]
        has_points = np.isfinite(points_prev).all(axis=1) & np.isfinite(points_cur).all(axis=1)
        tested = np.zeros(len(filtered.dynamic), bool)
        fitting = np.zeros(len(filtered.dynamic), bool)
        tested[matches.index_b[has_points]] = True
        fitting[matches.index_b[has_points]] = stereo_reprojection_errors_px(
            self.camera, T_prev_cam, points_prev[has_points], points_cur[has_points]) <= self.config.pnp_reprojection_px
        dynamic_boxes = np.flatnonzero(filtered.dynamic_box_mask)
        in_box = keypoints_in_each_box(filtered.dynamic.keypoints_px, filtered.boxes[dynamic_boxes],
                                       self.config.box_margin_px)
        static = static_boxes(in_box, tested, fitting)
        static_box = np.zeros(len(filtered.boxes), bool)
        static_box[dynamic_boxes[static]] = True
        rejoin = in_box[:, static].any(axis=1) & ~in_box[:, ~static].any(axis=1)
        if self.config.dynamic_carry_over:  # a carried keypoint (in no box) that fits the motion itself
            rejoin |= ~in_box.any(axis=1) & tested & fitting
        kept = rejoin[matches.index_b]
        position = np.cumsum(rejoin) - 1  # a dynamic keypoint's index among the rejoining ones
        return _StaticBoxes(rejoin, static_box,
                            Matches(np.arange(kept.sum()), position[matches.index_b[kept]], matches.distances[kept]),
                            pool_points[matches.index_a[kept]], pool_track_ids[matches.index_a[kept]])

    def _mono_step(self, mono: MonoStep, gt_step_length_m: float | None
                   ) -> tuple[TrackingState, np.ndarray, np.ndarray, np.ndarray, int]:
        """(state, T_prev_cam, inlier keypoints, points in the current camera frame, ground points) of a mono
        frame; with scale_source 'gt' the step is rescaled to the ground-truth length, with 'camera_height' the
        step and the points are in metres by the ground scale after this frame's ground plane (its inliers: the
        ground points; 0 where none was fitted)."""
        assert self._mono is not None
        step = mono.T_prev_cam  # when LOST, the map's constant-velocity guess
        if mono.state is TrackingState.LOST and self.config.lost_motion == "identity":
            step = np.eye(4)
        if self.config.scale_source == "gt":
            length = float(np.linalg.norm(step[:3, 3]))
            step = _scaled(step, gt_step_length_m / length if length > 0 else 0.0)
        T_cam_map = invert_transform(self._mono.T_map_cam)
        points_cam = mono.points_map @ T_cam_map[:3, :3].T + T_cam_map[:3, 3]
        ground_points = 0
        if self._ground is not None:
            if mono.scale_restarted:
                self._ground.restart()
            if mono.state in (TrackingState.OK, TrackingState.WEAK):
                plane = self._ground.update(points_cam)
                ground_points = plane.inliers if plane is not None else 0
            step = _scaled(step, self._ground.scale)
            points_cam = points_cam * self._ground.scale
        return mono.state, step, mono.inliers, points_cam, ground_points

    def _lost_guess(self, interval_s: float, refused: np.ndarray | None = None) -> np.ndarray:
        """A LOST step: standing still (identity), or with constant_velocity the motion prior check's prediction
        where the check refused the step (the last good step may be a wrong WEAK one within the bound, which the
        prediction, their medoid, is not), else the last good step over interval_s."""
        if self.config.lost_motion != "constant_velocity" or not self._good_steps:
            return np.eye(4)
        return refused if refused is not None else self._good_steps[-1].over(interval_s)

    def _check_step_length(self, gt_step_length_m: float | None) -> None:
        """Mono with scale_source 'gt' needs the ground-truth length of every step."""
        if self.config.scale_source != "gt":
            return
        if gt_step_length_m is None or not np.isfinite(gt_step_length_m) or gt_step_length_m < 0:
            raise InputError(
                f"mono VO with scale_source='gt' needs gt_step_length_m >= 0 for every frame, got "
                f"{gt_step_length_m}: pass the ground-truth step length or use scale_source='map'"
            )


def _scaled(T_prev_cam: np.ndarray, length_m: float) -> np.ndarray:
    T = T_prev_cam.copy()
    T[:3, 3] *= length_m
    return T


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def _off_prediction(T_prev_cam: np.ndarray, prediction: np.ndarray, max_step_change_m: float) -> bool:
    """The step's translation is farther from the constant-velocity prediction than the platform can move."""
    return bool(np.linalg.norm(T_prev_cam[:3, 3] - prediction[:3, 3]) > max_step_change_m)


def _elapsed_ms(start: float) -> float:
    return (time.perf_counter() - start) * 1000.0
