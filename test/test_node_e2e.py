"""End to end over real DDS: `fusion-poly play` (a subprocess) of a synthetic bag into the node, whose ~/tracks
must equal offline replay of the same bag tick by tick, with no ghost markers left in ~/markers.

Determinism: the node's buffer emits a tick as soon as its watermarks say it is complete, which depends only
on the message stamps and on each topic arriving in order, never on wall-clock latency, as long as
buffer.max_latency is not reached. It is set to 60 s here, so no tick is ever emitted by time; the tail of the
bag, which no later message completes, is emitted by node.flush() once every message of the bag has been
received - exactly what replay's end-of-bag flush() does. (With --clock and use_sim_time, emission would still
depend on when /clock messages arrive relative to the data, and the tail would never expire because the clock
stops with the bag.) The comparison needs every message delivered, so the node subscribes with
qos.input_reliability=reliable (the default best-effort sensor-data QoS may drop samples on a machine starved
of CPU) and history depths of 1000 (a reliable KEEP_LAST reader still overwrites samples its executor has not
taken yet), and play waits until every topic has its subscriber, plus one second for discovery to settle on both
sides, before it publishes.
"""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

import node_bag  # noqa: E402
from msg_adapters.markers import ADD, DELETE, DELETEALL, NAMESPACES, marker_ids  # noqa: E402
from msg_adapters.tracks import decode_tracks  # noqa: E402

from fusion_poly_ros.bags.replay import ReplaySettings, replay_bags  # noqa: E402
from fusion_poly_ros.core.config import default_config  # noqa: E402
from fusion_poly_ros.core.kalman import wrap_angle  # noqa: E402
from fusion_poly_ros.node import FusionPolyNode  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MAX_LATENCY = 60.0
TIMEOUT = 45.0


def collector(ctx: Context):
    """A node recording every ~/tracks and ~/markers message of the fusion_poly node."""
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import MarkerArray
    node = rclpy.create_node("e2e_collector", context=ctx)
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    node.tracks, node.markers = [], []
    node.create_subscription(PointCloud2, "/fusion_poly/tracks", node.tracks.append, qos)
    node.create_subscription(MarkerArray, "/fusion_poly/markers", node.markers.append, qos)
    return node


def replay_settings(node: FusionPolyNode) -> ReplaySettings:
    return ReplaySettings(pipeline=node.settings.pipeline(), keep_ticks=True)


def spin_until(executor, done, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)


def received(node: FusionPolyNode) -> int:
    return sum(meter.total for meter in node.meters.values())


def apply_markers(live: dict, array) -> None:
    """RViz semantics: DELETEALL clears, DELETE removes (ns, id), ADD sets it."""
    for m in array.markers:
        if m.action == DELETEALL:
            live.clear()
        elif m.action == DELETE:
            live.pop((m.ns, m.id), None)
        elif m.action == ADD:
            live[(m.ns, m.id)] = m


def test_play_into_node_matches_replay_without_ghost_markers(tmp_path, context):
    bag = node_bag.write_bag(tmp_path / "bag")
    n_messages = len(node_bag.messages())
    node = FusionPolyNode(context=context, parameter_overrides=[
        Parameter("cameras", value=list(node_bag.CAMERAS)), Parameter("buffer.max_latency", value=MAX_LATENCY),
        Parameter("qos.input_reliability", value="reliable"), Parameter("qos.input_depth", value=1000),
        Parameter("qos.pose_depth", value=1000)])
    sink = collector(context)
    executor = SingleThreadedExecutor(context=context)
    for n in (node, sink):
        executor.add_node(n)
    try:
        expected = replay_bags([bag], default_config(), settings=replay_settings(node)).bags[0].ticks
        spin_until(executor, lambda: node.tracks_pub.get_subscription_count() and
                   node.markers_pub.get_subscription_count(), TIMEOUT)
        play = subprocess.Popen([sys.executable, "-m", "fusion_poly_ros.cli", "play", str(bag),
                                 "--wait-for-subscribers", "20", "--delay", "1"], cwd=REPO, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            spin_until(executor, lambda: play.poll() is not None and received(node) >= n_messages, TIMEOUT)
        finally:
            if play.poll() is None:
                play.kill()
            _, err = play.communicate(timeout=10)
        assert play.returncode == 0, err
        assert received(node) == n_messages
        node.flush()
        spin_until(executor, lambda: len(sink.markers) >= len(expected) and len(sink.tracks) >= len(expected), 10.0)
    finally:
        executor.shutdown()
        sink.destroy_node()
        node.destroy_node()

    drops = {k: v for k, v in node.drop_counts().items() if v}
    assert drops == {"buffer.superseded": 6, "buffer.forced": 1}      # the flushed tail, as in replay
    assert len(expected) == 36 and len(sink.tracks) == len(expected)
    for (stamp, _, want), msg in zip(expected, sink.tracks):
        got = decode_tracks(msg)
        assert got.stamp == pytest.approx(stamp, abs=1e-9)
        assert got.frame_id == "map"
        assert got.tracks.id.tolist() == want.id.tolist()
        assert got.tracks.label.tolist() == want.label.tolist()
        assert got.tracks.update_kind.tolist() == want.update_kind.tolist()
        np.testing.assert_allclose(got.tracks.boxes[:, :6], want.boxes[:, :6], rtol=1e-6, atol=1e-4)
        np.testing.assert_allclose(wrap_angle(got.tracks.boxes[:, 6] - want.boxes[:, 6]), 0.0, atol=1e-5)
        np.testing.assert_allclose(got.tracks.score, want.score, rtol=1e-6, atol=1e-6)

    assert len(sink.markers) == len(sink.tracks)
    live: dict = {}
    deleted = 0
    for array, msg in zip(sink.markers, sink.tracks):
        apply_markers(live, array)
        deleted += sum(m.action == DELETE for m in array.markers)
        ids = set(marker_ids(decode_tracks(msg).tracks.id).tolist())
        for ns in NAMESPACES:
            assert {i for n, i in live if n == ns} == ids, f"ghost or missing {ns} markers at {msg.header.stamp}"
    ended = set(expected[0][2].id.tolist()) - set(expected[-1][2].id.tolist())
    assert ended and deleted == len(ended) * len(NAMESPACES)
