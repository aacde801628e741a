"""The project's own small TF buffer (tf2_ros is not among the pip wheels): a TransformTree fed by /tf and
/tf_static with tf2's QoS."""

from __future__ import annotations

from rclpy.node import Node
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from tf2_msgs.msg import TFMessage

from yolopoint_ros.errors import InputError
from yolopoint_ros.transform_tree import DEFAULT_CACHE_S, TransformTree

TF_QOS = QoSProfile(depth=100, reliability=QoSReliabilityPolicy.RELIABLE,
                    durability=QoSDurabilityPolicy.VOLATILE)
# Late joiners get every static publisher's latched message; depth 100 (as tf2_ros's static listener) so
# several publishers' messages arriving together are all kept.
TF_STATIC_QOS = QoSProfile(depth=100, reliability=QoSReliabilityPolicy.RELIABLE,
                           durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)


class TfBuffer(TransformTree):
    """Subscribes `node` to /tf and /tf_static and answers `lookup(target, source, stamp_ns)` from what came.

    Transforms that cannot be used (non-finite, zero quaternion, a frame its own parent) are counted in
    `rejected` and logged, never stored.
    """

    def __init__(self, node: Node, cache_s: float = DEFAULT_CACHE_S):
        super().__init__(cache_s)
        self._node = node
        self.rejected = 0
        node.create_subscription(TFMessage, "/tf", lambda msg: self._on_message(msg, static=False), TF_QOS)
        node.create_subscription(TFMessage, "/tf_static", lambda msg: self._on_message(msg, static=True),
                                 TF_STATIC_QOS)

    def _on_message(self, msg: TFMessage, static: bool) -> None:
        for transform in msg.transforms:
            stamp = transform.header.stamp
            t, q = transform.transform.translation, transform.transform.rotation
            try:
                self.set_transform(transform.header.frame_id, transform.child_frame_id,
                                   stamp.sec * 1_000_000_000 + stamp.nanosec, (t.x, t.y, t.z), (q.x, q.y, q.z, q.w),
                                   static=static)
            except InputError as exc:
                self.rejected += 1
                self._node.get_logger().warning(f"{'/tf_static' if static else '/tf'}: {exc}; ignored",
                                                throttle_duration_sec=5.0)
