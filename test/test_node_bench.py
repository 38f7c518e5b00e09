"""Pieces of `fusion-poly bench --node` that decide what is measured (no DDS, no timing)."""
from __future__ import annotations

import argparse

import numpy as np
import pytest

pytest.importorskip("rclpy")

from msg_adapters import encode_tracks, get_msg_types  # noqa: E402
from msg_adapters import topics as node_topics  # noqa: E402

from fusion_poly_ros.bench import node as node_bench  # noqa: E402
from fusion_poly_ros.commands.bench import add_arguments  # noqa: E402
from fusion_poly_ros.core.types import Tracks  # noqa: E402
from fusion_poly_ros.bench.node import Outgoing, _stamp_and_width, keeps_up, latency_slope, releases  # noqa: E402
from fusion_poly_ros.sync import LIDAR  # noqa: E402

CAM = "CAM_FRONT"


def test_stamp_and_width_read_from_the_serialised_track_table():
    types = get_msg_types("rclpy")
    tracks = Tracks(np.arange(3), np.zeros(3, np.int64), np.full(3, 0.5), np.ones((3, 7)), np.zeros((3, 2)),
                    np.ones(3, np.int64), np.ones(3, np.int64), np.zeros(3, np.int8))
    for frame in ("map", "a_longer_world_frame"):
        raw = types.serialize(encode_tracks(tracks, 1234.5678, frame, types))
        stamp, width = _stamp_and_width(raw)
        assert stamp == pytest.approx(1234.5678, abs=1e-9) and width == 3


def _msg(at: float, source: str, stamp: float) -> Outgoing:
    topic = {LIDAR: node_topics.DETECTIONS_3D, "": node_topics.EGO_POSE}.get(source, "x/detections")
    return Outgoing(at, topic, b"", source, stamp)


def test_a_tick_is_released_by_the_message_completing_it_or_by_the_pose_it_waits_for():
    messages = [
        _msg(0.00, "", 100.00),          # 0 odometry
        _msg(0.00, LIDAR, 100.00),       # 1 LiDAR at 100.00
        _msg(0.02, CAM, 100.02),         # 2 camera 20 ms after it: closer than any later frame can be
        _msg(0.03, "", 100.03),          # 3 odometry now covers the camera stamp
        _msg(0.20, LIDAR, 100.20),       # 4 LiDAR at 100.20
        _msg(0.21, "", 100.21),          # 5
        _msg(0.26, CAM, 100.26),         # 6 outside 100.20's window: past it, completes 100.20
        _msg(0.27, "", 100.27),          # 7
    ]
    # the last camera frame forms an async tick, flushed at the end, which waits for the odometry at 100.27
    assert releases(messages, (CAM,), factor=1.0) == {100.00: 3, 100.20: 6, 100.26: 7}


def test_a_tick_forced_out_by_max_latency_counts_from_its_newest_member():
    messages = [_msg(0.0, "", 100.0), _msg(0.0, LIDAR, 100.0), _msg(0.5, CAM, 100.5), _msg(0.6, "", 100.6)]
    # the camera comes too late for 100.0, which max_latency (0.3 s) forces out at 0.3 s
    assert releases(messages, (CAM,), factor=1.0) == {100.0: 1, 100.5: 3}
    # at twice real time the camera frame arrives after 0.25 s, in time to complete 100.0 (it lies past its window)
    assert releases(messages, (CAM,), factor=2.0) == {100.0: 2, 100.5: 3}


def test_latency_slope_tells_a_backlog_from_jitter():
    t = np.arange(0.0, 6.0, 0.05)
    jitter = 0.02 + 0.01 * np.where(np.arange(len(t)) % 2, 1.0, -1.0)
    assert abs(latency_slope(list(t), list(jitter))) < 1e-3
    assert latency_slope(list(t), list(0.02 + 0.5 * t)) == pytest.approx(0.5)      # load 1.5: 0.5 s/s
    assert latency_slope([1.0, 1.0], [0.1, 0.2]) == float("inf")                     # too few ticks


def test_a_rate_is_sustained_without_lost_ticks_growth_or_backlog():
    assert keeps_up(True, 0.01, 40.0, lidar_hz=20.0)
    assert not keeps_up(False, 0.01, 40.0, lidar_hz=20.0)            # ticks lost
    assert not keeps_up(True, 0.2, 40.0, lidar_hz=20.0)              # latency grows
    assert not keeps_up(True, -0.07, 197.0, lidar_hz=30.0)           # a standing backlog of ~6 ticks
    assert keeps_up(True, 0.0, 120.0, lidar_hz=5.0)                  # slow input: waits of max_latency are fine


def test_options_are_prefixed_and_validated():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--node", "--node-rates", "1,x"])
    assert args.node and args.node_seconds == 6.0
    from fusion_poly_ros.errors import UserError
    with pytest.raises(UserError, match="--node-rates"):
        node_bench.run(args)
