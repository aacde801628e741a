"""VOConfig: every tunable of the VO engine in one frozen, validated dataclass."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from yolopoint_ros.classes import DEFAULT_DYNAMIC_CLASSES
from yolopoint_ros.errors import ConfigError

MODES = ("stereo", "mono")
BOX_SOURCES = ("model", "gt", "none")
ESSENTIAL_METHODS = ("ransac", "usac")
SCALE_SOURCES = ("map", "gt", "camera_height")


@dataclass(frozen=True)
class VOConfig:
    """Configuration of VisualOdometry. Units are pixels, metres, degrees unless a name says otherwise."""

    # 'stereo': left-right triangulation + PnP (metric); 'mono': a two-view initialisation, then PnP against
    # triangulated points (one scale per initialisation, from scale_source).
    mode: str = "stereo"
    # Where the dynamic filter's boxes come from: the frontend ('model'), Frame.gt_boxes ('gt'), or no
    # filtering ('none').
    box_source: str = "model"
    # Class names whose boxes remove keypoints (matched against frontend.class_names or KITTI_CLASSES).
    dynamic_classes: tuple[str, ...] = DEFAULT_DYNAMIC_CLASSES
    # Boxes grow by this many pixels on every side before filtering, [0, 200].
    box_margin_px: float = 5.0
    # Stereo: test each dynamic box against the motion estimated from the keypoints outside the boxes (frames in
    # state OK only). A box whose keypoints fit it (vo/box_motion.py: most of those with a temporal match and a
    # stereo point within pnp_reprojection_px in both images, at least 6 of them) is static for the frame, a
    # parked car: its keypoints rejoin the static set and the pose is estimated again with them. Ignored in mono.
    # On by default: better or level with the model's boxes on every development and held-out seed measured, at
    # 3-6 ms per frame (docs/experiments.md, "Parked cars").
    box_motion_check: bool = True
    # Mutual-NN matching of float unit descriptors: largest accepted L2 distance, (0, 2] (SuperPoint 0.7).
    max_l2_distance: float = 0.7
    # Mutual-NN matching of packed binary descriptors: largest accepted Hamming distance in bits, [1, 512].
    max_hamming_distance: int = 64
    # Lowe ratio test (best / second-best distance) when > 0; 0 disables it. [0, 1).
    ratio_test: float = 0.0
    # Stereo: largest |v_left - v_right| of a left-right match in a rectified pair, px, [0, 20].
    epipolar_tolerance_px: float = 1.5
    # Stereo: accepted disparity range u_left - u_right in px, 0 < min_disparity_px < max_disparity_px.
    min_disparity_px: float = 1.0
    max_disparity_px: float = 256.0
    # Stereo: triangulated points farther than this are not used for PnP, m, (0, 1e4].
    max_depth_m: float = 80.0
    # Stereo: sub-pixel disparity by a zero-mean SAD row search, patch radius px [0, 15] (0 = use the
    # keypoint positions as matched) and search radius px [1, 10] around the matched right keypoint.
    stereo_patch_radius_px: int = 5
    stereo_search_radius_px: int = 2
    # Stereo: detect objects in the right image too, whose own boxes then mask its keypoints. False runs it through
    # the keypoint part of the network only (~a fifth less network work per pair, but since the pair runs as two
    # one-thread runs side by side, 17 Dec session 16, no less time: bench/README.md) and filters by carrying over: a
    # left keypoint matching one that was dynamic in the previous frame stays dynamic, and the stereo matching sees
    # the dynamic left keypoints too, so the right image's object keypoints pair with them and are dropped. Not the
    # default: with the near-vehicle carry-over (17 Dec) README seed 0 `urban` 0.1624 -> 0.1520 % but `highway`
    # 0.8987 -> 1.2615 and `alongside` 5.29 -> 6.99 %, dev `alongside` s8 6.88 -> 16.34 % (docs/experiments.md, "The
    # right image without its Detect part at today's defaults").
    stereo_right_boxes: bool = True
    # Stereo, the model's boxes: the carry-over (always on with stereo_right_boxes false) of a vehicle near the camera.
    # A left keypoint outside this frame's dynamic boxes that matches (mutual NN within 30 px) one that was dynamic in
    # the previous frame and on a near vehicle (in a dynamic box at least half the image tall, or carried over from
    # one) stays dynamic, so the part of a truck beside the camera outside its box, or the truck while the detector
    # misses it, stays masked while its keypoints are tracked; with the box motion check a carried keypoint whose own
    # stereo point fits the motion rejoins the static set (stereo_right_boxes false alone keeps it dynamic). On by
    # default: `alongside` 2-3x better (README seed 0 11.39 -> 5.29 %, 98 % of what gt boxes recover; dev seeds 89 /
    # 91 %), `urban` and `highway` level or better on every development seed and README seed 0; carrying every
    # vehicle's keypoints (before the near rule) moved `urban` both ways (docs/experiments.md, "A carry-over for near
    # vehicles only").
    dynamic_carry_over: bool = True
    # PnP RANSAC: reprojection threshold px (0, 50], iterations [10, 100000], confidence (0, 1).
    pnp_reprojection_px: float = 1.0
    pnp_iterations: int = 200
    pnp_confidence: float = 0.999
    # Stereo: the motion prior check (0 = off). A WEAK PnP step (fewer than min_inliers inliers) whose translation lies
    # farther than max_acceleration_mps2·dt² (dt: the frame interval from the stamps) from the constant-velocity
    # prediction (of the last 3 good steps, each scaled to this frame's interval dt, the one with the medoid
    # translation) is one the platform cannot make,
    # most likely fitted to a moving object the boxes missed: the step is refined from the prediction on the
    # correspondences that fit it instead, and the frame is LOST with the prediction as its step when fewer than
    # lost_inliers do or the refinement leaves the bound. [0, 1e4] m/s². 65 (0.65 m per step at 10 Hz): just above the
    # synthetic `urban` ego's largest true distance from the prediction (0.645 m, dev seed 7; highway / alongside
    # 0.07 m), below the 0.7-1.6 m of the WEAK steps that follow a missed vehicle on `highway` / `alongside` (130 let
    # those under 1.3 m through); with the LOST step the prediction, t_rel on the dev worlds and README seed 0:
    # `highway` s0 0.90 -> 0.78 %, s5 1.70 -> 0.66 %, `alongside` 2-2.4x better, `urban` identical
    # (docs/experiments.md, "The motion prior's bound for WEAK steps").
    max_acceleration_mps2: float = 65.0
    # Refine the RANSAC pose with cv2.solvePnPRefineLM on its inliers.
    pnp_refine: bool = True
    # Fewer inliers than this gives state WEAK (pose kept, covariance inflated), >= 6.
    min_inliers: int = 30
    # Fewer matches/inliers than this is a failure: state LOST, [5, min_inliers].
    lost_inliers: int = 8
    # Mono: cv2.findEssentialMat method 'ransac' or 'usac' (USAC_MAGSAC), its threshold px (0, 20] and
    # confidence (0, 1).
    essential_method: str = "ransac"
    essential_threshold_px: float = 1.0
    essential_confidence: float = 0.999
    # Mono: 'map' (the scale is fixed once, at initialisation: the first baseline has length
    # mono_initial_baseline_m; metric only if that is the true distance), 'camera_height' (metric: each tracked
    # frame fits the ground plane to the map points below the camera and moves the scale toward the one that puts
    # the camera mono_camera_height_m above it, by mono_ground_gain; a car on a flat road; vo/ground_scale.py)
    # or 'gt' (each step's translation is scaled to the ground-truth step length the caller passes to process():
    # the paper's protocol).
    scale_source: str = "map"
    # Mono, scale_source 'camera_height': the camera's height above the ground, m (0, 100] (KITTI and the synthetic
    # worlds: 1.65), and the filter's gain per accepted ground plane (0, 1] (the log scale moves this share of the way
    # to the measured one).
    mono_camera_height_m: float = 1.65
    mono_ground_gain: float = 0.3
    # Mono: length given to the first initialisation's baseline, m (0, 1e4] (a known first-step distance).
    mono_initial_baseline_m: float = 1.0
    # Mono: an initialisation needs this parallax (deg, (0, 45]) at its mono_init_min_points-th most parallax
    # point, [20, 10000] of them triangulated; a new map point needs this parallax from its track's first view.
    mono_min_parallax_deg: float = 1.0
    mono_init_min_points: int = 50
    # Mono: reprojection threshold of the PnP against map points and of new points in both views, px (0, 50]
    # (looser than stereo's: a mono point's depth comes from a short baseline).
    mono_reprojection_px: float = 2.0
    # Mono: where the frame pair's two-view motion was ambiguous (rejected by the map) and PnP was kept, refine the
    # PnP pose jointly with its map points on their reprojection errors (a Cauchy scale of mono_reprojection_px)
    # here, in the previous frame and in their tracks' first views.
    mono_local_refinement: bool = True
    # On LOST: 'constant_velocity' repeats the last good step (stereo: scaled to this frame's interval, its rotation
    # vector and translation times dt / the step's dt, as a node that drops frames makes steps of 2-3 intervals),
    # 'identity' stands still.
    lost_motion: str = "constant_velocity"
    # Step covariance at reference_inliers inliers: sigma of translation (m, > 0) and rotation (deg, > 0);
    # it scales with reference_inliers / inliers. A LOST step's sigmas are the guessed step's own length and
    # angle on top of a one-inlier step's, its variances times lost_covariance_scale (>= 1).
    sigma_translation_m: float = 0.02
    sigma_rotation_deg: float = 0.1
    reference_inliers: int = 200
    lost_covariance_scale: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ConfigError(f"VOConfig.{f.name}={value} must be a finite number")
            if f.type == "int" and (isinstance(value, bool) or not isinstance(value, int)):
                raise ConfigError(f"VOConfig.{f.name}={value!r} must be an integer")
            if f.type == "bool" and not isinstance(value, bool):
                raise ConfigError(f"VOConfig.{f.name}={value!r} must be true or false")
        _choice("mode", self.mode, MODES)
        _choice("box_source", self.box_source, BOX_SOURCES)
        _choice("essential_method", self.essential_method, ESSENTIAL_METHODS)
        _choice("scale_source", self.scale_source, SCALE_SOURCES)
        _choice("lost_motion", self.lost_motion, ("constant_velocity", "identity"))
        if isinstance(self.dynamic_classes, str) or not all(isinstance(c, str) for c in self.dynamic_classes):
            raise ConfigError(
                f"VOConfig.dynamic_classes={self.dynamic_classes!r} must be a tuple of class names, "
                "e.g. ('Car', 'Pedestrian')"
            )
        object.__setattr__(self, "dynamic_classes", tuple(self.dynamic_classes))
        _range("box_margin_px", self.box_margin_px, 0.0, 200.0)
        _range("max_l2_distance", self.max_l2_distance, 0.0, 2.0, low_open=True)
        _range("max_hamming_distance", self.max_hamming_distance, 1, 512)
        _range("ratio_test", self.ratio_test, 0.0, 1.0, high_open=True)
        _range("epipolar_tolerance_px", self.epipolar_tolerance_px, 0.0, 20.0)
        _range("min_disparity_px", self.min_disparity_px, 0.0, 4096.0, low_open=True)
        _range("max_disparity_px", self.max_disparity_px, self.min_disparity_px, 4096.0, low_open=True)
        _range("max_depth_m", self.max_depth_m, 0.0, 1.0e4, low_open=True)
        _range("stereo_patch_radius_px", self.stereo_patch_radius_px, 0, 15)
        _range("stereo_search_radius_px", self.stereo_search_radius_px, 1, 10)
        _range("pnp_reprojection_px", self.pnp_reprojection_px, 0.0, 50.0, low_open=True)
        _range("max_acceleration_mps2", self.max_acceleration_mps2, 0.0, 1.0e4)
        _range("pnp_iterations", self.pnp_iterations, 10, 100000)
        _range("pnp_confidence", self.pnp_confidence, 0.0, 1.0, low_open=True, high_open=True)
        _range("min_inliers", self.min_inliers, 6, 100000)
        _range("lost_inliers", self.lost_inliers, 5, self.min_inliers)
        _range("essential_threshold_px", self.essential_threshold_px, 0.0, 20.0, low_open=True)
        _range("essential_confidence", self.essential_confidence, 0.0, 1.0, low_open=True, high_open=True)
        _range("mono_initial_baseline_m", self.mono_initial_baseline_m, 0.0, 1.0e4, low_open=True)
        _range("mono_camera_height_m", self.mono_camera_height_m, 0.0, 100.0, low_open=True)
        _range("mono_ground_gain", self.mono_ground_gain, 0.0, 1.0, low_open=True)
        _range("mono_min_parallax_deg", self.mono_min_parallax_deg, 0.0, 45.0, low_open=True)
        _range("mono_init_min_points", self.mono_init_min_points, 20, 10000)
        _range("mono_reprojection_px", self.mono_reprojection_px, 0.0, 50.0, low_open=True)
        _range("sigma_translation_m", self.sigma_translation_m, 0.0, 1.0e3, low_open=True)
        _range("sigma_rotation_deg", self.sigma_rotation_deg, 0.0, 180.0, low_open=True)
        _range("reference_inliers", self.reference_inliers, 1, 100000)
        _range("lost_covariance_scale", self.lost_covariance_scale, 1.0, 1.0e12)

    @property
    def carries_over(self) -> bool:
        """Stereo, the model's boxes: whether dynamic keypoints are carried over to the next frame
        (dynamic_carry_over, or always without the right image's boxes)."""
        return self.dynamic_carry_over or not self.stereo_right_boxes


def _choice(name: str, value: object, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"VOConfig.{name}={value!r} is not one of {', '.join(choices)}")


def _range(name: str, value: object, low: float, high: float, low_open: bool = False,
           high_open: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"VOConfig.{name}={value!r} must be a number in [{low}, {high}]")
    too_low = value <= low if low_open else value < low
    too_high = value >= high if high_open else value > high
    if too_low or too_high:
        interval = f"{'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
        raise ConfigError(f"VOConfig.{name}={value} is out of range {interval}")
