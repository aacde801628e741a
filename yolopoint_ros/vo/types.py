"""What crosses the VO engine's boundary: the input Frame and the output FrameResult."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from yolopoint_ros.features.base import Features


class TrackingState(enum.Enum):
    INITIALIZING = "initializing"  # first frame after start or reset (mono: until the two-view initialisation)
    OK = "ok"
    WEAK = "weak"  # few inliers: pose kept, covariance inflated
    LOST = "lost"  # motion could not be estimated: constant-velocity guess, re-initialising


@dataclass(frozen=True)
class Frame:
    """One camera frame: the left image, the right one in stereo mode, and optional ground-truth boxes.

    Images are H×W uint8 or H×W×3 uint8 BGR. gt_boxes: M×6 float32 like Features.boxes (used when the
    dynamic filter's box source is `gt`).
    """

    stamp_s: float
    left: np.ndarray
    right: np.ndarray | None = None
    gt_boxes: np.ndarray | None = None
    index: int = 0


@dataclass
class FrameResult:
    """The VO engine's answer for one frame. Poses are 4×4 T_world_cam (camera-0 frame, z forward)."""

    stamp_s: float
    index: int
    T_world_cam: np.ndarray
    T_prev_cam: np.ndarray  # motion of this step: pose of the current camera in the previous camera frame
    state: TrackingState
    features: Features  # static keypoints (after the dynamic filter) of the left image
    track_ids: np.ndarray  # int32 per static keypoint, stable while tracked
    dynamic_keypoints_px: np.ndarray  # K×2 left-image keypoints removed by the dynamic filter (a box found static
    # by the box motion check gives its keypoints back to `features`)
    boxes: np.ndarray  # M×6 boxes used by the filter (model or gt)
    dynamic_box_mask: np.ndarray  # bool per box: its keypoints were removed (a dynamic class, not found static by
    # the box motion check)
    num_matches: int
    num_inliers: int
    covariance: np.ndarray  # 6×6, (x, y, z, rot_x, rot_y, rot_z) of the step, in the camera frame
    points_cam: np.ndarray  # N×3 per static keypoint, triangulated this frame (camera frame, m); NaN rows: none
    inlier_mask: np.ndarray  # bool per static keypoint: an inlier of this frame's pose (False when LOST)
    timings_ms: dict[str, float] = field(default_factory=dict)  # frontend, filter, matching, pose
    map_points: int = 0  # mono: map points on this frame's keypoints (0 in stereo: no map)
    scale_restarted: bool = False  # mono: this frame re-initialised after a loss, with a new scale
    ground_points: int = 0  # mono, scale_source camera_height: inliers of this frame's ground plane (0: none fitted)
    scale_correction: float = 1.0  # mono, scale_source camera_height: metres per map unit applied to the steps
