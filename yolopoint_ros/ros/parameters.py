"""vo_node's parameters as data: name, default, description, range; VOConfig defaults come from VOConfig."""

from __future__ import annotations

import dataclasses
import json
import math
import textwrap
from dataclasses import dataclass

from yolopoint_ros.features.yolopoint_config import BACKENDS, OFFICIAL_SETTINGS, RESIZE_MODES, WEIGHT_SETTINGS
from yolopoint_ros.features.yolopoint_config import DEFAULTS as YOLOPOINT_DEFAULTS
from yolopoint_ros.vo.config import VOConfig

ParamValue = bool | int | float | str | tuple[str, ...] | tuple[float, ...]

_VO_DEFAULTS = {f.name: f.default for f in dataclasses.fields(VOConfig)}
YOLOPOINT_PREFIX = "yolopoint."  # the frontend's settings, a parameter namespace (`yolopoint:` in YAML)
# The value of a `yolopoint.*` parameter that follows the weights (WEIGHT_SETTINGS) meaning "as the weights say".
# A sentinel rather than an unset (typed, valueless) parameter: rclpy's parameter service answers a request that
# names an unset parameter with no values at all, which breaks `ros2 param get` and `ros2 param dump`.
FROM_WEIGHTS = -1


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter. `low`/`high` give the inclusive range of numbers, `choices` the allowed strings."""

    name: str
    default: ParamValue
    description: str
    read_only: bool = True
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    allow_empty: bool = True  # False: an empty string is refused (a frame id must name a frame)
    size: int | None = None  # the length a list value must have (a vector)
    # A YOLOPoint setting that follows the weights: its default, FROM_WEIGHTS, leaves the value to them.
    follows_weights: bool = False

    def check(self, value: object) -> str | None:
        """Why `value` is refused for this parameter, or None when it is fine."""
        if not self.allow_empty and value == "":
            return f"parameter {self.name} must not be empty: give a name such as {self.default!r}"
        if self.choices and value not in self.choices:
            return f"parameter {self.name}={value!r} is not one of {', '.join(self.choices)}"
        if self.low is not None and isinstance(value, int | float) and not self.low <= value <= self.high:
            return f"parameter {self.name}={value} is out of range [{self.low}, {self.high}]"
        if self.follows_weights and isinstance(value, int | float) and FROM_WEIGHTS < value < 0:
            return (f"parameter {self.name}={value} is out of range: use {FROM_WEIGHTS} (from the weights) or a "
                    f"value in [0, {self.high}]")
        if self.size is not None and (len(value) != self.size or not all(math.isfinite(v) for v in value)):
            return (f"parameter {self.name}={list(value)} must hold {self.size} finite numbers, "
                    f"e.g. {list(self.default)}")
        return None


def _vo(name: str, description: str, low: float | None = None, high: float | None = None,
        choices: tuple[str, ...] = ()) -> ParamSpec:
    """A read-only parameter that maps 1:1 onto the VOConfig field of the same name."""
    return ParamSpec(name, _VO_DEFAULTS[name], description, True, low, high, choices)


NODE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("frontend", "yolopoint", "feature frontend: yolopoint, orb or sift",
              choices=("yolopoint", "orb", "sift")),
    ParamSpec("weights", "", "YOLOPoint checkpoint (.pth.tar) of the yolopoint frontend; empty = the bundled "
              "YOLOPointN_synth"),
    ParamSpec("num_features", 2000, "keypoints per image of the orb and sift frontends", low=1, high=100000),
    ParamSpec("device", "auto", "torch device of the yolopoint frontend: auto, cpu or cuda",
              choices=("auto", "cpu", "cuda")),
    ParamSpec("input_qos", "sensor_data",
              "QoS of the image/camera_info subscriptions: sensor_data (best effort) or reliable",
              choices=("sensor_data", "reliable")),
    ParamSpec("image_transport", "raw", "raw: sensor_msgs/Image on `image`; compressed: sensor_msgs/CompressedImage "
              "(JPEG/PNG) on `image/compressed` (image_transport's name, after remapping `image`)",
              choices=("raw", "compressed")),
    ParamSpec("rectified_images", True, "true: the images are rectified (image_proc's image_rect, KITTI), P is used; "
              "false: raw images, keypoints are undistorted with camera_info's D, R and P before matching"),
    ParamSpec("stereo_queue_size", 10, "left/right images kept while waiting for the other image of a stamp",
              low=1, high=1000),
    ParamSpec("stereo_max_interval_s", 0.0, "stereo: largest stamp difference of a left/right pair; 0 = identical "
              "stamps (hardware-synchronised cameras); for free-running cameras keep it under half the frame period",
              low=0.0, high=1.0),
    ParamSpec("stereo_baseline_m", 0.0, "stereo: baseline (m) for a right camera_info whose P has no Tx "
              "(P[0,3] = 0); 0 = take it from the right camera_info", low=0.0, high=100.0),
    ParamSpec("odom_frame", "odom", "frame_id of ~/odometry, ~/path and the parent of /tf", read_only=False,
              allow_empty=False),
    ParamSpec("base_frame", "base_link", "the robot's body frame (REP-105): child_frame_id of ~/odometry and /tf, "
              "parent of the camera frame (the image's frame_id) on /tf_static", read_only=False, allow_empty=False),
    ParamSpec("publish_tf", True, "publish odom_frame -> base_frame on /tf per frame and base_frame -> camera on "
              "/tf_static", read_only=False),
    ParamSpec("camera_mount_xyz", (0.0, 0.0, 0.0), "mounting base_frame -> camera: the camera's position (m) in "
              "base_frame axes", size=3),
    ParamSpec("camera_mount_rpy", (0.0, 0.0, 0.0), "mounting base_frame -> camera: roll, pitch, yaw (rad) of the "
              "camera's body axes (x forward) in base_frame axes; the optical rotation (z forward) is added",
              size=3),
    ParamSpec("planar", False, "ground robot: odometry constrained to x, y and yaw in odom_frame (z, roll and pitch "
              "zero, as rtabmap's Force3DoF)"),
    ParamSpec("path_length", 1000, "poses kept in ~/path (oldest dropped first)", read_only=False,
              low=1, high=1_000_000),
    ParamSpec("trajectory_file", "",
              "KITTI poses file (the camera's poses in odom, camera axes) written and flushed per frame; "
              "restarted by ~/reset and a bag loop; empty = none"),
)

VO_PARAMS: tuple[ParamSpec, ...] = (
    _vo("mode", "stereo (left-right triangulation + PnP, metric) or mono (two-view initialisation, then PnP "
        "against triangulated points: one scale, not metric)",
        choices=("stereo", "mono")),
    _vo("box_source", "boxes of the dynamic filter: model (the frontend's) or none (no filtering)",
        choices=("model", "none")),
    _vo("dynamic_classes", "class names whose boxes remove keypoints"),
    _vo("box_margin_px", "boxes grow by this many pixels on every side before filtering", 0.0, 200.0),
    _vo("box_motion_check", "stereo: a dynamic box whose keypoints fit the motion of the static ones (a parked "
        "car) is static for the frame: its keypoints are kept and its detection is not dynamic"),
    _vo("max_l2_distance", "largest L2 distance of a float-descriptor match (SuperPoint 0.7)", 0.0, 2.0),
    _vo("max_hamming_distance", "largest Hamming distance (bits) of a binary-descriptor match", 1, 512),
    _vo("ratio_test", "Lowe ratio test threshold; 0 disables it", 0.0, 1.0),
    _vo("epipolar_tolerance_px", "stereo: largest |v_left - v_right| of a left-right match", 0.0, 20.0),
    _vo("min_disparity_px", "stereo: smallest accepted disparity", 0.0, 4096.0),
    _vo("max_disparity_px", "stereo: largest accepted disparity", 0.0, 4096.0),
    _vo("max_depth_m", "stereo: triangulated points farther than this are not used", 0.0, 1.0e4),
    _vo("stereo_right_boxes", "stereo: detect objects in the right image too; false: its keypoints only, "
        "masked through the left image's dynamic keypoints carried over from the previous frame (less network work, "
        "but no faster since the pair runs as two one-thread runs, and less accurate)"),
    _vo("dynamic_carry_over", "stereo, model boxes: a left keypoint matching one that was dynamic in the previous "
        "frame on a near vehicle (a box half the image tall) stays dynamic (a truck beside the camera its box cuts "
        "or misses, while tracked; always on with stereo_right_boxes false)"),
    _vo("pnp_reprojection_px", "PnP RANSAC reprojection threshold", 0.0, 50.0),
    _vo("pnp_iterations", "PnP RANSAC iterations", 10, 100000),
    _vo("pnp_confidence", "PnP RANSAC confidence", 0.0, 1.0),
    _vo("pnp_refine", "refine the PnP pose with Levenberg-Marquardt on its inliers"),
    _vo("max_acceleration_mps2", "stereo: a WEAK PnP step farther than this times dt squared (m/s²; 65: 0.65 m at "
        "10 Hz) from the constant-velocity prediction (a missed moving object) is refined from the prediction "
        "instead, or LOST with the prediction as its step; 0 = off", 0.0, 1.0e4),
    _vo("min_inliers", "fewer inliers than this gives state WEAK (covariance inflated)", 6, 100000),
    _vo("lost_inliers", "fewer matches/inliers than this gives state LOST", 5, 100000),
    _vo("essential_method", "mono initialisation: essential matrix estimator, ransac or usac",
        choices=("ransac", "usac")),
    _vo("essential_threshold_px", "mono initialisation: essential matrix and homography RANSAC threshold", 0.0, 20.0),
    _vo("essential_confidence", "mono initialisation: essential matrix RANSAC confidence", 0.0, 1.0),
    _vo("scale_source", "mono: map (the scale fixed at initialisation, the first baseline's) or camera_height "
        "(metric: the ground plane under the camera at mono_camera_height_m; a car on a flat road)",
        choices=("map", "camera_height")),
    _vo("mono_initial_baseline_m", "mono: length given to the first initialisation's baseline (the map's scale; "
        "metric only if it is the true distance)", 0.0, 1.0e4),
    _vo("mono_camera_height_m", "mono, scale_source camera_height: the camera's height above the ground (KITTI 1.65)",
        0.0, 100.0),
    _vo("mono_ground_gain", "mono, scale_source camera_height: share of the way the scale moves toward each ground "
        "plane's", 0.0, 1.0),
    _vo("mono_min_parallax_deg", "mono: parallax an initialisation and a new map point need", 0.0, 45.0),
    _vo("mono_init_min_points", "mono: points an initialisation must triangulate", 20, 10000),
    _vo("mono_reprojection_px", "mono: PnP and triangulation reprojection threshold", 0.0, 50.0),
    _vo("mono_local_refinement", "mono: refine PnP's pose jointly with its map points where the frame pair's "
        "motion was ambiguous"),
    _vo("lost_motion", "step used when LOST: constant_velocity or identity",
        choices=("constant_velocity", "identity")),
    _vo("sigma_translation_m", "step translation sigma at reference_inliers inliers", 0.0, 1.0e3),
    _vo("sigma_rotation_deg", "step rotation sigma at reference_inliers inliers", 0.0, 180.0),
    _vo("reference_inliers", "inlier count at which the step sigmas apply (they scale with 1/inliers)",
        1, 100000),
    _vo("lost_covariance_scale", "variance factor of a LOST step (whose sigmas are the guessed step's length and "
        "angle on top of a one-inlier step's)", 1.0, 1.0e12),
)

def _yolopoint(name: str, description: str, low: float | None = None, high: float | None = None,
               choices: tuple[str, ...] = ()) -> ParamSpec:
    """A read-only `yolopoint.<name>` parameter that maps onto YoloPointConfig.<name>. One of WEIGHT_SETTINGS
    defaults to FROM_WEIGHTS: the weights decide (their own value, else the official one) unless it is set."""
    default = YOLOPOINT_DEFAULTS[name]
    if name not in WEIGHT_SETTINGS:
        return ParamSpec(YOLOPOINT_PREFIX + name, default, description, True, low, high, choices)
    description += (f"; {FROM_WEIGHTS} = from the weights: the value the checkpoint carries (the bundled model: "
                    f"{default}), else the official {OFFICIAL_SETTINGS[name]}")
    return ParamSpec(YOLOPOINT_PREFIX + name, type(default)(FROM_WEIGHTS), description, True, FROM_WEIGHTS, high,
                     choices, follows_weights=True)


YOLOPOINT_PARAMS: tuple[ParamSpec, ...] = (
    _yolopoint("detection_threshold", "yolopoint: keypoint heatmap probability to keep a point", 0.0, 1.0),
    _yolopoint("nms_radius", "yolopoint: keypoint NMS radius (px)", 0, 64),
    _yolopoint("remove_borders", "yolopoint: points this close to the border are dropped (px)", 0, 256),
    _yolopoint("max_keypoints", "yolopoint: best points kept per image; -1 keeps all", -1, 100000),
    _yolopoint("subpixel", "yolopoint: each kept heatmap peak moved to its sub-pixel position (a parabola "
               "through the log heatmap and its neighbours, per axis)"),
    _yolopoint("conf_thres_box", "yolopoint: objectness x class score to keep a box", 0.0, 1.0),
    _yolopoint("iou_thres_box", "yolopoint: box NMS IoU threshold", 0.0, 1.0),
    _yolopoint("agnostic_nms", "yolopoint: box NMS across classes"),
    _yolopoint("max_det", "yolopoint: boxes kept per image", 1, 100000),
    _yolopoint("resize_mode", "yolopoint: crop (official centre crop to multiples of 32) or pad",
               choices=RESIZE_MODES),
    _yolopoint("fp16", "yolopoint: half-precision network on CUDA"),
    _yolopoint("backend", "yolopoint: how the network runs; auto = the fastest measured", choices=BACKENDS),
)

ALL_PARAMS: tuple[ParamSpec, ...] = NODE_PARAMS + VO_PARAMS + YOLOPOINT_PARAMS


def yolopoint_settings_from(values: dict[str, ParamValue]) -> dict[str, ParamValue]:
    """The YoloPointConfig overrides held by the node's `yolopoint.*` parameters (FROM_WEIGHTS: none)."""
    return {spec.name.removeprefix(YOLOPOINT_PREFIX): values[spec.name] for spec in YOLOPOINT_PARAMS
            if not (spec.follows_weights and values[spec.name] == FROM_WEIGHTS)}

