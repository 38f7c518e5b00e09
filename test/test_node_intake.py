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
from rclpy.experimental import EventsExecutor  # noqa: E402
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


EXECUTORS = {"single_threaded": lambda ctx: SingleThreadedExecutor(context=ctx),
             "events": lambda ctx: EventsExecutor(context=ctx)}     # the one fusion_poly_node spins


@pytest.mark.parametrize("executor_kind", sorted(EXECUTORS))
def test_waiting_messages_are_processed_in_arrival_order_not_subscription_order(context, monkeypatch,
                                                                                executor_kind):
    # the first callback's pump takes every other waiting message from DDS; the executor, told of 2N messages,
    # then finds their queues empty: each message must still be processed exactly once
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
    executor = EXECUTORS[executor_kind](context)
    executor.add_node(node)
    deadline = time.monotonic() + 30.0
    while len(seen) < 2 * N and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    for _ in range(10):                      # the executor's own events for the messages the pump took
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


@pytest.mark.parametrize("executor_kind", sorted(EXECUTORS))
def test_work_a_pump_left_at_its_time_budget_is_pumped_by_an_executor_task(context, executor_kind):
    node = make_node(context, poll_period=600.0)        # the poll timer stays out of it
    node.pump_budget = 0.0                              # every pump stops after one message
    done: list[int] = []

    def put(k: int) -> None:
        node.intake.put("lidar", 10, Queued(k, 0.0, 0.0, lambda now, wall: done.append(k) or []))

    for k in range(4):
        put(k)
    node._pump()
    assert done == [0] and not node._pump_pending       # no executor: the next callback or poll timer pumps
    executor = EXECUTORS[executor_kind](context)
    executor.add_node(node)
    node._pump()
    assert done == [0, 1] and node._pump_pending        # work left: a task will pump again
    node._pump()                                        # an input callback pumping meanwhile: still that one task
    assert done == [0, 1, 2] and node._pump_pending
    put(4)
    deadline = time.monotonic() + 20.0
    while (len(done) < 5 or node._pump_pending) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    assert done == [0, 1, 2, 3, 4] and len(node.intake) == 0 and not node._pump_pending
    executor.shutdown()
    node.destroy_node()
