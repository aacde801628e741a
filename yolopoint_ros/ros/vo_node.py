"""The `vo_node` ROS 2 node (`yolopoint_vo`): images in, keypoints/detections/odometry out via VisualOdometry."""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger
from tf2_msgs.msg import TFMessage
from vision_msgs.msg import Detection2DArray

from yolopoint_ros.camera import Camera
from yolopoint_ros.cli import report_error
from yolopoint_ros.data.poses import TrajectoryWriter
from yolopoint_ros.errors import ConfigError, InputError, TransformError, YolopointError
from yolopoint_ros.features.yolopoint_config import describe_settings
from yolopoint_ros.geometry import rotation_vector
from yolopoint_ros.ros.client import (
    Detections,
    Keypoints,
    Landmarks,
    detections_to_detection2d_array,
    detections_to_msg,
    keypoints_to_msg,
    landmarks_to_msg,
)
from yolopoint_ros.ros.conversions import (
    SUPPORTED_ENCODINGS,
    camera_from_info,
    compressed_to_numpy,
    copy_header,
    image_to_numpy,
    looks_distorted,
    numpy_to_compressed,
    numpy_to_image,
    pose_from_matrix,
    pose_to_matrix,
    stamp_to_seconds,
    transform_from_matrix,
)
from yolopoint_ros.ros.debug_image import draw_debug_image
from yolopoint_ros.ros.diagnostics import PipelineStats
from yolopoint_ros.ros.executable import init_ros, split_ros_args, stop_on_signals
from yolopoint_ros.ros.frames import BaseOdometry, camera_pose, mount_transform
from yolopoint_ros.ros.parameters import (
    ALL_PARAMS,
    CLASS_NAMES_DESCRIPTION,
    YOLOPOINT_PREFIX,
    ParamSpec,
    help_text,
    params_yaml,
    vo_config_from,
    yolopoint_settings_from,
)
from yolopoint_ros.ros.stereo_sync import StereoPairer
from yolopoint_ros.ros.tf_buffer import TfBuffer
from yolopoint_ros.vo.motion import lost_step_covariance
from yolopoint_ros.vo.odometry import VisualOdometry
from yolopoint_ros.vo.types import Frame, FrameResult, TrackingState

NODE_NAME = "yolopoint_vo"
# Input topics (image, camera_info) per camera, named as rtabmap and stereo_image_proc name them (stereo) and as
# image_proc does (mono); relative, so a remap or a namespace points them at the driver.
INPUT_TOPICS = {"stereo": {"left": ("left/image_rect", "left/camera_info"),
                           "right": ("right/image_rect", "right/camera_info")},
                "mono": {"left": ("image", "camera_info")}}
_THROTTLE_S = 5.0  # each kind of rejected frame is logged at most once per interval
# A stamp this far behind the last one is a bag loop or a restarted driver (reset); less is an out-of-order frame.
_LOOP_JUMP_S = 1.0
_UNKNOWN_TWIST_VARIANCE = 1.0e6
# How long the node waits at start for another node's TF naming base_frame (the mounting), before subscribing.
MOUNT_WAIT_S = 1.0  # finite (filters reject inf) but large enough to mean "unknown"


@dataclass(frozen=True)
class _Pending:
    left: Image | CompressedImage
    right: Image | CompressedImage | None
    received_monotonic: float


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.low is not None and isinstance(spec.default, int) and not isinstance(spec.default, bool):
        descriptor.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=1)]
    elif spec.low is not None:
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(spec.low),
                                                              to_value=float(spec.high), step=0.0)]
    if spec.choices:
        descriptor.additional_constraints = f"one of: {', '.join(spec.choices)}"
    return descriptor


