"""rosbag2 through `rosbags` (never rclpy): KITTI message builders, a writer (MCAP or sqlite3), and a reader
of raw CDR records that raises BagError for a corrupt or truncated bag after yielding what was readable."""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.interfaces import Connection, Qos, QosDurability
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from yolopoint_ros.errors import BagError
from yolopoint_ros.geometry import R_BODY_OPTICAL, quaternion_xyzw
from yolopoint_ros.interfaces import msg_definitions

# rosbags' Jazzy store knows tf2_msgs; vision_msgs is added from the definitions the install step builds.
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
TYPESTORE.register({name: fields for msgtype, text in msg_definitions("vision_msgs").items()
                    for name, fields in get_types_from_msg(text, msgtype).items()})
STORAGES = ("mcap", "sqlite3")
ROSBAG2_VERSION = 9  # the metadata version ROS 2 Jazzy's rosbag2 writes

# kitti2bag's names: KITTI camera index -> frame id; topics are /kitti/<frame id>/{image_raw,camera_info}.
KITTI_CAMERA_FRAMES = ("camera_gray_left", "camera_gray_right", "camera_color_left", "camera_color_right")
GROUND_TRUTH_TOPIC = "/kitti/ground_truth/odometry"
# The ground truth's own frames: world = the first camera pose, kitti_gt = the camera now, in REP-103 axes (x
# forward, y left, z up) like vo_node's odom -> base_link, so the two overlay.
WORLD_FRAME = "world"
GROUND_TRUTH_FRAME = "kitti_gt"

_Header = TYPESTORE.types["std_msgs/msg/Header"]
_Time = TYPESTORE.types["builtin_interfaces/msg/Time"]
_Image = TYPESTORE.types["sensor_msgs/msg/Image"]
_CompressedImage = TYPESTORE.types["sensor_msgs/msg/CompressedImage"]
_CameraInfo = TYPESTORE.types["sensor_msgs/msg/CameraInfo"]
_RegionOfInterest = TYPESTORE.types["sensor_msgs/msg/RegionOfInterest"]
_Odometry = TYPESTORE.types["nav_msgs/msg/Odometry"]
_PoseWithCovariance = TYPESTORE.types["geometry_msgs/msg/PoseWithCovariance"]
_TwistWithCovariance = TYPESTORE.types["geometry_msgs/msg/TwistWithCovariance"]
_Pose = TYPESTORE.types["geometry_msgs/msg/Pose"]
_Twist = TYPESTORE.types["geometry_msgs/msg/Twist"]
_Point = TYPESTORE.types["geometry_msgs/msg/Point"]
_Quaternion = TYPESTORE.types["geometry_msgs/msg/Quaternion"]
_Vector3 = TYPESTORE.types["geometry_msgs/msg/Vector3"]


def image_topic(camera_index: int) -> str:
    """Image topic of KITTI camera 0..3 (kitti2bag naming)."""
    return f"/kitti/{KITTI_CAMERA_FRAMES[camera_index]}/image_raw"


def camera_info_topic(camera_index: int) -> str:
    """CameraInfo topic of KITTI camera 0..3 (kitti2bag naming)."""
    return f"/kitti/{KITTI_CAMERA_FRAMES[camera_index]}/camera_info"


# ---------------------------------------------------------------- message builders (rosbags types)


def header(stamp_ns: int, frame_id: str) -> object:
    """std_msgs/Header for a stamp in nanoseconds."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return _Header(stamp=_Time(sec=sec, nanosec=nanosec), frame_id=frame_id)


def image_msg(image: np.ndarray, stamp_ns: int, frame_id: str) -> object:
    """sensor_msgs/Image: H×W uint8 -> mono8, H×W×3 uint8 BGR (OpenCV order, as on disk) -> rgb8."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise BagError(
            f"image for frame {frame_id!r} is {image.dtype} {image.shape}: expected H×W or H×W×3 uint8"
        )
    if image.ndim == 2:
        encoding, pixels = "mono8", image
    else:
        encoding, pixels = "rgb8", cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    pixels = np.ascontiguousarray(pixels)
    height, width = pixels.shape[:2]
    return _Image(
        header=header(stamp_ns, frame_id),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=pixels.strides[0],
        data=pixels.reshape(-1),
    )


