"""ROS message <-> numpy: images, PointCloud2 tables, CameraInfo -> Camera, 4×4 transforms -> Pose."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, Transform
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2, PointField
from std_msgs.msg import Header

from yolopoint_ros.camera import Camera, Distortion
from yolopoint_ros.errors import InputError
from yolopoint_ros.geometry import quaternion_xyzw, transform_from_quaternion

# The node hands mono as H×W uint8 and colour as H×W×3 uint8 BGR. Per encoding: channels, bytes per channel,
# and whether the channels come in RGB(A) order; a fourth (alpha) channel is dropped.
_LAYOUTS = {
    "mono8": (1, 1, False), "8UC1": (1, 1, False), "mono16": (1, 2, False), "16UC1": (1, 2, False),
    "bgr8": (3, 1, False), "8UC3": (3, 1, False), "rgb8": (3, 1, True),
    "bgra8": (4, 1, False), "8UC4": (4, 1, False), "rgba8": (4, 1, True),
}
SUPPORTED_ENCODINGS = frozenset(_LAYOUTS)
_ENCODABLE = {"mono8": 1, "bgr8": 3, "rgb8": 3}  # what numpy_to_image writes
# 16-bit images are stretched to 8 bit between these percentiles of their own values (10- and 12-bit sensors
# fill only part of the 16-bit range, so a fixed shift would leave them black).
_STRETCH_PERCENTILES = (0.5, 99.5)


# numpy dtype <-> PointField datatype (little-endian, as ROS 2 on every supported platform).
_FIELD_TYPES: dict[np.dtype, int] = {
    np.dtype("int8"): PointField.INT8,
    np.dtype("uint8"): PointField.UINT8,
    np.dtype("<i2"): PointField.INT16,
    np.dtype("<u2"): PointField.UINT16,
    np.dtype("<i4"): PointField.INT32,
    np.dtype("<u4"): PointField.UINT32,
    np.dtype("<f4"): PointField.FLOAT32,
    np.dtype("<f8"): PointField.FLOAT64,
}
_FIELD_DTYPES = {code: dtype for dtype, code in _FIELD_TYPES.items()}

def stamp_to_seconds(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def copy_header(header: Header, frame_id: str | None = None) -> Header:
    """A new Header with the same stamp and frame_id (or `frame_id` when given)."""
    return Header(stamp=Time(sec=header.stamp.sec, nanosec=header.stamp.nanosec),
                  frame_id=header.frame_id if frame_id is None else frame_id)


def image_to_numpy(msg: Image) -> np.ndarray:
    """An Image of any SUPPORTED_ENCODINGS -> H×W uint8 (mono) or H×W×3 uint8 in BGR order. A view of msg.data
    for unpadded mono8 and bgr8; 16-bit mono is stretched to 8 bit (_STRETCH_PERCENTILES).

    Raises InputError for unsupported encodings, empty images and a data size that disagrees with step.
    """
    encoding = msg.encoding
    layout = _LAYOUTS.get(encoding)
    if layout is None:
        raise InputError(f"image encoding {encoding!r} is not supported: publish one of "
                         f"{', '.join(sorted(SUPPORTED_ENCODINGS))} (e.g. debayer or convert in the camera driver)")
    channels, depth, rgb_order = layout
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height == 0 or width == 0:
        raise InputError(f"image is empty ({width}x{height}): the camera published no pixels")
    row_bytes = width * channels * depth
    if step < row_bytes:
        raise InputError(f"image step {step} is smaller than width*channels*bytes = {row_bytes} ({encoding}): "
                         "fix the publisher's step field")
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if data.size != step * height:
        raise InputError(f"image data has {data.size} bytes, expected step*height = {step}*{height} = "
                         f"{step * height}: the message is truncated or its step is wrong")
    rows = data.reshape(height, step)[:, :row_bytes]
    if depth == 2:
        return _stretch_to_8bit(np.ascontiguousarray(rows).view(">u2" if msg.is_bigendian else "<u2"))
    image = rows.reshape(height, width) if channels == 1 else rows.reshape(height, width, channels)[:, :, :3]
    if rgb_order:
        image = image[:, :, ::-1]
    # OpenCV needs contiguous rows; only padded, reordered or alpha images pay for a copy.
    return np.ascontiguousarray(image)


def compressed_to_numpy(msg: CompressedImage) -> np.ndarray:
    """A CompressedImage (image_transport `compressed`: JPEG or PNG) -> H×W uint8 or H×W×3 uint8 BGR, as
    image_to_numpy. Raises InputError for data OpenCV cannot decode."""
    if "compressedDepth" in msg.format:
        raise InputError(f"compressed image format {msg.format!r} is a depth image: subscribe to the camera's "
                         "colour or infrared compressed stream")
    image = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED) if len(msg.data) else None
    if image is None:
        raise InputError(f"compressed image data ({len(msg.data)} bytes, format {msg.format!r}) could not be "
                         "decoded: publish JPEG or PNG (image_transport compressed)")
    if image.dtype == np.uint16:
        image = _stretch_to_8bit(image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    if image.ndim == 3 and image.shape[2] == 4:
        image = np.ascontiguousarray(image[:, :, :3])
    # image_transport compresses colour as bgr8 whatever the source encoding, and OpenCV decodes to BGR.
    return image


def _stretch_to_8bit(image: np.ndarray) -> np.ndarray:
    sample = image[::4, ::4]
    low, high = np.percentile(sample, _STRETCH_PERCENTILES)
    scale = 255.0 / max(float(high - low), 1.0)
    return np.clip((image.astype(np.float32) - float(low)) * scale, 0.0, 255.0).astype(np.uint8)


def numpy_to_image(image: np.ndarray, header: Header | None = None, encoding: str = "bgr8") -> Image:
    """H×W uint8 (mono8) or H×W×3 uint8 (bgr8 or rgb8, channels taken as they are) -> sensor_msgs/Image."""
    image = np.asarray(image)
    channels = _ENCODABLE.get(encoding)
    if channels is None:
        raise InputError(f"cannot encode an image as {encoding!r}: use mono8, bgr8 or rgb8")
    expected_ndim = 2 if channels == 1 else 3
    if image.dtype != np.uint8 or image.ndim != expected_ndim or (channels == 3 and image.shape[2] != 3):
        raise InputError(f"{encoding} needs a uint8 array of shape {'H×W' if channels == 1 else 'H×W×3'}, "
                         f"got {image.dtype} {image.shape}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise InputError(f"image is empty ({image.shape}): nothing to publish")
    height, width = image.shape[:2]
    return Image(header=header if header is not None else Header(), height=height, width=width,
                 encoding=encoding, is_bigendian=0, step=width * channels,
                 data=np.ascontiguousarray(image).tobytes())


def numpy_to_compressed(image: np.ndarray, header: Header, quality: int = 90) -> CompressedImage:
    """H×W×3 uint8 BGR -> CompressedImage as image_transport's `compressed` publisher writes it (JPEG)."""
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise InputError(f"image {image.dtype} {image.shape} could not be JPEG-encoded: give H×W×3 uint8 BGR")
    return CompressedImage(header=header, format="bgr8; jpeg compressed bgr8", data=data.tobytes())


