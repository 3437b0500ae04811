"""`aeroact-bag record|play`: rosbag2 (v9, sqlite3 or mcap) without a ROS install.

rosbags reads and writes the files (readable by `ros2 bag`); rclpy moves the bytes: record
uses generic (raw=True) subscriptions, play publishes the stored CDR bytes unchanged, paced by
the bag timestamps (`--rate`) and optionally driving `/clock` so nodes on `use_sim_time` replay
in bag time.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from tqdm import tqdm

from aeroact_ros.interface import node_seconds
from msg_adapters.stamps import time_from_ns

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
_NO_TIME = QosTime(sec=0, nsec=0)


class BagError(RuntimeError):
    """A topic that cannot be recorded or a bag that cannot be played."""


def message_class(msgtype: str) -> type:
    """'sensor_msgs/msg/Image' -> the rclpy message class (raises BagError if not installed)."""
    try:
        package, kind, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{package}.{kind}"), name)
    except (ValueError, ImportError, AttributeError) as exc:
        raise BagError(f"message type {msgtype!r} is not available in this Python environment") from exc


def qos_profile(reliable: bool, latched: bool, depth: int = 10) -> QoSProfile:
    return QoSProfile(depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def bag_qos(reliable: bool, latched: bool) -> Qos:
    """The offered-QoS record rosbag2 keeps per connection (so play can offer the same)."""
    return Qos(history=QosHistory.KEEP_LAST, depth=1 if latched else 10,
               reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               deadline=_NO_TIME, lifespan=_NO_TIME, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=_NO_TIME, avoid_ros_namespace_conventions=False)


def _publisher_qos(node: Node, topic: str) -> tuple[bool, bool]:
    """(reliable, latched) that matches every current publisher of `topic`."""
    infos = node.get_publishers_info_by_topic(topic)
    if not infos:
        return True, False
    reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return reliable, latched


def _resolve_types(node: Node, executor: Any, topics: Sequence[str], timeout: float) -> dict[str, str]:
    """topic -> type for 'topic' (discovered) or 'topic:pkg/msg/Type' (given) specs."""
    given = {}
    for spec in topics:
        topic, _, kind = spec.partition(":")
        given[node.resolve_topic_name(topic)] = kind  # "camera/x" -> "/camera/x", as discovery reports it
    deadline = time.monotonic() + timeout
    while True:
        known = dict((name, types[0]) for name, types in node.get_topic_names_and_types())
        missing = [t for t, kind in given.items() if not kind and t not in known]
        if not missing or time.monotonic() > deadline:
            break
        executor.spin_once(timeout_sec=0.1)
    if missing:
        raise BagError(f"no publisher found for {missing} within {timeout:g} s; give the type as TOPIC:pkg/msg/Type")
    return {t: kind or known[t] for t, kind in given.items()}


def _spin_until_clock(node: Node, executor: Any, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while node.get_clock().now().nanoseconds == 0:
        if time.monotonic() > deadline:
            raise BagError(f"--use-sim-time given but no /clock within {timeout:g} s")
        executor.spin_once(timeout_sec=0.05)


def _absolute(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


def record(out: Path, topics: Sequence[str], duration: float | None = None, storage: str = "sqlite3",
           use_sim_time: bool = False, discovery_timeout: float = 5.0, context: Any = None) -> dict[str, int]:
    """Record `topics` into a new bag at `out` for `duration` node-clock seconds from the start of
    recording (sim time with `use_sim_time`), or until Ctrl-C.

    Timestamps are the receipt time on the node clock (sim time with `use_sim_time`).
    Returns message counts per topic.
    """
    node = Node("aeroact_bag_record", context=context,
                parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)])
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    counts: dict[str, int] = {}
    try:
        types = _resolve_types(node, executor, topics, discovery_timeout)
        if use_sim_time:  # stamps must be sim time: wait for /clock before subscribing to anything
            _spin_until_clock(node, executor, discovery_timeout)
        with Writer(out, version=9, storage_plugin=STORAGES[storage]) as writer:
            for topic, msgtype in types.items():
                reliable, latched = _publisher_qos(node, topic)
                connection = writer.add_connection(topic, msgtype, typestore=TYPESTORE,
                                                   offered_qos_profiles=[bag_qos(reliable, latched)])
                counts[topic] = 0

                def write(raw: bytes, connection: Any = connection, topic: str = topic) -> None:
                    writer.write(connection, node.get_clock().now().nanoseconds, bytes(raw))
                    counts[topic] += 1

                node.create_subscription(message_class(msgtype), topic, write,
                                         qos_profile(reliable, latched, 100), raw=True)
            node.get_logger().info(f"recording {sorted(types)} to {out}")
            start = node_seconds(node)
            with tqdm(desc="recorded", unit="msg", disable=None) as bar:
                while rclpy.ok(context=context):
                    before = sum(counts.values())
                    try:
                        executor.spin_once(timeout_sec=0.1)
                    except (KeyboardInterrupt, ExternalShutdownException):
                        break  # Ctrl-C ends a recording normally: the bag is closed, not aborted
                    bar.update(sum(counts.values()) - before)
                    if duration is not None and node_seconds(node) - start >= duration:
                        break
    finally:
        executor.shutdown()
        node.destroy_node()
    return counts


class PlayClock:
    """Bag time during `play`: the recorded spacing divided by `rate`, slipping rather than bursting.

    A player that falls behind (a busy machine) sets bag time back to the message it is late for,
    so /clock stays continuous and messages keep their spacing: the replay runs slower instead of
    jumping ahead in bursts that overrun the subscribers' queues and camera watchdogs.
    """

    def __init__(self, start_ns: int, rate: float, slack: float, monotonic: Callable[[], float] = time.monotonic):
        self._monotonic = monotonic
        self._rate = rate
        self._slack_ns = int(slack * rate * 1e9)  # lateness (bag ns) still played on time: sleep granularity
        self._anchor = (monotonic(), start_ns)

    def now(self) -> int:
        wall, bag = self._anchor
        return bag + int((self._monotonic() - wall) * self._rate * 1e9)

    def reach(self, stamp: int) -> int:
        """Bag time now, but never past `stamp` (the next message): later, the clock slips back to it."""
        now = self.now()
        if now > stamp + self._slack_ns:
            self._anchor = (self._monotonic(), stamp)
        return min(now, stamp)


def play(bag: Path, rate: float = 1.0, clock_hz: float = 0.0, topics: Sequence[str] = (), delay: float = 1.0,
         linger: float = 0.0, context: Any = None, wait_for_subscribers: float = 0.0) -> int:
    """Publish the bag's messages at their recorded spacing divided by `rate`.

    With `clock_hz` > 0, `/clock` is published at that wall rate with the bag time, never ahead
    of the next message, and for `linger` bag seconds after the last one. A player that cannot keep
    up runs slower rather than in bursts (`PlayClock`). `delay` wall seconds
    let subscribers discover the publishers first; with `wait_for_subscribers` > 0 the player first
    waits up to that many wall seconds until every played topic has a matched subscriber (on a
    loaded machine discovery can outlast any fixed delay, and best-effort messages published
    before it are lost). Returns the number of messages published.
    """
    if rate <= 0:
        raise BagError(f"rate must be positive, got {rate}")
    node = Node("aeroact_bag_play", context=context)
    published = 0
    try:
        with Reader(bag) as reader:
            wanted = {_absolute(t) for t in topics}
            connections = [c for c in reader.connections if not wanted or _absolute(c.topic) in wanted]
            if not connections:
                raise BagError(f"{bag} has none of the topics {list(topics)}")
            publishers = {}
            for c in connections:
                offered = c.ext.offered_qos_profiles
                reliable = not offered or offered[0].reliability != QosReliability.BEST_EFFORT
                latched = bool(offered) and offered[0].durability == QosDurability.TRANSIENT_LOCAL
                publishers[c.id] = node.create_publisher(message_class(c.msgtype), c.topic,
                                                         qos_profile(reliable, latched))
            clock_pub = node.create_publisher(Clock, "/clock", 10) if clock_hz > 0 else None
            if wait_for_subscribers > 0:
                _wait_for_subscribers(node, {c.topic: publishers[c.id] for c in connections}, wait_for_subscribers)
            time.sleep(delay)
            clock = PlayClock(reader.start_time, rate, slack=1.0 / clock_hz if clock_hz > 0 else 0.01)

            def wait_until(stamp: int) -> None:
                """Sleep until bag time `stamp`, ticking /clock on the way."""
                while True:
                    now = clock.reach(stamp)
                    if clock_pub is not None:
                        clock_pub.publish(Clock(clock=time_from_ns(now)))
                    if now >= stamp:
                        return
                    step = (stamp - now) / rate * 1e-9
                    time.sleep(min(step, 1.0 / clock_hz) if clock_pub is not None else step)

            total = sum(c.msgcount for c in connections)
            for connection, stamp, raw in tqdm(reader.messages(connections=connections), total=total,
                                               desc="played", unit="msg", disable=None):
                if not rclpy.ok(context=context):
                    break
                wait_until(stamp)
                publishers[connection.id].publish(bytes(raw))
                published += 1
            if clock_pub is not None and linger > 0:
                wait_until(reader.end_time + int(linger * 1e9))
    finally:
        node.destroy_node()
    return published




def _wait_for_subscribers(node: Node, publishers: dict[str, Any], timeout: float) -> None:
    """Wait up to `timeout` wall seconds until each publisher has a matched subscription; warn
    about the topics that have none by then and play anyway."""
    deadline = time.monotonic() + timeout
    while True:
        alone = [topic for topic, pub in publishers.items() if pub.get_subscription_count() == 0]
        if not alone:
            return
        if time.monotonic() > deadline:
            node.get_logger().warning(f"no subscriber on {alone} after {timeout:.0f} s: playing anyway "
                                      "(their messages go to no one until a subscriber matches)")
            return
        time.sleep(0.05)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="aeroact-bag", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="record topics into a new rosbag2 (v9) bag")
    rec.add_argument("topics", nargs="+", help="topics to record; TOPIC:pkg/msg/Type if it has no publisher yet")
    rec.add_argument("-o", "--output", type=Path, required=True, help="bag directory to create (must not exist)")
    rec.add_argument("--storage", choices=sorted(STORAGES), default="sqlite3", help="storage plugin")
    rec.add_argument("--duration", type=float, default=None,
                     help="stop after this many node-clock seconds of recording (sim time with --use-sim-time)")
    rec.add_argument("--use-sim-time", action="store_true", help="stamp messages with /clock time")
    rec.add_argument("--discovery-timeout", type=float, default=5.0, help="seconds to wait for publishers")
    ply = sub.add_parser("play", help="publish a bag's messages with their recorded timing")
    ply.add_argument("bag", type=Path, help="bag directory")
    ply.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    ply.add_argument("--clock", type=float, default=0.0, metavar="HZ",
                     help="publish /clock with the bag time at HZ wall Hz (0 = off)")
    ply.add_argument("--topics", nargs="*", default=(), help="only these topics (default: all)")
    ply.add_argument("--delay", type=float, default=1.0, help="wall seconds to wait for subscribers first")
    ply.add_argument("--linger", type=float, default=0.0, help="bag seconds to keep /clock running after the end")
    ply.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                     help="first wait up to S wall seconds until every played topic has a subscriber (0 = off)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point `aeroact-bag` (ROS arguments after --ros-args are passed to rclpy)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_argv = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    args = build_parser().parse_args(argv[:len(argv) - len(ros_argv)])
    rclpy.init(args=["aeroact-bag", *ros_argv])
    try:
        if args.command == "record":
            counts = record(args.output, args.topics, args.duration, args.storage, args.use_sim_time,
                            args.discovery_timeout)
            print(f"recorded {sum(counts.values())} messages to {args.output}: {counts}")
        else:
            count = play(args.bag, args.rate, args.clock, args.topics, args.delay, args.linger,
                         wait_for_subscribers=args.wait_for_subscribers)
            print(f"played {count} messages from {args.bag}")
    except BagError as exc:
        print(f"aeroact-bag: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
