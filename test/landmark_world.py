"""A known static world seen by a camera on a car driving forward 1 m per frame with a slow yaw, and (run as a
script) a publisher of it over DDS as vo_node does: /tf_static base_link -> camera (optical), /tf
odom -> base_link, and /yolopoint_vo/landmarks clouds of the world points in the camera frame.

Besides one cloud per TF stamp it publishes clouds midway between two TF stamps (their pose is the linear /
slerp interpolation, here in closed form), CLOUDS_BEFORE_TF clouds stamped before the first TF, and at the end
one cloud stamped inside the TF history but older than the 10 s TF cache keeps (an extrapolation error), and one
stamped after the last TF (it waits for TF that never comes). One /tf transform is malformed (zero quaternion).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

S = 1_000_000_000
START_NS = 100 * S  # stamp of frame 0; frame k is stamped START_NS + k s
FRAMES = 16  # 16 s of TF: more than the 10 s cache
YAW_PER_FRAME = 0.02  # rad
MIDWAY_FRAMES = (3, 7, 11)  # a cloud at k + 0.5 s
CLOUDS_BEFORE_TF = 3
STALE_STAMP_NS = START_NS + int(1.5 * S)  # in the TF history, but pruned by the time it comes
FUTURE_STAMP_NS = START_NS + 30 * S  # after the last TF
CAMERA_FRAME = "camera_optical"
TRACK_ID_OFFSET = 1000
# KITTI/optical camera axes (x right, y down, z forward) in REP-103 base axes (x forward, y left, z up).
R_BASE_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
T_BASE_CAMERA = np.eye(4)
T_BASE_CAMERA[:3, :3], T_BASE_CAMERA[:3, 3] = R_BASE_CAMERA, (1.2, 0.1, 1.5)


def world_points() -> np.ndarray:
    """N×3 static points in odom: a corridor along the path, both sides, 0..3 m high."""
    rng = np.random.default_rng(7)
    count = 80
    side = np.where(rng.random(count) < 0.5, -1.0, 1.0)
    return np.stack([rng.uniform(4.0, 30.0, count), side * rng.uniform(2.0, 6.0, count),
                     rng.uniform(0.0, 3.0, count)], axis=1)


def base_pose(frame: int) -> tuple[np.ndarray, float]:
    """(position, yaw) of base_link in odom at frame k: 1 m forward per frame along the current heading."""
    position = np.zeros(3)
    for k in range(frame):
        position += (np.cos(YAW_PER_FRAME * k), np.sin(YAW_PER_FRAME * k), 0.0)
    return position, YAW_PER_FRAME * frame


def T_odom_base(position: np.ndarray, yaw: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = position
    return T


def midway_pose(frame: int) -> tuple[np.ndarray, float]:
    """The pose at frame + 0.5 as TF interpolates it: mean position, mean yaw (slerp of a yaw is linear)."""
    (p0, yaw0), (p1, yaw1) = base_pose(frame), base_pose(frame + 1)
    return (p0 + p1) / 2.0, (yaw0 + yaw1) / 2.0


def visible(T_odom_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(track ids, points in the camera frame) of the world points 1..40 m in front of the camera."""
    T_camera_odom = np.linalg.inv(T_odom_camera)
    points = world_points() @ T_camera_odom[:3, :3].T + T_camera_odom[:3, 3]
    keep = (points[:, 2] > 1.0) & (points[:, 2] < 40.0)
    return np.flatnonzero(keep) + TRACK_ID_OFFSET, points[keep]


