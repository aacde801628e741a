"""bag_player: replays any rosbag2 over ROS 2 at its recorded pace × rate, publishing the stored CDR bytes
as they are, plus /clock; topic selection, remapping, start offset, loop and waiting for subscribers."""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from yolopoint_ros.cli import report_error
from yolopoint_ros.data.bag import BagReader
from yolopoint_ros.errors import BagError, ConfigError
from yolopoint_ros.ros.executable import message_class, split_ros_args, start_node, stop_on_signals

PUBLISH_DEPTH = 100  # keep-last history: a slow reliable subscriber may lag this many messages per topic
# A publisher sees a subscriber before that subscriber has matched the publisher; what is sent in between
# may be lost to a volatile subscriber, so after the counts are reached playback waits this much longer.
MATCH_SETTLE_S = 0.5
# At the end, how long to wait for subscribers to acknowledge the last messages: a subscriber drops what it
# has not yet taken when the publisher goes. Acks come with Fast DDS's heartbeat (3 s); a burst that lost
# UDP fragments needs a few more rounds.
ACK_TIMEOUT_S = 10.0
PROGRESS_PERIOD_S = 0.5
WAIT_REPORT_PERIOD_S = 2.0  # while waiting for subscribers, how often to say which topics still lack them


@dataclass(frozen=True)
class PlaybackOptions:
    """What and how to replay. topics None = every topic; remaps map bag topic names to published names."""

    rate: float = 1.0
    start_offset_s: float = 0.0
    loop: bool = False
    topics: tuple[str, ...] | None = None
    remaps: dict[str, str] = field(default_factory=dict)
    wait_for_subscribers: int = 0
    wait_timeout_s: float | None = None
    clock: bool = True
    clock_hz: float = 40.0

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise ConfigError(f"--rate {self.rate}: must be a positive factor (1.0 = recorded speed)")
        if not self.start_offset_s >= 0:
            raise ConfigError(
                f"--start-offset {self.start_offset_s}: must be >= 0 seconds from the bag start"
            )
        if self.wait_for_subscribers < 0:
            raise ConfigError(f"--wait-for-subscribers {self.wait_for_subscribers}: must be >= 0")
        if self.wait_timeout_s is not None:
            if not self.wait_timeout_s > 0:
                raise ConfigError(f"--wait-timeout {self.wait_timeout_s}: must be a positive number of seconds")
            if not self.wait_for_subscribers:
                raise ConfigError(
                    f"--wait-timeout {self.wait_timeout_s}: only applies while waiting; add --wait-for-subscribers"
                )
        if not self.clock_hz > 0:
            raise ConfigError(f"--clock-hz {self.clock_hz}: must be positive")


def parse_remap(text: str) -> tuple[str, str]:
    """'FROM:=TO' -> (FROM, TO)."""
    source, sep, target = text.partition(":=")
    if not sep or not source or not target:
        raise ConfigError(
            f"--remap {text!r}: expected FROM:=TO, e.g. /kitti/camera_gray_left/image_raw:=/image"
        )
    return source, target