COMPRESSED_FORMATS = ("jpeg", "png")  # image_transport's `compressed` formats
_JPEG_QUALITY = 95


def compressed_image_msg(image: np.ndarray, stamp_ns: int, frame_id: str, image_format: str = "jpeg") -> object:
    """sensor_msgs/CompressedImage as image_transport's `compressed` publisher writes it: H×W uint8 (mono8) or
    H×W×3 uint8 BGR (bgr8), JPEG (quality 95) or PNG."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise BagError(f"image for frame {frame_id!r} is {image.dtype} {image.shape}: expected H×W or H×W×3 uint8")
    if image_format not in COMPRESSED_FORMATS:
        raise BagError(f"compressed format {image_format!r}: use one of {', '.join(COMPRESSED_FORMATS)}")
    encoding = "mono8" if image.ndim == 2 else "bgr8"
    options = [cv2.IMWRITE_JPEG_QUALITY, _JPEG_QUALITY] if image_format == "jpeg" else []
    ok, data = cv2.imencode(f".{'jpg' if image_format == 'jpeg' else 'png'}", image, options)
    if not ok:
        raise BagError(f"image for frame {frame_id!r} could not be encoded as {image_format}")
    return _CompressedImage(header=header(stamp_ns, frame_id),
                            format=f"{encoding}; {image_format} compressed {encoding}", data=data.reshape(-1))


def camera_info_msg(P: np.ndarray, width: int, height: int, stamp_ns: int, frame_id: str,
                    d: np.ndarray | None = None) -> object:
    """sensor_msgs/CameraInfo: K from P, R = identity, D = `d` (plumb_bob; default zeros: a rectified camera)."""
    P = np.asarray(P, dtype=float)
    if P.shape != (3, 4) or not np.all(np.isfinite(P)):
        raise BagError(f"projection matrix for frame {frame_id!r} must be a finite 3×4 array, got {P.shape}")
    return _CameraInfo(
        header=header(stamp_ns, frame_id),
        height=int(height),
        width=int(width),
        distortion_model="plumb_bob",
        d=np.zeros(5) if d is None else np.asarray(d, dtype=float),
        k=P[:, :3].reshape(-1).copy(),
        r=np.eye(3).reshape(-1),
        p=P.reshape(-1).copy(),
        binning_x=0,
        binning_y=0,
        roi=_RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def odometry_msg(T_world_cam: np.ndarray, stamp_ns: int) -> object:
    """nav_msgs/Odometry WORLD_FRAME -> GROUND_TRUTH_FRAME of a ground-truth pose T_world_cam (KITTI camera axes),
    turned into REP-103 axes; twist and covariances zero."""
    T_world_cam = np.asarray(T_world_cam, dtype=float)
    if T_world_cam.shape != (4, 4) or not np.all(np.isfinite(T_world_cam)):
        raise BagError(f"ground-truth pose at {stamp_ns} ns must be a finite 4×4 matrix, got {T_world_cam.shape}")
    T = np.eye(4)
    T[:3, :3] = R_BODY_OPTICAL @ T_world_cam[:3, :3] @ R_BODY_OPTICAL.T
    T[:3, 3] = R_BODY_OPTICAL @ T_world_cam[:3, 3]
    qx, qy, qz, qw = quaternion_xyzw(T[:3, :3])
    pose = _Pose(
        position=_Point(x=T[0, 3], y=T[1, 3], z=T[2, 3]), orientation=_Quaternion(x=qx, y=qy, z=qz, w=qw)
    )
    zero = _Vector3(x=0.0, y=0.0, z=0.0)
    return _Odometry(
        header=header(stamp_ns, WORLD_FRAME),
        child_frame_id=GROUND_TRUTH_FRAME,
        pose=_PoseWithCovariance(pose=pose, covariance=np.zeros(36)),
        twist=_TwistWithCovariance(twist=_Twist(linear=zero, angular=zero), covariance=np.zeros(36)),
    )


def deserialize(data: bytes, msgtype: str) -> object:
    """Raw CDR bytes -> rosbags message object of `msgtype` (e.g. 'sensor_msgs/msg/Image')."""
    return TYPESTORE.deserialize_cdr(data, msgtype)


# ---------------------------------------------------------------- writing


class BagWriter:
    """Writes rosbags message objects to a new rosbag2 folder; a context manager, like rosbags' Writer."""

    def __init__(self, path: str | os.PathLike, storage: str = "mcap"):
        if storage not in STORAGES:
            raise BagError(f"{path}: storage {storage!r} is not supported; use one of {', '.join(STORAGES)}")
        self.path = Path(path)
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        try:
            self._writer = Writer(self.path, version=ROSBAG2_VERSION, storage_plugin=plugin)
        except WriterError as exc:
            raise BagError(
                f"{self.path}: cannot create the bag ({exc}); remove it or choose another path"
            ) from exc
        self._connections: dict[str, Connection] = {}
        self.counts: Counter[str] = Counter()

    def add_topic(self, topic: str, msgtype: str, offered_qos_profiles: Sequence[Qos] = ()) -> None:
        """Register `topic` before its first message, with the QoS its publishers offered: they go into the
        metadata, so a replay of a latched topic (e.g. /tf_static) is latched again."""
        if topic in self._connections:
            raise BagError(f"{self.path}: topic {topic} is already in the bag; register each topic once")
        if msgtype not in TYPESTORE.types:
            raise BagError(
                f"message type {msgtype!r} is not in the bag typestore (rosbags, ROS 2 Jazzy), "
                "so its definition cannot be stored: register it there (rosbags' typestore.register)"
            )
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=offered_qos_profiles
        )

    def write(self, topic: str, timestamp_ns: int, msg: object) -> None:
        """Serialize `msg` (a TYPESTORE message) to CDR and append it to `topic` at `timestamp_ns`."""
        msgtype = msg.__msgtype__  # type: ignore[attr-defined]
        self.write_cdr(topic, msgtype, timestamp_ns, TYPESTORE.serialize_cdr(msg, msgtype))

    def write_cdr(self, topic: str, msgtype: str, timestamp_ns: int, data: bytes) -> None:
        """Append CDR bytes of a `msgtype` message to `topic` at `timestamp_ns`, as they are."""
        if topic not in self._connections:
            self.add_topic(topic, msgtype)
        connection = self._connections[topic]
        if connection.msgtype != msgtype:
            raise BagError(f"{self.path}: topic {topic} holds {connection.msgtype}, cannot add a {msgtype}")
        self._writer.write(connection, int(timestamp_ns), data)
        self.counts[topic] += 1

    def __enter__(self) -> BagWriter:
        try:
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise BagError(f"{self.path}: cannot open the bag for writing ({exc})") from exc
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self._writer.close()
        else:
            self._writer.abort()


