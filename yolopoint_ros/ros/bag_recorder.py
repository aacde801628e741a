"""bag_recorder: records live topics into a rosbag2 (MCAP or sqlite3), storing the CDR bytes as they arrive;
the counterpart of bag_player.

Each topic's type comes from the ROS graph (topics that appear later are picked up when they do); the
subscription adapts to the QoS its publishers offer, as rosbag2 does, and those offered profiles go into the
bag's metadata, so a latched topic (/tf_static, ~/class_names) replays latched. The bag is written next to OUT
under a temporary name and renamed to OUT when complete.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.validate_topic_name import validate_topic_name
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from yolopoint_ros.cli import report_error
from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.data.bag import STORAGES, BagWriter
from yolopoint_ros.errors import BagError, ConfigError
from yolopoint_ros.ros.executable import message_class, split_ros_args, start_node, stop_on_signals

RECORD_DEPTH = 100  # keep-last history per topic: how far the bag writing may lag behind a burst
GRAPH_POLL_PERIOD_S = 0.2  # how often the graph is checked for the topics not yet subscribed
WAIT_REPORT_PERIOD_S = 5.0  # how often to say which topics have not been published yet
DRAIN_S = 1.0  # at the stop, at most this long to write what had already arrived


def _qos_time(duration: Duration) -> QosTime:
    sec, nsec = divmod(duration.nanoseconds, 1_000_000_000)
    return QosTime(sec=sec, nsec=nsec)


def offered_qos(profile: QoSProfile) -> Qos:
    """A publisher's offered QoS (from the graph) as rosbag2 metadata stores it; the policies' names match."""
    return Qos(
        history=QosHistory[profile.history.name],
        depth=profile.depth,
        reliability=QosReliability[profile.reliability.name],
        durability=QosDurability[profile.durability.name],
        deadline=_qos_time(profile.deadline),
        lifespan=_qos_time(profile.lifespan),
        liveliness=QosLiveliness[profile.liveliness.name],
        liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )


def subscription_qos(offered: list[QoSProfile]) -> QoSProfile:
    """rosbag2's rule: reliable when every publisher is, else best effort (which takes from both); transient
    local when every publisher is, so what a latched publisher sent before we started is recorded too."""
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=RECORD_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def check_topic_name(name: str) -> None:
    """ConfigError naming `name` when it is not a valid ROS topic name."""
    try:
        validate_topic_name(name)
    except Exception as exc:  # rclpy's InvalidTopicNameException: the reason, then the name with a caret
        reason = str(exc).splitlines()[0].removeprefix("Invalid topic name: ").rstrip(":")
        raise ConfigError(
            f"--topics {name!r}: not a valid ROS topic name ({reason}); e.g. /camera/image_raw"
        ) from exc


class BagRecorder:
    """Subscribes `topics` (resolved names) as their publishers appear and writes what arrives to `writer`."""

    def __init__(self, node: Node, writer: BagWriter, topics: list[str]):
        self.node, self.writer = node, writer
        self.topics = topics
        self.waiting = list(topics)  # not yet subscribed: no publisher seen so far

    def subscribe_new(self) -> None:
        """Subscribe each waiting topic that now has publishers; ConfigError for a type we cannot record."""
        types = dict(self.node.get_topic_names_and_types())
        for topic in [t for t in self.waiting if t in types]:
            publishers = self.node.get_publishers_info_by_topic(topic)
            if not publishers:  # only subscribers so far: the offered QoS is not known yet
                continue
            if len(types[topic]) > 1:
                raise ConfigError(
                    f"--topics {topic}: published with several types ({', '.join(types[topic])}); a bag topic "
                    "holds one type: make its publishers agree, or leave it out of --topics"
                )
            (msgtype,) = types[topic]
            offered = [p.qos_profile for p in publishers]
            try:
                msg_class = message_class(msgtype)
                self.writer.add_topic(topic, msgtype, [offered_qos(q) for q in offered])
            except BagError as exc:
                raise ConfigError(f"--topics {topic}: {exc}; or leave {topic} out of --topics") from exc
            qos = subscription_qos(offered)
            self.node.create_subscription(
                msg_class, topic, lambda data, t=topic, m=msgtype: self._write(t, m, data), qos, raw=True
            )
            self.waiting.remove(topic)
            print(
                f"bag_recorder: recording {topic} ({msgtype}, {qos.reliability.name.lower()}, "
                f"{qos.durability.name.lower()})",
                file=sys.stderr,
                flush=True,
            )

    def _write(self, topic: str, msgtype: str, data: bytes) -> None:
        self.writer.write_cdr(topic, msgtype, self.node.get_clock().now().nanoseconds, data)

    def record(self, stop: threading.Event, duration_s: float | None) -> None:
        """Spin until `stop` is set or `duration_s` has passed, then write what had arrived by then."""
        executor = SingleThreadedExecutor(context=self.node.context)
        executor.add_node(self.node)
        started = time.monotonic()
        poll_at = report_at = started
        while not stop.is_set() and (duration_s is None or time.monotonic() - started < duration_s):
            now = time.monotonic()
            if self.waiting and now >= poll_at:
                self.subscribe_new()
                poll_at = now + GRAPH_POLL_PERIOD_S
            if self.waiting and now >= report_at + WAIT_REPORT_PERIOD_S:
                print(f"bag_recorder: waiting for {', '.join(self.waiting)} to be published", file=sys.stderr)
                report_at = now
            executor.spin_once(timeout_sec=0.05)
        drain_until = time.monotonic() + DRAIN_S
        written = -1
        while written != self.writer.counts.total() and time.monotonic() < drain_until:
            written = self.writer.counts.total()
            executor.spin_once(timeout_sec=0)
        executor.remove_node(self.node)

    def report(self, out: Path) -> str:
        counts = self.writer.counts
        lines = [f"bag_recorder: wrote {out} with {sum(counts.values())} messages"]
        lines += [f"  {topic}: {counts[topic]}" for topic in self.topics]
        return "\n".join(lines)


def record(
    node: Node, out: Path, topics: list[str], storage: str, duration_s: float | None, stop: threading.Event
) -> str:
    """Record into OUT through a temporary sibling; returns the report. ConfigError for a topic whose type cannot
    be recorded: what was recorded by then is kept at OUT, and when that is nothing, OUT is not written."""
    with atomic_path(out, clean_stale=True) as tmp, BagWriter(tmp, storage) as writer:
        recorder = BagRecorder(node, writer, topics)
        try:
            recorder.record(stop, duration_s)
        except ConfigError as exc:
            if not writer.counts:
                raise ConfigError(f"{exc}; {out} was not written") from exc
            error = ConfigError(f"{exc}; what was recorded before is in {out}")
        else:
            error = None
    for topic in recorder.waiting:
        print(f"bag_recorder: {topic} was never published; check its name (ros2 topic list)", file=sys.stderr)
    if error is not None:
        raise error
    return recorder.report(out)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bag_recorder",
        description="Record live ROS 2 topics into a rosbag2 (MCAP or sqlite3) with the QoS their publishers offer. "
        "Stop with Ctrl-C or SIGTERM (or --duration): the bag is finished and renamed to OUT. ROS arguments after "
        "--ros-args are honoured.",
    )
    parser.add_argument("out", type=Path, help="bag folder to create (must not exist)")
    parser.add_argument(
        "--topics", nargs="+", required=True, metavar="T", help="topics to record; they may appear later"
    )
    parser.add_argument("--storage", choices=STORAGES, default="mcap", help="rosbag2 storage (default: mcap)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until stopped)")
    return parser


def main(argv: list[str] | None = None) -> int:
    own_args, ros_args = split_ros_args(sys.argv[1:] if argv is None else list(argv))
    args = build_parser().parse_args(own_args)
    out: Path = args.out
    try:
        if out.exists() or out.is_symlink():
            raise ConfigError(f"{out} exists; remove it or choose another OUT")
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise ConfigError(f"--duration {args.duration}: must be a positive number of seconds")
        for topic in args.topics:
            check_topic_name(topic)
        stop = stop_on_signals()
        node = start_node("bag_recorder", ros_args)
    except ConfigError as exc:
        return report_error("bag_recorder", exc)
    try:
        topics = list(dict.fromkeys(node.resolve_topic_name(t) for t in args.topics))
        print(record(node, out, topics, args.storage, args.duration, stop), flush=True)
    except ConfigError as exc:
        return report_error("bag_recorder", exc)
    except (BagError, OSError) as exc:
        return report_error("bag_recorder", exc, 1)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