def structured_to_pointcloud2(points: np.ndarray, header: Header | None = None) -> PointCloud2:
    """A 1-D numpy structured array -> an unordered PointCloud2 (height 1); sub-array fields get count > 1."""
    points = np.ascontiguousarray(points)
    if points.dtype.names is None or points.ndim != 1:
        raise InputError(f"PointCloud2 needs a 1-D structured array, got dtype {points.dtype} ndim {points.ndim}")
    fields = []
    is_dense = True
    for name in points.dtype.names:
        field_dtype, offset = points.dtype.fields[name][:2]
        base, shape = (field_dtype.base, field_dtype.shape) if field_dtype.subdtype else (field_dtype, ())
        code = _FIELD_TYPES.get(base)
        if code is None:
            raise InputError(f"PointCloud2 field {name!r} has dtype {base.str}, which PointField cannot hold: "
                             "use a little-endian int8..int32, uint8..uint32, float32 or float64")
        fields.append(PointField(name=name, offset=offset, datatype=code, count=int(np.prod(shape, dtype=int))))
        if base.kind == "f" and not np.all(np.isfinite(points[name])):
            is_dense = False
    width = len(points)
    return PointCloud2(header=header if header is not None else Header(), height=1, width=width,
                       fields=fields, is_bigendian=False, point_step=points.dtype.itemsize,
                       row_step=points.dtype.itemsize * width, data=points.tobytes(), is_dense=is_dense)


def pointcloud2_dtype(msg: PointCloud2) -> np.dtype:
    """The structured dtype (with offsets and padding) that one point of `msg` has."""
    names, formats, offsets = [], [], []
    for field in msg.fields:
        base = _FIELD_DTYPES.get(field.datatype)
        if base is None:
            raise InputError(f"PointCloud2 field {field.name!r} has unknown datatype {field.datatype}")
        if msg.is_bigendian:
            base = base.newbyteorder(">")
        names.append(field.name)
        formats.append((base, (field.count,)) if field.count != 1 else base)
        offsets.append(field.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step})


def pointcloud2_to_structured(msg: PointCloud2) -> np.ndarray:
    """A PointCloud2 -> a 1-D structured array of height*width points (row padding skipped)."""
    dtype = pointcloud2_dtype(msg)
    height, width = int(msg.height), int(msg.width)
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if msg.row_step < width * msg.point_step or data.size < height * msg.row_step:
        raise InputError(f"PointCloud2 data has {data.size} bytes, too few for {height} rows of "
                         f"row_step {msg.row_step} (width {width}, point_step {msg.point_step})")
    rows = data[: height * msg.row_step].reshape(height, msg.row_step)[:, : width * msg.point_step]
    return np.ascontiguousarray(rows).view(dtype).reshape(-1)


