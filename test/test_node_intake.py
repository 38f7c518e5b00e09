"""The node's intake: messages waiting in DDS reach the pipeline in the order they arrived, whichever
subscription the executor would serve first, and a source queued beyond its depth loses its oldest message,
counted (fusion_poly_ros/intake.py, FusionPolyNode._pump).

Before the intake, the executor's order decided: it always serves the first ready subscription in creation
order (LiDAR, then odometry, then the cameras), so under load the LiDAR ticks ran ahead of odometry that had
arrived before them, waited out max_latency and were dropped as tick.no_pose while the odometry piled up in DDS
(the reliability suite lost 164 odometry samples there).
"""
from __future__ import annotations

import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.duration import Duration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from msg_adapters import encode_detections3d, encode_odometry, get_msg_types  # noqa: E402

from fusion_poly_ros.core.types import CLASS_INDEX, Detections3D  # noqa: E402
from fusion_poly_ros.intake import IntakeQueue, Queued  # noqa: E402
from fusion_poly_ros.node import FusionPolyNode  # noqa: E402

TYPES = get_msg_types("rclpy")
N = 20
STAMPS = [10.0 + 0.05 * k for k in range(N)]
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def item(key: int, name: str) -> Queued:
    return Queued(key, 0.0, 0.0, lambda now, wall: name)


def test_the_queue_pops_in_arrival_order_across_sources_and_pushes_out_a_sources_oldest():
    q = IntakeQueue()
    assert q.put("lidar", 2, item(30, "l30")) is None
    assert q.put("odometry", 2, item(10, "o10")) is None
    assert q.put("odometry", 2, item(20, "o20")) is None
    pushed_out = q.put("odometry", 2, item(40, "o40"))          # the third odometry: o10 goes
    assert pushed_out.work(0, 0) == "o10" and len(q) == 3
    assert [q.pop().work(0, 0) for _ in range(3)] == ["o20", "l30", "o40"]
    assert q.pop() is None


def pose(stamp: float) -> np.ndarray:
    m = np.eye(4)
    m[0, 3] = 2.0 * (stamp - 10.0)
    return m


def make_node(context, **params) -> FusionPolyNode:
    overrides = [Parameter("cameras", value=["CAM_FRONT"]), Parameter("qos.input_reliability", value="reliable"),
                 Parameter("qos.input_depth", value=100), Parameter("qos.pose_depth", value=100),
                 Parameter("buffer.max_latency", value=60.0)]
    return FusionPolyNode(context=context, parameter_overrides=overrides + [
        Parameter(k, value=v) for k, v in params.items()])


def test_waiting_messages_are_processed_in_arrival_order_not_subscription_order(context, monkeypatch):
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import PointCloud2
    node = make_node(context)
    seen: list[tuple[str, float]] = []
    lidar, odometry = node.pipeline.lidar, node.pipeline.odometry
    monkeypatch.setattr(node.pipeline, "lidar",
                        lambda d, *args: (seen.append(("lidar", d.stamp)), lidar(d, *args))[1])
    monkeypatch.setattr(node.pipeline, "odometry",
                        lambda p, *args: (seen.append(("odometry", p.stamp)), odometry(p, *args))[1])
    peer = rclpy.create_node("intake_peer", context=context)
    odom_pub = peer.create_publisher(Odometry, "/ego/odometry", RELIABLE)
    lidar_pub = peer.create_publisher(PointCloud2, "/lidar/detections", RELIABLE)
    deadline = time.monotonic() + 20.0
    while not (odom_pub.get_subscription_count() and lidar_pub.get_subscription_count()):
        assert time.monotonic() < deadline, "the node's subscriptions were not discovered"
        time.sleep(0.05)
    car = Detections3D([[5.0, 1.0, 0.9, 1.9, 4.5, 1.7, 0.1]], None, [0.9], [CLASS_INDEX["car"]])
    # while the node is not spinning: first every pose, then every LiDAR table, each block delivered (acked) into
    # the node's DDS queues before the next, so the poses arrived first
    for stamp in STAMPS:
        odom_pub.publish(encode_odometry(stamp, pose(stamp), "map", "base_link", TYPES))
    assert odom_pub.wait_for_all_acked(Duration(seconds=20.0))
    for stamp in STAMPS:
        lidar_pub.publish(encode_detections3d(car, stamp, "base_link", TYPES))
    assert lidar_pub.wait_for_all_acked(Duration(seconds=20.0))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + 30.0
    while len(seen) < 2 * N and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    assert seen == [("odometry", s) for s in STAMPS] + [("lidar", s) for s in STAMPS]
    node.flush()
    drops = node.drop_counts()
    assert node.pipeline.events["sync_ticks"] == N and drops.get("tick.no_pose", 0) == 0
    executor.shutdown()
    peer.destroy_node()
    node.destroy_node()


def test_a_source_queued_beyond_its_depth_loses_its_oldest_message_counted(context):
    node = make_node(context, **{"qos.pose_depth": 3})
    intake = next(take for sub, take, _ in node._takers if sub.topic_name == "/ego/odometry")
    for stamp in STAMPS[:5]:                 # taken from DDS and queued, as the pump does, not yet processed
        intake(encode_odometry(stamp, pose(stamp), "map", "base_link", TYPES), {})
    assert node.drop_counts()["odometry.queue_overflow"] == 2 and len(node.intake) == 3
    node.process_queued()
    assert node.pipeline.poses._stamps == STAMPS[2:5] and len(node.intake) == 0
    node.destroy_node()