# ---------------------------------------------------------------- reading


@dataclass(frozen=True)
class BagTopic:
    """One topic of a bag. transient_local: it was recorded from latched publishers (e.g. /tf_static)."""

    name: str
    msgtype: str
    message_count: int
    transient_local: bool = False


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: receive time in ns and the CDR bytes as stored."""

    topic: str
    msgtype: str
    timestamp_ns: int
    data: bytes


class BagReader:
    """Reads any rosbag2 (folder, or a bare .mcap / .db3 file) as raw records; a context manager.

    An MCAP file without its summary (a recorder killed mid-write, a truncated copy) is read by a linear
    scan of its complete chunks; then and after any corruption, messages() raises BagError naming the path
    once it has yielded every message it could read.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag (give a rosbag2 folder or its .mcap/.db3 file)")
        self._reader: Reader | None = None
        self._scan_files: list[Path] = []  # MCAP files read by linear scan, when the index is unreadable
        self._scan_error: str | None = None
        self._scan_reason = ""
        self.topics: dict[str, BagTopic] = {}
        self.start_ns = 0
        self.end_ns = 0

    @property
    def duration_ns(self) -> int:
        return max(0, self.end_ns - self.start_ns)

    @property
    def message_count(self) -> int:
        return sum(t.message_count for t in self.topics.values())

    def __enter__(self) -> BagReader:
        try:
            reader = Reader(self.path)
            reader.open()
        except Exception as exc:  # damaged files fail inside the storage parsers with assorted errors
            reason = _describe(exc)
            mcap_files = self._mcap_files()
            if not mcap_files:
                raise BagError(f"{self.path}: not a readable rosbag2 ({reason})") from exc
            self._open_by_scan(mcap_files, reason)
            return self
        self._reader = reader
        self.start_ns, self.end_ns = (reader.start_time, reader.end_time) if reader.message_count else (0, 0)
        for connection in reader.connections:
            known = self.topics.get(connection.topic)
            latched = bool(connection.ext.offered_qos_profiles) and all(
                q.durability == QosDurability.TRANSIENT_LOCAL for q in connection.ext.offered_qos_profiles
            )
            count = connection.msgcount + (known.message_count if known else 0)
            self.topics[connection.topic] = BagTopic(connection.topic, connection.msgtype, count, latched)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def messages(
        self, topics: Collection[str] | None = None, start_ns: int | None = None
    ) -> Iterator[BagMessage]:
        """Messages of `topics` (all when None) with timestamp >= start_ns, in timestamp order (file order
        for a damaged MCAP read by scan)."""
        wanted = set(self.topics) if topics is None else set(topics)
        if self._reader is None:
            yield from self._scan_messages(wanted, start_ns)
            return
        connections = [c for c in self._reader.connections if c.topic in wanted]
        if not connections:
            return
        try:
            for connection, timestamp, data in self._reader.messages(connections, start=start_ns):
                yield BagMessage(connection.topic, connection.msgtype, timestamp, bytes(data))
        except Exception as exc:  # whatever the storage parser trips on, the rest of the bag is unreadable
            raise BagError(
                f"{self.path}: bag is corrupt past this point ({_describe(exc)}); "
                "the messages before it were read"
            ) from exc

    # A linear MCAP scan with the independent `mcap` package: complete chunks are readable even when the
    # file ends early, which rosbags (index first) refuses. Messages come in file order.
    def _mcap_files(self) -> list[Path]:
        if self.path.is_dir():
            return sorted(self.path.glob("*.mcap"))
        return [self.path] if self.path.suffix == ".mcap" else []

    def _scan(self) -> Iterator[tuple[Channel, Schema | None, Message]]:
        """Every readable message; stops at the first damaged record and notes why in _scan_error."""
        self._scan_error = None
        try:
            for file in self._scan_files:
                channels: dict[int, Channel] = {}
                schemas: dict[int, Schema] = {}
                with file.open("rb") as stream:
                    for record in StreamReader(stream, record_size_limit=2**31).records:
                        if isinstance(record, Schema):
                            schemas[record.id] = record
                        elif isinstance(record, Channel):
                            channels[record.id] = record
                        elif isinstance(record, Message) and record.channel_id in channels:
                            channel = channels[record.channel_id]
                            yield channel, schemas.get(channel.schema_id), record
        except Exception as exc:  # truncation (EndOfFile) or any damage the record parser trips on
            self._scan_error = _describe(exc)

    def _open_by_scan(self, files: list[Path], reason: str) -> None:
        self._scan_files, self._scan_reason = files, reason
        counts: Counter[str] = Counter()
        msgtypes: dict[str, str] = {}
        first_ns, last_ns = 2**63 - 1, 0
        for channel, schema, message in self._scan():
            counts[channel.topic] += 1
            msgtypes[channel.topic] = schema.name if schema else ""
            first_ns, last_ns = min(first_ns, message.log_time), max(last_ns, message.log_time)
        if not counts and self._scan_error:
            raise BagError(f"{self.path}: not a readable rosbag2 ({reason}; linear scan: {self._scan_error})")
        self.topics = {t: BagTopic(t, msgtypes[t], n) for t, n in counts.items()}
        self.start_ns, self.end_ns = (first_ns, last_ns + 1) if counts else (0, 0)

    def _scan_messages(self, wanted: set[str], start_ns: int | None) -> Iterator[BagMessage]:
        for channel, schema, message in self._scan():
            if channel.topic in wanted and (start_ns is None or message.log_time >= start_ns):
                msgtype = schema.name if schema else ""
                yield BagMessage(channel.topic, msgtype, message.log_time, message.data)
        if self._scan_error:
            raise BagError(
                f"{self.path}: bag is truncated or corrupt ({self._scan_reason}; {self._scan_error}); "
                "the complete chunks before the damage were read"
            )


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