class VoNode(Node):
    """Thin node: converts messages, calls VisualOdometry.process in a worker thread, converts back."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        try:
            self._set_up()
        except BaseException:
            # A bad parameter or frontend: the half-built node goes while its ROS context is alive, not when the
            # interpreter exits after rclpy's shutdown (one CI run hung there for over 60 s after the error message).
            self.destroy_node()
            raise

    def _set_up(self) -> None:
        """Parameters, TF, the frontend and VO, publishers, subscriptions and the worker thread."""
        self._specs = {spec.name: spec for spec in ALL_PARAMS}
        # Registered before declaring, so bad --ros-args/params-file values are refused at start-up too.
        self.add_on_set_parameters_callback(self._check_parameters)
        values = {spec.name: self.declare_parameter(
            spec.name, list(spec.default) if isinstance(spec.default, tuple) else spec.default,
            _descriptor(spec)).value for spec in ALL_PARAMS}
        self._config = vo_config_from(values)
        self._stereo = self._config.mode == "stereo"
        self._inputs = INPUT_TOPICS[self._config.mode]
        self._mount_parameters = mount_transform(values["camera_mount_xyz"], values["camera_mount_rpy"])
        self._odometry = BaseOdometry(self._mount_parameters, values["planar"])
        # (base, camera) frames whose mounting is decided, and whether the node publishes it on /tf_static
        self._mount: tuple[str, str, bool] | None = None
        self._static_sent: tuple[str, str] | None = None
        self._tf = TfBuffer(self)  # DDS discovers the robot's TF while the frontend loads

        from yolopoint_ros.features.factory import make_frontend  # the frontend may pull in torch
        try:
            self._frontend = make_frontend(values["frontend"], values["weights"] or None, values["device"],
                                           values["num_features"], yolopoint_settings_from(values))
        except ConfigError as exc:
            raise ConfigError(f"parameters frontend={values['frontend']!r}, weights={values['weights']!r}: {exc} "
                              "(node parameter: -p weights:=PATH)") from exc
        # The settings that follow the weights, as used, with where each came from: logged, and on /diagnostics.
        self._weight_settings = self._describe_weight_settings(values["weights"])
        self._class_names = tuple(self._frontend.class_names)
        class_names_descriptor = ParameterDescriptor(description=CLASS_NAMES_DESCRIPTION, read_only=True)
        # rclpy cannot infer the type of an empty list: a frontend without classes leaves it unset.
        self.declare_parameter("class_names", list(self._class_names) or Parameter.Type.STRING_ARRAY,
                               class_names_descriptor, ignore_override=True)

        self._trajectory_path = values["trajectory_file"]
        self._trajectory = TrajectoryWriter(self._trajectory_path) if self._trajectory_path else None
        self._vo: VisualOdometry | None = None
        self._vo_camera: Camera | None = None
        self._vo_lock = threading.Lock()
        # Reset, set-pose and resume requests: queued by the executor, applied by the worker before its next frame,
        # so no service waits for a frame in progress.
        self._requests: deque[tuple[str, np.ndarray | None, np.ndarray | None]] = deque()
        self._paused = False
        self._last_step_cam = np.eye(4)  # the camera's last step: the guess for a gap after a restart
        self._reset_outputs()

        self._stats = PipelineStats()
        self._reject_lock = threading.Lock()  # rejections come from the executor and the worker thread
        self._reject_logged_at: dict[str, float] = {}
        self._reject_suppressed: Counter[str] = Counter()
        self._pairer: StereoPairer[Image | CompressedImage] = StereoPairer(
            values["stereo_queue_size"], round(values["stereo_max_interval_s"] * 1e9))
        self._baseline_m = values["stereo_baseline_m"]
        self._rectified_images = values["rectified_images"]
        self._compressed = values["image_transport"] == "compressed"
        self._infos: dict[str, CameraInfo | None] = {"left": None, "right": None}
        self._info_camera: tuple[tuple, Camera] | None = None
        self._pending: _Pending | None = None  # the next frame for the worker
        self._held: _Pending | None = None  # a frame that came before camera_info
        self._wakeup = threading.Condition()
        self._stopping = False

        self._wait_for_robot_tf(values["base_frame"])
        self._create_publishers()
        self._create_subscriptions(values["input_qos"])
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(Trigger, "~/pause", self._on_pause)
        self.create_service(Trigger, "~/resume", self._on_resume)
        self.create_subscription(PoseWithCovarianceStamped, "~/set_pose", self._on_set_pose, 10)
        self.create_timer(1.0, self._publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._worker = threading.Thread(target=self._work, name="vo_worker", daemon=True)
        self._worker.start()
        self.get_logger().info(
            f"frontend {self._frontend.name}, mode {self._config.mode}, box_source {self._config.box_source}, "
            f"classes {list(self._class_names)}; waiting for {self._image_name('left')}"
            + (f" and {self._image_name('right')}" if self._stereo else ""))

    # --- set-up -----------------------------------------------------------------------------------------
    def _describe_weight_settings(self, weights: str) -> dict[str, str]:
        if self._frontend.name != "yolopoint":
            return {}
        origins = {name: "parameter" if origin == "explicit" else origin
                   for name, origin in self._frontend.settings_origin.items()}
        described = {YOLOPOINT_PREFIX + name: text
                     for name, text in describe_settings(self._frontend.config, origins).items()}
        described[YOLOPOINT_PREFIX + "backend"] = self._frontend.backend_description
        self.get_logger().info(f"weights {weights or 'bundled'}: " + ", ".join(f"{name} {text}" for name, text
                                                                                in described.items()))
        return described

    def _create_publishers(self) -> None:
        self._keypoints_pub = self.create_publisher(PointCloud2, "~/keypoints", 10)
        self._detections_pub = self.create_publisher(PointCloud2, "~/detections", 10)
        self._detections_2d_pub = self.create_publisher(Detection2DArray, "~/detections_2d", 10)
        self._landmarks_pub = self.create_publisher(PointCloud2, "~/landmarks", 10) if self._stereo else None
        self._odometry_pub = self.create_publisher(Odometry, "~/odometry", 10)
        self._path_pub = self.create_publisher(Path, "~/path", 10)
        self._debug_pub = self.create_publisher(Image, "~/debug_image", 2)
        self._debug_compressed_pub = self.create_publisher(CompressedImage, "~/debug_image/compressed", 2)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        latched = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.RELIABLE,
                             durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
        self.create_publisher(String, "~/class_names", latched).publish(
            String(data=json.dumps(list(self._class_names))))
        # tf2_ros's QoS: /tf reliable with depth 100, /tf_static latched.
        self._tf_pub = self.create_publisher(TFMessage, "/tf", QoSProfile(depth=100))
        self._tf_static_pub = self.create_publisher(TFMessage, "/tf_static", latched)

    def _create_subscriptions(self, input_qos: str) -> None:
        qos = qos_profile_sensor_data if input_qos == "sensor_data" else QoSProfile(depth=10)
        image_type = CompressedImage if self._compressed else Image
        for side, (image_topic, info_topic) in self._inputs.items():
            self.create_subscription(CameraInfo, info_topic, lambda m, s=side: self._on_camera_info(s, m), qos)
            on_image = (lambda m, s=side: self._on_stereo_image(s, m)) if self._stereo else (
                lambda m: self._submit(m, None))
            self.create_subscription(image_type, self._image_topic(image_topic), on_image, qos)

    def _topic(self, name: str) -> str:
        return self.resolve_topic_name(name)

    def _image_name(self, side: str) -> str:
        """The resolved image topic of a camera, as the node subscribes it."""
        return self._topic(self._image_topic(self._inputs[side][0]))

    def _image_topic(self, name: str) -> str:
        """The image topic as image_transport names it: the (remapped) base topic, plus /compressed."""
        return self._topic(name) + "/compressed" if self._compressed else name

    def _check_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            spec = self._specs.get(parameter.name)
            reason = spec.check(parameter.value) if spec else None
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    # --- input ------------------------------------------------------------------------------------------
    def _on_stereo_image(self, side: str, msg: Image) -> None:
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        unpaired_before = self._pairer.unpaired
        pair = self._pairer.add(side, stamp_ns, msg)
        if self._pairer.unpaired > unpaired_before:
            self._reject("unpaired",
                         f"stereo: an image without a partner on {self._image_name('left')} / "
                         f"{self._image_name('right')} was dropped ({self._pairer.unpaired} so far): pairs need "
                         f"stamps at most stereo_max_interval_s = {self._pairer.max_interval_ns * 1e-9} s apart "
                         "(raise it for cameras that are not hardware-synchronised)",
                         self._pairer.unpaired - unpaired_before)
        if pair is not None:
            self._submit(*pair)

    def _missing_camera_info(self) -> str | None:
        for side, (_, info_topic) in self._inputs.items():
            if self._infos[side] is None:
                return self._topic(info_topic)
        return None

    def _on_camera_info(self, side: str, msg: CameraInfo) -> None:
        self._infos[side] = msg
        if self._held is not None and self._missing_camera_info() is None:
            held, self._held = self._held, None
            self._hand_to_worker(held)

    def _submit(self, left: Image, right: Image | None) -> None:
        frame = _Pending(left, right, time.monotonic())
        missing = self._missing_camera_info()
        if self._held is not None:
            self._reject("no_camera_info", f"no camera_info received yet on {missing}: frame skipped; publish "
                         "camera_info alongside the images (or remap camera_info to the camera's topic)")
        # Drivers and bags often send a frame's camera_info just after its image: the frame waits for it
        # until the next frame comes.
        self._held = frame if missing else None
        if not missing:
            self._hand_to_worker(frame)

    def _hand_to_worker(self, frame: _Pending) -> None:
        """Newest frame wins: a frame still waiting for the worker is replaced (and counted as dropped)."""
        if self._paused:
            self._stats.paused_frames += 1
            return
        with self._wakeup:
            if self._pending is not None:
                self._stats.dropped += 1
            self._pending = frame
            self._wakeup.notify()

    def _work(self) -> None:
        while True:
            with self._wakeup:
                while self._pending is None and not self._stopping:
                    self._wakeup.wait()
                if self._stopping:
                    return
                pending, self._pending = self._pending, None
            try:
                self._process(pending)
            except YolopointError as exc:
                self._reject("invalid", f"frame skipped: {exc}")
            except Exception as exc:  # noqa: BLE001  (the node keeps running whatever one frame does)
                if not self.context.ok():
                    return  # shut down from outside mid-frame: nothing left to publish to
                self._reject("internal", f"frame skipped after an unexpected error: {exc!r} (please report it)")

    def _reject(self, kind: str, reason: str, count: int = 1) -> None:
        """Count `count` unusable frames of `kind` (a REJECTION_KINDS entry) and log why, at most once per
        kind per _THROTTLE_S (rclpy throttles per call site, which would let one kind hide the others)."""
        now = time.monotonic()
        with self._reject_lock:
            self._stats.rejected[kind] += count
            logged_at = self._reject_logged_at.get(kind)
            if logged_at is not None and now - logged_at < _THROTTLE_S:
                self._reject_suppressed[kind] += count
                return
            self._reject_logged_at[kind] = now
            suppressed = self._reject_suppressed.pop(kind, 0)
        more = f" [+{suppressed} more since the last report]" if suppressed else ""
        self.get_logger().warning(f"rejected ({kind}): {reason}{more}")

    def _camera(self) -> Camera:
        """The camera of the latest camera_info (both exist: _submit holds frames until they do)."""
        left, right = self._infos["left"], self._infos["right"] if self._stereo else None
        key = tuple((tuple(info.p), tuple(info.k), tuple(info.d), tuple(info.r), info.distortion_model, info.width,
                     info.height) for info in (left, right) if info)
        if self._info_camera is None or self._info_camera[0] != key:
            self._info_camera = (key, camera_from_info(left, right, self._baseline_m, self._rectified_images))
            image = self._image_name("left")
            if self._rectified_images and looks_distorted(left) and "image_raw" in image.split("/"):
                self.get_logger().warning(
                    f"{image} looks unrectified: its camera_info has distortion D = {list(left.d)}, but "
                    "rectified_images is true, so keypoints are taken as rectified pixels. Set "
                    "-p rectified_images:=false, or remap the image to the rectified topic (image_proc's image_rect)",
                    once=True)
        return self._info_camera[1]

    def _images(self, pending: _Pending, camera: Camera) -> tuple[np.ndarray, np.ndarray | None] | None:
        """The frame's images as numpy, or None when one is unusable (rejected by kind)."""
        images = []
        for side, msg in (("left", pending.left), ("right", pending.right)):
            if msg is None:
                images.append(None)
                continue
            try:
                image = compressed_to_numpy(msg) if self._compressed else image_to_numpy(msg)
            except InputError as exc:
                bad_encoding = self._compressed or msg.encoding not in SUPPORTED_ENCODINGS
                self._reject("encoding" if bad_encoding else "image_size", f"{side} image: {exc}")
                return None
            if image.shape[:2] != (camera.height, camera.width):
                self._reject("image_size", f"{side} image is {image.shape[1]}x{image.shape[0]} but camera_info "
                             f"says {camera.width}x{camera.height}: publish the camera_info of these images")
                return None
            images.append(image)
        return images[0], images[1]

    def _process(self, pending: _Pending) -> None:
        try:
            camera = self._camera()
        except InputError as exc:
            self._reject("camera_info", f"{exc}; frames are skipped until a usable camera_info arrives")
            return
        images = self._images(pending, camera)
        if images is None:
            return
        left, right = images
        stamp_s = stamp_to_seconds(pending.left.header.stamp)
        with self._vo_lock:
            self._apply_requests_locked()
            last_s = self._last_stamp_s
            if last_s is not None and last_s - _LOOP_JUMP_S < stamp_s <= last_s:
                kind, what = ("duplicate_stamp", "repeats") if stamp_s == last_s else ("old_stamp", "is older than")
                self._reject(kind, f"stamp {stamp_s:.9f} s {what} the last processed frame's ({last_s:.9f} s): "
                             "frames must come with increasing stamps (check the driver's clock)")
                return
            if last_s is not None and stamp_s < last_s:
                self.get_logger().warning(f"time jumped back from {last_s:.3f} s to {stamp_s:.3f} s "
                                          "(bag loop?): odometry reset")
                self._reset_locked()
            if self._vo is None or self._vo_camera != camera:
                if self._vo is not None:
                    self.get_logger().warning("camera_info changed: the VO restarts, the odometry goes on from "
                                              "its last pose")
                    self._restart_locked()
                self._vo = VisualOdometry(self._frontend, camera, self._config)
                self._vo_camera = camera
                if self._mount is not None:
                    self._mount_vo()
            result = self._vo.process(Frame(stamp_s, left, right, index=self._frame_index))
            if not all(np.all(np.isfinite(a)) for a in (result.T_world_cam, result.T_prev_cam, result.covariance)):
                # Never publish NaN: restart the engine rather than poison every later pose.
                self._reject("non_finite", f"the VO engine returned a non-finite pose or covariance at "
                             f"{stamp_s:.3f} s: the VO restarts, the odometry goes on from its last pose "
                             "(please report this with the input)")
                self._restart_locked()
                return
            self._frame_index += 1
            if result.scale_restarted:
                self.get_logger().warning(
                    f"mono VO re-initialised at {stamp_s:.3f} s after losing track: the scale restarted "
                    + ("(the ground plane keeps it metric)" if self._config.scale_source == "camera_height"
                       else "(steps from here have a new, unknown scale)"))
            self._publish(pending.left, left, result, stamp_s)
            self._last_stamp_s = stamp_s
        self._stats.frame_done(pending.received_monotonic, result)

    # --- output -----------------------------------------------------------------------------------------
    def _publish(self, msg: Image, image: np.ndarray, result: FrameResult, stamp_s: float) -> None:
        header = copy_header(msg.header)
        base_frame = self.get_parameter("base_frame").value
        self._decide_mount(base_frame, header)
        T_step, step_covariance = self._odometry.step(result.T_prev_cam, result.covariance)
        self._last_step_cam = result.T_prev_cam
        # The pose is on disk before any message announces the frame.
        if self._trajectory is not None:
            self._trajectory.write(camera_pose(self._odometry.T_odom_base, self._odometry.T_base_cam),
                                   result.stamp_s)
        keypoints = Keypoints.from_features(result.features, result.track_ids)
        self._keypoints_pub.publish(keypoints_to_msg(keypoints, header))
        detections = Detections.from_boxes(result.boxes, result.dynamic_box_mask)
        self._detections_pub.publish(detections_to_msg(detections, header))
        self._detections_2d_pub.publish(detections_to_detection2d_array(detections, self._class_names, header))
        if self._landmarks_pub is not None:
            self._landmarks_pub.publish(landmarks_to_msg(_landmarks(result, keypoints), header))
        self._publish_odometry(header, base_frame, result, T_step, step_covariance, stamp_s)
        raw, compressed = (p.get_subscription_count() > 0 for p in (self._debug_pub, self._debug_compressed_pub))
        if raw or compressed:
            drawn = draw_debug_image(image, result, self._class_names, *self._previous_tracks)
            if raw:
                self._debug_pub.publish(numpy_to_image(drawn, header, "bgr8"))
            if compressed:
                self._debug_compressed_pub.publish(numpy_to_compressed(drawn, header))
        self._previous_tracks = (result.track_ids, result.features.keypoints_px)

    def _publish_odometry(self, header: Header, base_frame: str, result: FrameResult, T_step: np.ndarray,
                          step_covariance: np.ndarray, stamp_s: float) -> None:
        odom_frame = self.get_parameter("odom_frame").value
        T_odom_base = self._odometry.T_odom_base
        dt = stamp_s - self._last_stamp_s if self._last_stamp_s is not None else 0.0

        odometry = Odometry(header=copy_header(header, odom_frame), child_frame_id=base_frame)
        odometry.pose.pose = pose_from_matrix(T_odom_base)
        odometry.pose.covariance = self._odometry.covariance_odom.reshape(-1).tolist()
        if dt > 0.0 and result.state is not TrackingState.INITIALIZING:
            # Twist in the child frame: the step's translation and rotation over its duration.
            linear, angular = T_step[:3, 3] / dt, rotation_vector(T_step[:3, :3]) / dt
            twist = odometry.twist.twist
            twist.linear.x, twist.linear.y, twist.linear.z = (float(v) for v in linear)
            twist.angular.x, twist.angular.y, twist.angular.z = (float(v) for v in angular)
            odometry.twist.covariance = (step_covariance / dt**2).reshape(-1).tolist()
        else:
            # First frame after start, reset or restart: no step yet, so the (zero) twist is not to be trusted.
            odometry.twist.covariance = (np.eye(6) * _UNKNOWN_TWIST_VARIANCE).reshape(-1).tolist()
        self._odometry_pub.publish(odometry)
        if self.get_parameter("publish_tf").value:
            self._publish_tf(header, odom_frame, base_frame, T_odom_base)

        self._path.append(PoseStamped(header=odometry.header, pose=odometry.pose.pose))
        while len(self._path) > self.get_parameter("path_length").value:
            self._path.popleft()
        self._path_pub.publish(Path(header=odometry.header, poses=list(self._path)))

    def _wait_for_robot_tf(self, base_frame: str) -> None:
        """Before any image is subscribed: up to MOUNT_WAIT_S of spinning for TF that names base_frame (a robot's
        robot_state_publisher), so the first frame can take the camera mounting from it. Counted from here, not from
        the TF subscription: nothing is taken in while the frontend loads (a start that took longer than
        MOUNT_WAIT_S left no time to take in a /tf_static that DDS had already delivered)."""
        since = time.monotonic()
        while not self._tf.knows(base_frame) and time.monotonic() - since < MOUNT_WAIT_S:
            rclpy.spin_once(self, timeout_sec=0.05)

    def _mount_vo(self) -> None:
        """Tell the VO engine the mounting (mono's camera-height scale measures heights along the base's z axis)."""
        if self._vo is None:
            return
        try:
            self._vo.set_mounting(self._odometry.T_base_cam)
        except ConfigError as exc:
            self.get_logger().error(f"{exc}; the scale is measured as for a level camera", once=True)

    def _decide_mount(self, base_frame: str, header: Header) -> None:
        """The mounting base -> camera for these frames: from TF when another node publishes it (e.g.
        robot_state_publisher), else the camera_mount_* parameters, which the node then publishes on /tf_static."""
        camera_frame = header.frame_id
        if self._mount is not None and self._mount[:2] == (base_frame, camera_frame):
            return
        if camera_frame in ("", base_frame):
            self.get_logger().warning(
                f"the image's frame_id {camera_frame!r} cannot be the camera frame under base_frame "
                f"{base_frame!r}: give the camera driver a frame_id of its own (e.g. camera_optical_frame); the "
                "camera_mount_* parameters are used and /tf_static is not published", once=True)
            self._odometry.T_base_cam, self._mount = self._mount_parameters, (base_frame, camera_frame, False)
            self._mount_vo()
            return
        try:
            T_base_cam = self._tf.lookup(base_frame, camera_frame, header.stamp.sec * 1_000_000_000
                                         + header.stamp.nanosec)
            source = "TF"
        except TransformError:
            T_base_cam, source = self._mount_parameters, "the camera_mount_* parameters"
        self._odometry.T_base_cam, self._mount = T_base_cam, (base_frame, camera_frame, source != "TF")
        self._mount_vo()
        xyz, rotvec = T_base_cam[:3, 3], rotation_vector(T_base_cam[:3, :3])
        self.get_logger().info(f"camera mounting {base_frame} -> {camera_frame} from {source}: "
                               f"xyz {np.round(xyz, 4).tolist()} m, rotation vector {np.round(rotvec, 4).tolist()} rad")

    def _publish_tf(self, header: Header, odom_frame: str, base_frame: str, T_odom_base: np.ndarray) -> None:
        """odom -> base on /tf at the image's stamp; base -> camera on /tf_static when the mounting is ours."""
        if self._mount is not None and self._mount[2] and self._static_sent != self._mount[:2]:
            self._tf_static_pub.publish(TFMessage(transforms=[TransformStamped(
                header=copy_header(header, base_frame), child_frame_id=header.frame_id,
                transform=transform_from_matrix(self._odometry.T_base_cam))]))
            self._static_sent = self._mount[:2]
        self._tf_pub.publish(TFMessage(transforms=[TransformStamped(
            header=copy_header(header, odom_frame), child_frame_id=base_frame,
            transform=transform_from_matrix(T_odom_base))]))

    def _publish_diagnostics(self) -> None:
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        status = self._stats.status(f"{self.get_fully_qualified_name()}: visual odometry", self._frontend.name,
                                    self._pairer.unpaired, self._paused)
        status.values.extend(KeyValue(key=key, value=value) for key, value in self._weight_settings.items())
        array.status = [status]
        self._diagnostics_pub.publish(array)

    # --- reset, pause, resume -----------------------------------------------------------------------------
    def _reset_outputs(self) -> None:
        self._path: deque[PoseStamped] = deque()
        self._previous_tracks: tuple[np.ndarray, np.ndarray] = (np.zeros(0, np.int32), np.zeros((0, 2)))
        self._last_stamp_s: float | None = None
        self._frame_index = 0

    def _reset_locked(self, T_odom_base: np.ndarray | None = None, covariance: np.ndarray | None = None) -> None:
        """Start the odometry again at the origin (the trajectory file starts over), or at a given pose."""
        if self._vo is not None:
            self._vo.reset()
        self._odometry.reset(T_odom_base, covariance)
        self._reset_outputs()
        if self._trajectory is not None and T_odom_base is None:
            self._trajectory.close()
            self._trajectory = TrajectoryWriter(self._trajectory_path)
        self._stats.resets += 1

    def _restart_locked(self) -> None:
        """Restart the engine but not the odometry, which goes on from its last pose (REP-105: odom is
        continuous); the unseen motion of the gap, guessed as the last step, goes into the covariance."""
        if self._vo is not None:
            self._vo.reset()
        self._odometry.add_uncertainty(lost_step_covariance(self._last_step_cam, self._config))
        self._previous_tracks = (np.zeros(0, np.int32), np.zeros((0, 2)))
        self._stats.restarts += 1

    def _apply_requests_locked(self) -> None:
        while self._requests:
            kind, T_odom_base, covariance = self._requests.popleft()
            if kind == "restart":
                self._restart_locked()
            else:
                self._reset_locked(T_odom_base, covariance)

    def _request(self, kind: str, T_odom_base: np.ndarray | None = None, covariance: np.ndarray | None = None) -> None:
        self._requests.append((kind, T_odom_base, covariance))

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._request("reset")
        self._pairer.clear()
        response.success, response.message = True, "odometry reset: the next frame is the new origin"
        self.get_logger().info(response.message)
        return response

    def _on_set_pose(self, msg: PoseWithCovarianceStamped) -> None:
        odom_frame = self.get_parameter("odom_frame").value
        if msg.header.frame_id not in ("", odom_frame):
            self.get_logger().warning(f"~/set_pose in frame {msg.header.frame_id!r} ignored: give the pose in "
                                      f"odom_frame {odom_frame!r}")
            return
        T_odom_base = pose_to_matrix(msg.pose.pose)
        covariance = np.asarray(msg.pose.covariance, float).reshape(6, 6)
        if not (np.all(np.isfinite(T_odom_base)) and np.all(np.isfinite(covariance))):
            self.get_logger().warning("~/set_pose with a non-finite pose or covariance ignored: send finite values")
            return
        self._request("reset", T_odom_base, covariance)
        self._pairer.clear()
        self.get_logger().info(f"odometry set to x={T_odom_base[0, 3]:.3f} y={T_odom_base[1, 3]:.3f} "
                               f"z={T_odom_base[2, 3]:.3f} in {odom_frame!r} from the next frame")

    def _on_pause(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._paused = True
        response.success, response.message = True, "paused: frames are skipped until ~/resume"
        self.get_logger().info(response.message)
        return response

    def _on_resume(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._paused:
            self._request("restart")  # the motion while paused is unknown: not one VO step
            self._pairer.clear()
        self._paused = False
        response.success, response.message = True, "resumed: the odometry goes on from its last pose"
        self.get_logger().info(response.message)
        return response

    def close(self) -> None:
        """Stop the worker after its current frame (published while ROS still runs), then close the trajectory."""
        with self._wakeup:
            self._stopping = True
            self._wakeup.notify()
        self._worker.join()
        if self._trajectory is not None:
            self._trajectory.close()


def _landmarks(result: FrameResult, keypoints: Keypoints) -> Landmarks:
    """The static keypoints of this frame (`keypoints`, as published) that have a stereo point."""
    triangulated = np.isfinite(result.points_cam).all(axis=1)
    return Landmarks(result.points_cam[triangulated], keypoints.track_ids[triangulated],
                     result.inlier_mask[triangulated], keypoints.descriptors[triangulated])


def _parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="vo_node", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="YOLOPoint visual odometry node (name yolopoint_vo). Subscribes left/image_rect, "
                    "left/camera_info, right/image_rect, right/camera_info (stereo) or image, camera_info (mono), "
                    "<image>/compressed with image_transport:=compressed; publishes ~/keypoints, ~/detections, "
                    "~/detections_2d, ~/landmarks (stereo), ~/odometry, ~/path, ~/debug_image, ~/class_names, "
                    "/tf, /tf_static, /diagnostics; subscribes ~/set_pose; services ~/reset, ~/pause, ~/resume.",
        epilog="usage with ROS arguments:\n  vo_node --ros-args --params-file config/vo.yaml "
               "-r left/image_rect:=/cam/left/image_rect ...\n\nparameters:\n" + help_text())
    parser.add_argument("--params-yaml", action="store_true",
                        help="print a parameters file with every parameter at its default under its description "
                             "(config/vo.yaml is this output) and exit")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    own_args, ros_args = split_ros_args(sys.argv[1:] if argv is None else list(argv))
    try:
        args = _parse_args(own_args)
    except SystemExit as exc:  # --help, or an unknown argument
        return int(exc.code or 0)
    if args.params_yaml:
        print(params_yaml(), end="")
        return 0
    stop = stop_on_signals()  # SIGINT/SIGTERM: the worker finishes its frame, then the node goes, quietly
    node = None
    try:
        init_ros("vo_node", ros_args)
        node = VoNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass
    except (YolopointError, ParameterException, OSError) as exc:
        integer_for_float = isinstance(exc, InvalidParameterTypeException) and (
            "of type 'INTEGER', expecting type 'DOUBLE'" in str(exc))
        hint = " (floating-point parameters need a decimal point, e.g. 5.0)" if integer_for_float else ""
        if isinstance(exc, ParameterException):
            hint += "; give a value of the parameter's type and range (vo_node --help lists them)"
        return report_error("vo_node", ConfigError(f"{exc}{hint}") if hint else exc)
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