def mapped_clouds() -> list[tuple[int, np.ndarray]]:
    """(stamp_ns, T_odom_camera) of every cloud that TF can give."""
    clouds = [(START_NS + k * S, T_odom_base(*base_pose(k)) @ T_BASE_CAMERA) for k in range(FRAMES)]
    clouds += [(START_NS + k * S + S // 2, T_odom_base(*midway_pose(k)) @ T_BASE_CAMERA) for k in MIDWAY_FRAMES]
    return clouds


def _publish(delay_s: float, report_path: str) -> None:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TransformStamped
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import Header
    from tf2_msgs.msg import TFMessage

    from yolopoint_ros.ros.client import Landmarks, landmarks_to_msg
    from yolopoint_ros.ros.conversions import transform_from_matrix

    def header(stamp_ns: int, frame_id: str) -> Header:
        msg = Header(frame_id=frame_id)
        msg.stamp.sec, msg.stamp.nanosec = divmod(stamp_ns, S)
        return msg

    def transform(stamp_ns: int, parent: str, child: str, T: np.ndarray) -> TransformStamped:
        return TransformStamped(header=header(stamp_ns, parent), child_frame_id=child,
                                transform=transform_from_matrix(T))

    def cloud(stamp_ns: int, T_odom_camera: np.ndarray) -> PointCloud2:
        track_ids, points = visible(T_odom_camera)
        landmarks = Landmarks(points.astype(np.float32), track_ids.astype(np.int32), np.ones(len(points), bool),
                              np.zeros((len(points), 4), np.float32))
        return landmarks_to_msg(landmarks, header(stamp_ns, CAMERA_FRAME))

    rclpy.init()
    node = rclpy.create_node("landmark_world")
    reliable = QoSReliabilityPolicy.RELIABLE
    tf_pub = node.create_publisher(TFMessage, "/tf", QoSProfile(depth=100, reliability=reliable))
    static_pub = node.create_publisher(TFMessage, "/tf_static", QoSProfile(
        depth=1, reliability=reliable, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL))
    landmarks_pub = node.create_publisher(PointCloud2, "/yolopoint_vo/landmarks", QoSProfile(depth=100))
    diagnostics: list[dict] = []

    def on_diagnostics(msg: DiagnosticArray) -> None:
        diagnostics.extend({kv.key: kv.value for kv in status.values} for status in msg.status
                           if "landmark map" in status.name)

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
    executor = SingleThreadedExecutor()
    executor.add_node(node)

    def wait(seconds: float, until=lambda: False) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not until():
            executor.spin_once(timeout_sec=0.01)

    publishers = (tf_pub, static_pub, landmarks_pub)
    wait(20.0, lambda: all(p.get_subscription_count() > 0 for p in publishers))
    wait(0.5)  # the subscriber matches us a little after we see it
    first_T = T_odom_base(*base_pose(0)) @ T_BASE_CAMERA
    for i in range(CLOUDS_BEFORE_TF):
        landmarks_pub.publish(cloud(START_NS - (CLOUDS_BEFORE_TF - i) * S, first_T))
    bad = transform(START_NS, "odom", "bogus", np.eye(4))
    bad.transform.rotation.w = 0.0
    tf_pub.publish(TFMessage(transforms=[bad]))
    wait(0.3)
    static_pub.publish(TFMessage(transforms=[transform(START_NS, "base_link", CAMERA_FRAME, T_BASE_CAMERA)]))
    wait(0.2)
    period_s = 0.05
    events = [(k * period_s + delay_s, "tf", k) for k in range(FRAMES)]
    events += [(k * period_s, "cloud", (stamp, T)) for k, (stamp, T) in enumerate(mapped_clouds()[:FRAMES])]
    events += [((k + 0.5) * period_s, "cloud", clouds) for k, clouds in zip(MIDWAY_FRAMES, mapped_clouds()[FRAMES:],
                                                                               strict=True)]
    start = time.monotonic()
    for due, kind, payload in sorted(events, key=lambda event: event[0]):
        wait(start + due - time.monotonic())
        if kind == "tf":
            tf_pub.publish(TFMessage(transforms=[transform(START_NS + payload * S, "odom", "base_link",
                                                           T_odom_base(*base_pose(payload)))]))
        else:
            landmarks_pub.publish(cloud(*payload))
    wait(0.3)
    landmarks_pub.publish(cloud(STALE_STAMP_NS, first_T))
    landmarks_pub.publish(cloud(FUTURE_STAMP_NS, first_T))
    for publisher in publishers:
        publisher.wait_for_all_acked(Duration(seconds=5))
    total = CLOUDS_BEFORE_TF + len(mapped_clouds()) + 2
    wait(5.0, lambda: bool(diagnostics) and diagnostics[-1]["clouds_received"] == str(total)
         and diagnostics[-1]["waiting_for_tf"] == "0")
    with open(report_path, "w") as out:
        json.dump(diagnostics[-1] if diagnostics else {}, out)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--tf-delay", type=float, default=0.0, help="publish each /tf this late (s)")
    parser.add_argument("--diagnostics-report", required=True, help="write landmark_map's last diagnostics here")
    args = parser.parse_args()
    _publish(args.tf_delay, args.diagnostics_report)