class BagPlayer:
    """Publishes a bag's messages on a node at their recorded pace; `counts` holds messages sent per topic."""

    def __init__(self, node: Node, reader: BagReader, options: PlaybackOptions, stop: threading.Event):
        self.node, self.reader, self.options, self.stop = node, reader, options, stop
        self.counts: Counter[str] = Counter()
        self.warnings: list[str] = []
        selected = options.topics if options.topics is not None else tuple(sorted(reader.topics))
        missing = [t for t in selected if t not in reader.topics]
        if missing:
            raise ConfigError(
                f"{reader.path}: topics {', '.join(missing)} are not in the bag; "
                f"it has {', '.join(reader.topics)}"
            )
        self.publishers: dict[str, Publisher] = {}
        for topic in selected:
            info = reader.topics[topic]
            try:
                msg_class = message_class(info.msgtype)
            except BagError as exc:
                self.warnings.append(f"topic {topic}: {exc}; not replayed")
                continue
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=PUBLISH_DEPTH,
                reliability=ReliabilityPolicy.RELIABLE,
                # latched topics (e.g. /tf_static) stay latched so late subscribers still get them
                durability=DurabilityPolicy.TRANSIENT_LOCAL
                if info.transient_local
                else DurabilityPolicy.VOLATILE,
            )
            self.publishers[topic] = node.create_publisher(msg_class, options.remaps.get(topic, topic), qos)
        self.clock_publisher: Publisher | None = None
        if options.clock and "/clock" in {options.remaps.get(t, t) for t in self.publishers}:
            self.warnings.append(
                "the bag's own /clock is replayed, so no /clock is generated (or use --no-clock)"
            )
        elif options.clock:
            clock_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
            self.clock_publisher = node.create_publisher(Clock, "/clock", clock_qos)
        self._progress_at = 0.0

    def wait_for_subscribers(self) -> bool:
        """Block until every replayed topic has the requested number of subscribers; False when stopped.

        Says on stderr every WAIT_REPORT_PERIOD_S which topics still lack subscribers; ConfigError naming them
        once wait_timeout_s has passed.
        """
        wanted, timeout = self.options.wait_for_subscribers, self.options.wait_timeout_s
        started = time.monotonic()
        report_at = started + WAIT_REPORT_PERIOD_S
        while not self.stop.is_set():
            counts = {topic: p.get_subscription_count() for topic, p in self.publishers.items()}
            lacking = {topic: n for topic, n in counts.items() if n < wanted}
            if not lacking:
                return not self.stop.wait(MATCH_SETTLE_S)
            described = ", ".join(
                f"{self.options.remaps.get(topic, topic)} ({n} of {wanted} subscribers)"
                for topic, n in lacking.items()
            )
            now = time.monotonic()
            if timeout is not None and now - started >= timeout:
                ready = " ".join(topic for topic in counts if topic not in lacking)
                raise ConfigError(
                    f"--wait-timeout {timeout:g}: still no subscribers for {described} after {timeout:g} s; "
                    f"start their subscribers, or leave those topics out with --topics {ready or '...'}"
                )
            if now >= report_at:
                print(f"bag_player: waiting for subscribers: {described}", file=sys.stderr, flush=True)
                report_at = now + WAIT_REPORT_PERIOD_S
            self.stop.wait(0.05)
        return False

    def play(self) -> None:
        """Replay once (or until stopped; forever with loop)."""
        start_ns = self.reader.start_ns + int(self.options.start_offset_s * 1e9)
        if self.reader.message_count and start_ns >= self.reader.end_ns:
            raise ConfigError(
                f"--start-offset {self.options.start_offset_s}: past the end of {self.reader.path} "
                f"(duration {self.reader.duration_ns / 1e9:.3f} s)"
            )
        while not self.stop.is_set():
            self._play_pass(start_ns)
            if not self.options.loop:
                break

    def _play_pass(self, start_ns: int) -> None:
        rate, clock_period = self.options.rate, 1.0 / self.options.clock_hz
        wall_start = time.monotonic()
        next_clock = wall_start
        self._publish_clock(start_ns)
        for msg in self.reader.messages(self.publishers, start_ns=start_ns):
            due = wall_start + (msg.timestamp_ns - start_ns) / 1e9 / rate
            while (now := time.monotonic()) < due:
                if self.clock_publisher is not None and now >= next_clock:
                    self._publish_clock(start_ns + int((now - wall_start) * rate * 1e9))
                    next_clock = now + clock_period
                wake = min(due, next_clock) if self.clock_publisher is not None else due
                if self.stop.wait(max(0.0, wake - time.monotonic())):
                    return
            if self.stop.is_set():
                return
            self.publishers[msg.topic].publish(msg.data)
            self.counts[msg.topic] += 1
            self._progress(msg.timestamp_ns)

    def _publish_clock(self, stamp_ns: int) -> None:
        if self.clock_publisher is None:
            return
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = divmod(stamp_ns, 1_000_000_000)
        self.clock_publisher.publish(clock)

    def _progress(self, stamp_ns: int) -> None:
        now = time.monotonic()
        if now - self._progress_at < PROGRESS_PERIOD_S:
            return
        self._progress_at = now
        elapsed = (stamp_ns - self.reader.start_ns) / 1e9
        line = (
            f"bag_player: {elapsed:8.2f} / {self.reader.duration_ns / 1e9:.2f} s bag time, "
            f"{sum(self.counts.values())} messages published"
        )
        # a live line on a terminal; whole lines in logs
        sys.stderr.write(f"\r{line}" if sys.stderr.isatty() else f"{line}\n")
        sys.stderr.flush()

    def wait_for_acknowledgements(self) -> None:
        """Give reliable subscribers time to receive the last messages before the process ends."""
        deadline = time.monotonic() + ACK_TIMEOUT_S
        for publisher in self.publishers.values():
            publisher.wait_for_all_acked(Duration(seconds=max(0.0, deadline - time.monotonic())))

    def report(self) -> str:
        lines = [f"bag_player: published {sum(self.counts.values())} messages"]
        lines += [f"  {topic}: {self.counts[topic]}" for topic in self.publishers]
        return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bag_player",
        description="Replay a rosbag2 (MCAP or sqlite3) with its recorded timing. Give BAG first: --topics, "
        "--remap and --wait-for-subscribers take a variable number of values. ROS arguments after --ros-args "
        "are honoured (e.g. --ros-args -r /kitti/camera_gray_left/image_raw:=/image).",
    )
    parser.add_argument("bag", help="rosbag2 folder, or a bare .mcap/.db3 file")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1.0)")
    parser.add_argument(
        "--start-offset", type=float, default=0.0, metavar="S", help="skip S seconds of the bag"
    )
    parser.add_argument("--loop", action="store_true", help="replay until interrupted")
    parser.add_argument("--topics", nargs="+", metavar="T", help="replay only these topics (default: all)")
    parser.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO", help="publish topic FROM as TO")
    parser.add_argument(
        "--wait-for-subscribers",
        type=int,
        nargs="?",
        const=1,
        default=0,
        metavar="N",
        help="before playing, wait until every replayed topic has N subscribers (N defaults to 1); says every "
        f"{WAIT_REPORT_PERIOD_S:g} s on stderr which topics still lack them",
    )
    parser.add_argument(
        "--wait-timeout",
        type=float,
        metavar="S",
        help="with --wait-for-subscribers: give up after S seconds, naming the topics still lacking subscribers, "
        "exit code 2 (default: wait until interrupted)",
    )
    parser.add_argument(
        "--clock", action=argparse.BooleanOptionalAction, default=True, help="publish /clock (default: on)"
    )
    parser.add_argument("--clock-hz", type=float, default=40.0, help="/clock publishing rate (default 40)")
    return parser