def camera_from_info(left: CameraInfo, right: CameraInfo | None = None, baseline_m: float = 0.0,
                     rectified: bool = True) -> Camera:
    """A rectified Camera from camera_info: P when set (else K); stereo baseline = -P_right[0,3]/fx, or
    `baseline_m` when that is > 0 and the right P has no Tx (P[0,3] = 0: drivers that calibrate each camera alone).
    With rectified False the images are raw: the Camera also holds each camera's K, D, R, P distortion.

    Raises InputError naming the field for non-finite P/K, zero focal lengths or sizes, and a bad stereo pair.
    """
    infos = {"left": left} if right is None else {"left": left, "right": right}
    for side, info in infos.items():
        for name in ("p", "k"):
            values = np.asarray(getattr(info, name), dtype=float)
            if not np.all(np.isfinite(values)):
                raise InputError(f"{side} camera_info {name.upper()} = {values.tolist()} holds NaN or inf: publish "
                                 "the calibrated (finite) intrinsics of the camera")
        if info.width == 0 or info.height == 0:
            raise InputError(f"{side} camera_info width x height = {info.width}x{info.height}: set them to the "
                             "size of the images the calibration belongs to")
    P_left = np.asarray(left.p, dtype=float).reshape(3, 4)
    if P_left[0, 0] == 0.0:
        P_left = np.hstack([np.asarray(left.k, dtype=float).reshape(3, 3), np.zeros((3, 1))])
    P_right = None
    if right is not None:
        P_right = np.array(right.p, dtype=float).reshape(3, 4)  # a copy: the message stays as it is
        if P_right[0, 3] == 0.0 and baseline_m > 0.0:
            P_right[0, 3] = -P_right[0, 0] * baseline_m
        if P_right[0, 0] == 0.0 or P_right[0, 3] >= 0.0:
            raise InputError(f"right camera_info P[0,3] = {P_right[0, 3]} gives no stereo baseline: it must be "
                             "-fx*baseline (negative) as in a rectified stereo calibration, or set the node "
                             "parameter stereo_baseline_m")
    camera = Camera.from_projections(P_left, P_right, int(left.width), int(left.height))
    if not rectified:
        sides = (left, right) if right is not None else (left,)
        camera = dataclasses.replace(camera, distortion=tuple(distortion_from_info(info) for info in sides)
                                     + (None,) * (2 - len(sides)))
    if right is not None and (right.width, right.height) != (left.width, left.height):
        raise InputError(f"left camera_info is {left.width}x{left.height} but the right one is "
                         f"{right.width}x{right.height}: a rectified pair has one size")
    return camera


def distortion_from_info(info: CameraInfo) -> Distortion | None:
    """The raw camera's K, D, R, P of a camera_info; None when they change nothing (no distortion, R identity, P's
    intrinsics = K)."""
    K, R = np.asarray(info.k, float), np.asarray(info.r, float)
    if not np.any(R):  # unset (an uncalibrated or monocular driver): no rectifying rotation
        R = np.eye(3).reshape(-1)
    P = np.asarray(info.p, float).reshape(3, 4)[:, :3].reshape(-1)
    if P[0] == 0.0:
        P = K
    if not np.any(np.asarray(info.d, float)) and np.allclose(R, np.eye(3).reshape(-1)) and np.allclose(P, K):
        return None
    return Distortion(tuple(K), tuple(float(d) for d in info.d), tuple(R), tuple(P), info.distortion_model)


def looks_distorted(info: CameraInfo) -> bool:
    """camera_info describes a lens distortion (non-zero D)."""
    return bool(np.any(np.asarray(info.d, float)))


def pose_from_matrix(T: np.ndarray) -> Pose:
    """4×4 transform -> geometry_msgs/Pose."""
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in T[:3, 3])
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (
        float(q) for q in quaternion_xyzw(T[:3, :3]))
    return pose


def pose_to_matrix(pose: Pose) -> np.ndarray:
    """geometry_msgs/Pose -> 4×4 transform (the orientation normalised)."""
    q = pose.orientation
    return transform_from_quaternion((pose.position.x, pose.position.y, pose.position.z), (q.x, q.y, q.z, q.w))


def transform_to_matrix(transform: Transform) -> np.ndarray:
    """geometry_msgs/Transform -> 4×4 transform (the rotation normalised)."""
    t, q = transform.translation, transform.rotation
    return transform_from_quaternion((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))


def transform_from_matrix(T: np.ndarray) -> Transform:
    """4×4 transform T_parent_child -> geometry_msgs/Transform (the body of a TF edge parent -> child)."""
    transform = Transform()
    transform.translation.x, transform.translation.y, transform.translation.z = (float(v) for v in T[:3, 3])
    transform.rotation.x, transform.rotation.y, transform.rotation.z, transform.rotation.w = (
        float(q) for q in quaternion_xyzw(T[:3, :3]))
    return transform