CLASS_NAMES_DESCRIPTION = "class names of ~/detections class_id (index), from the frontend; read-only"


def vo_config_from(values: dict[str, ParamValue]) -> VOConfig:
    """VOConfig from the node's parameter values (raises ConfigError naming a bad field)."""
    kwargs = {spec.name: values[spec.name] for spec in VO_PARAMS}
    kwargs["dynamic_classes"] = tuple(kwargs["dynamic_classes"])
    return VOConfig(**kwargs)


PARAMS_YAML_HEADER = """\
# vo_node (yolopoint_vo) parameters with their defaults, as `vo_node --params-yaml` writes them from the node's own
# declarations (test_vo_node keeps this file equal to that output); `vo_node --help` gives each one's range.
# Use: ros2 run yolopoint_ros vo_node --ros-args --params-file config/vo.yaml
# class_names is read-only and comes from the frontend (the checkpoint's classes).
yolopoint_vo:
  ros__parameters:
"""
YOLOPOINT_SECTION_COMMENT = "the yolopoint frontend's settings (the yolopoint.* parameters)"


def params_yaml() -> str:
    """A ROS 2 parameters file that sets every parameter to its default, each under its description."""
    lines = [PARAMS_YAML_HEADER.rstrip("\n")]
    for spec in NODE_PARAMS + VO_PARAMS:
        lines += _yaml_entry(spec.name, spec.default, spec.description, "    ")
    lines.append("    # " + YOLOPOINT_SECTION_COMMENT)
    lines.append("    " + YOLOPOINT_PREFIX.rstrip(".") + ":")
    for spec in YOLOPOINT_PARAMS:
        lines += _yaml_entry(spec.name.removeprefix(YOLOPOINT_PREFIX), spec.default,
                             spec.description.removeprefix("yolopoint: "), "      ")
    return "\n".join(lines) + "\n"


