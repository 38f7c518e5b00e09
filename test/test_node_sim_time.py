"""use_sim_time over DDS: the node's clock, so the arrival times and buffer.max_latency, follow /clock.

A LiDAR table arrives with the camera missing, so only max_latency (0.3 s) can emit its tick. Wall time passes
without /clock moving and nothing is published; the tick leaves once /clock is 0.3 s past its arrival.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from msg_adapters import encode_detections3d, get_msg_types  # noqa: E402
from msg_adapters.tracks import decode_tracks  # noqa: E402

from fusion_poly_ros.core.types import CLASS_INDEX, Detections3D  # noqa: E402
from fusion_poly_ros.node import FusionPolyNode  # noqa: E402

TYPES = get_msg_types("rclpy")
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def clock_msg(seconds: float):
    from rosgraph_msgs.msg import Clock
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = int(seconds), int(round((seconds % 1) * 1e9))
    return msg


def test_max_latency_follows_the_clock_topic_not_the_wall(context):
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import PointCloud2
    node = FusionPolyNode(context=context, parameter_overrides=[
        Parameter("use_sim_time", value=True), Parameter("cameras", value=["CAM_FRONT"]),
        Parameter("qos.input_reliability", value="reliable"), Parameter("buffer.max_latency", value=0.3)])
    peer = rclpy.create_node("sim_time_peer", context=context)
    clock_pub = peer.create_publisher(Clock, "/clock", RELIABLE)
    lidar_pub = peer.create_publisher(PointCloud2, "/lidar/detections", RELIABLE)
    tracks = []
    peer.create_subscription(PointCloud2, "/fusion_poly/tracks", tracks.append, RELIABLE)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(peer)

    def spin(seconds: float, until=lambda: False) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not until():
            executor.spin_once(timeout_sec=0.02)

    def set_clock(seconds: float) -> None:
        clock_pub.publish(clock_msg(seconds))
        spin(20.0, lambda: abs(node.get_clock().now().nanoseconds * 1e-9 - seconds) < 1e-6)
        assert node.get_clock().now().nanoseconds * 1e-9 == pytest.approx(seconds, abs=1e-6)

    try:
        spin(20.0, lambda: clock_pub.get_subscription_count() and lidar_pub.get_subscription_count()
             and node.tracks_pub.get_subscription_count())
        set_clock(100.0)
        dets = Detections3D(np.array([[5.0, 1.0, 0.9, 1.9, 4.5, 1.7, 0.1]]), np.zeros((1, 2)), np.array([0.9]),
                            np.array([CLASS_INDEX["car"]]))
        lidar_pub.publish(encode_detections3d(dets, 100.0, "map", TYPES))
        spin(20.0, lambda: sum(m.total for m in node.meters.values()) >= 1)
        spin(1.0)                                      # 1 s of wall time: on the wall clock it would be out
        assert tracks == []
        set_clock(100.2)
        spin(0.5)
        assert tracks == []                            # 0.2 s of sim time < max_latency
        set_clock(100.35)
        spin(20.0, lambda: len(tracks) == 1)
    finally:
        executor.shutdown()
        peer.destroy_node()
        node.destroy_node()
    assert len(tracks) == 1 and decode_tracks(tracks[0]).stamp == pytest.approx(100.0)
    drops = {k: v for k, v in node.drop_counts().items() if v}
    assert drops == {"buffer.forced": 1, "buffer.missing_camera.CAM_FRONT": 1}