def main(argv: list[str] | None = None) -> int:
    own_args, ros_args = split_ros_args(sys.argv[1:] if argv is None else list(argv))
    args = build_parser().parse_args(own_args)
    try:
        options = PlaybackOptions(
            rate=args.rate,
            start_offset_s=args.start_offset,
            loop=args.loop,
            topics=tuple(args.topics) if args.topics else None,
            remaps=dict(parse_remap(r) for r in args.remap),
            wait_for_subscribers=args.wait_for_subscribers,
            wait_timeout_s=args.wait_timeout,
            clock=args.clock,
            clock_hz=args.clock_hz,
        )
    except ConfigError as exc:
        return report_error("bag_player", exc)
    stop = stop_on_signals()
    try:
        node = start_node("bag_player", ros_args)
    except ConfigError as exc:
        return report_error("bag_player", exc)
    status = 0
    try:
        with BagReader(args.bag) as reader:
            player = BagPlayer(node, reader, options, stop)
            for warning in player.warnings:
                print(f"bag_player: {warning}", file=sys.stderr)
            if not player.publishers:
                return report_error("bag_player", BagError(f"{reader.path}: nothing to replay; check --topics "
                                                           "against the bag's topics"), 1)
            try:
                if not options.wait_for_subscribers or player.wait_for_subscribers():
                    player.play()
            except BagError as exc:
                if sys.stderr.isatty():
                    sys.stderr.write("\n")  # end the live progress line
                status = report_error("bag_player", exc, 1)
            player.wait_for_acknowledgements()
            if sys.stderr.isatty():
                sys.stderr.write("\n")  # end the live progress line
            print(player.report(), flush=True)
    except (BagError, ConfigError) as exc:
        status = report_error("bag_player", exc, 2 if isinstance(exc, ConfigError) else 1)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    raise SystemExit(main())