def _yaml_entry(key: str, value: ParamValue, description: str, indent: str) -> list[str]:
    comment = textwrap.wrap(description, width=118 - len(indent) - 2, break_on_hyphens=False)
    return [f"{indent}# {line}" for line in comment] + [f"{indent}{key}: {_yaml_value(value)}"]


def _yaml_value(value: ParamValue) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return "[" + ", ".join(_yaml_value(v) for v in value) + "]"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, float):
        mantissa, _, exponent = repr(value).partition("e")  # YAML 1.1 reads 1e-05 as a string, 1.0e-05 as a float
        return mantissa + ("" if "." in mantissa else ".0") + (f"e{exponent}" if exponent else "")
    return str(value)


def help_text() -> str:
    """The parameter table printed by `vo_node --help`."""
    lines = []
    for spec in ALL_PARAMS:
        default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
        limits = f" [{spec.low}, {spec.high}]" if spec.low is not None else ""
        limits += f" ({' | '.join(spec.choices)})" if spec.choices else ""
        access = "" if spec.read_only else " (changeable at run time)"
        lines.append(f"  {spec.name} = {default!r}{limits}{access}\n      {spec.description}")
    lines.append(f"  class_names (read-only)\n      {CLASS_NAMES_DESCRIPTION}")
    return "\n".join(lines)
