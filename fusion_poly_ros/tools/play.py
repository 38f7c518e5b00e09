"""`fusion-poly play BAG`: publish a bag's topics over DDS with their original timing, like `ros2 bag play`.

Messages are published as the raw CDR bytes stored in the bag (no decoding). Each topic keeps the reliability
and durability recorded in the bag's offered QoS (transient-local topics such as camera extrinsics stay
transient local; without recorded QoS, topics ending in "/extrinsics" are transient local). With a clock rate,
rosgraph_msgs/Clock is published on /clock at that rate and just before every message with the message's
time, for nodes running with use_sim_time.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

from fusion_poly_ros.errors import UserError

from .common import message_class, ros_session

CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
MIN_DEPTH = 10


@dataclass
class PlayOptions:
    """Playback settings: rate factor, /clock rate in Hz (0 = none), looping, start-up waits."""

    rate: float = 1.0
    clock_hz: float = 0.0
    loop: bool = False
    delay: float = 0.0
    wait_for_subscribers: float = 0.0
    topics: Sequence[str] | None = None
    progress: bool | None = None


@dataclass(frozen=True)
class TopicQos:
    """What a topic's publisher offers: reliable or best effort, transient local or volatile, history depth."""

    reliable: bool = True
    transient_local: bool = False
    depth: int = MIN_DEPTH


def bag_qos(connection: Any) -> TopicQos:
    """QoS of a bag connection from its recorded offered QoS profiles (first profile), else from its name."""
    from rosbags.interfaces import QosDurability, QosReliability
    profiles = list(getattr(getattr(connection, "ext", None), "offered_qos_profiles", None) or [])
    if not profiles:
        return TopicQos(transient_local=connection.topic.endswith("/extrinsics"))
    p = profiles[0]
    return TopicQos(reliable=p.reliability != QosReliability.BEST_EFFORT,
                    transient_local=p.durability == QosDurability.TRANSIENT_LOCAL,
                    depth=max(MIN_DEPTH, int(p.depth or 0)))


def rclpy_qos(q: TopicQos, depth: int | None = None) -> Any:
    """rclpy QoSProfile (KEEP_LAST) for a TopicQos; transient-local depth covers every message of the topic."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=max(q.depth, depth or 0),
        reliability=ReliabilityPolicy.RELIABLE if q.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if q.transient_local else DurabilityPolicy.VOLATILE)


def _open_reader(paths: Sequence[str | Path]) -> Any:
    from rosbags.highlevel import AnyReader
    missing = [str(p) for p in paths if not Path(p).exists()]
    if missing:
        raise UserError(f"bag not found: {', '.join(missing)}")
    empty = [str(p) for p in paths if Path(p).is_dir() and not any(Path(p).iterdir())]
    if empty:
        raise UserError(f"{', '.join(empty)}: empty directory, expected a rosbag2 directory or an .mcap file")
    try:
        reader = AnyReader([Path(p) for p in paths])
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated error types for unreadable bags
        raise UserError(f"cannot open bag {', '.join(map(str, paths))}: {type(exc).__name__}: {exc}") from exc
    return reader


class Player:
    """Publishers for a bag's topics, and the timed publication loop."""

    def __init__(self, node: Any, reader: Any, options: PlayOptions) -> None:
        self.node, self.reader, self.options = node, reader, options
        if options.rate <= 0:
            raise UserError(f"--rate must be > 0, got {options.rate}")
        self.connections = [c for c in reader.connections if options.topics is None or c.topic in options.topics]
        if not self.connections:
            raise UserError("no topics to play (check --topics against the bag)")
        self.publishers = self._make_publishers()
        self.clock = self._make_clock() if options.clock_hz > 0 else None

    def _make_publishers(self) -> dict[str, Any]:
        by_topic: dict[str, Any] = {}
        for c in self.connections:
            if c.topic in by_topic:
                if by_topic[c.topic][0] != c.msgtype:
                    raise UserError(f"topic {c.topic} has several types in the bag: {by_topic[c.topic][0]}, "
                                    f"{c.msgtype}")
                by_topic[c.topic][1] += c.msgcount
                continue
            by_topic[c.topic] = [c.msgtype, c.msgcount, bag_qos(c)]
        return {topic: self.node.create_publisher(message_class(msgtype), topic, rclpy_qos(q, count))
                for topic, (msgtype, count, q) in by_topic.items()}

    def _make_clock(self) -> Any:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        return self.node.create_publisher(message_class(CLOCK_TYPE), CLOCK_TOPIC,
                                          QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))

    # ------------------------------------------------------------------ start-up
    def wait_for_subscribers(self) -> list[str]:
        """Wait (at most options.wait_for_subscribers s) until every topic has a subscriber; the topics without."""
        deadline = time.monotonic() + self.options.wait_for_subscribers
        while True:
            lonely = [t for t, p in self.publishers.items() if p.get_subscription_count() == 0]
            if not lonely or time.monotonic() >= deadline:
                return lonely
            time.sleep(0.05)

    # ------------------------------------------------------------------ playback
    def play(self) -> int:
        """Publish every message at its original (rate-scaled) time; loops if asked. Returns messages published."""
        from tqdm import tqdm
        total = self.reader.message_count if self.options.topics is None else sum(
            c.msgcount for c in self.connections)
        published = 0
        with tqdm(total=total, unit="msg", desc="play", file=sys.stderr, disable=self._no_progress()) as bar:
            while True:
                published += self._play_once(bar)
                if not self.options.loop or not self.node.context.ok():
                    return published
                bar.reset()

    def _no_progress(self) -> bool | None:
        return None if self.options.progress is None else not self.options.progress

    def _play_once(self, bar: Any) -> int:
        start_wall, start_bag = time.monotonic(), None
        count = 0
        for connection, stamp_ns, raw in self._messages():
            t = stamp_ns * 1e-9
            if start_bag is None:
                start_bag = t
            self._wait_until(start_wall + (t - start_bag) / self.options.rate, start_wall, start_bag)
            if not self.node.context.ok():
                break
            self._publish_clock(t)
            self.publishers[connection.topic].publish(bytes(raw))
            count += 1
            bar.update()
        return count

    def _messages(self) -> Iterator[tuple[Any, int, bytes]]:
        yield from self.reader.messages(connections=self.connections)

    def _wait_until(self, wall: float, start_wall: float, start_bag: float) -> None:
        period = 1.0 / self.options.clock_hz if self.clock is not None else None
        while self.node.context.ok():
            now = time.monotonic()
            if now >= wall:
                return
            if period is None:
                time.sleep(min(wall - now, 0.1))
                continue
            self._publish_clock(start_bag + (now - start_wall) * self.options.rate)
            time.sleep(min(wall - now, period))

    def _publish_clock(self, t: float) -> None:
        if self.clock is None:
            return
        ns = int(round(t * 1e9))
        msg = message_class(CLOCK_TYPE)()
        msg.clock.sec, msg.clock.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        self.clock.publish(msg)

    def finish(self, timeout: float = 2.0) -> None:
        """Wait until reliable subscribers acknowledged everything (bounded by `timeout` per topic)."""
        from rclpy.duration import Duration
        for pub in self.publishers.values():
            if self.node.context.ok():
                pub.wait_for_all_acked(Duration(seconds=timeout))


def play(paths: Sequence[str | Path], options: PlayOptions) -> int:
    """Play the bag(s) at `paths`; returns the number of messages published."""
    reader = _open_reader(paths)
    try:
        with ros_session("fusion_poly_play") as node:
            player = Player(node, reader, options)
            lonely = player.wait_for_subscribers() if options.wait_for_subscribers > 0 else []
            if lonely:
                print(f"play: no subscriber yet on {', '.join(lonely)}", file=sys.stderr)
            if options.delay > 0:
                time.sleep(options.delay)
            published = player.play()
            player.finish()
            return published
    finally:
        reader.close()
