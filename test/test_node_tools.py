"""The DDS tools: echo (YAML, table rows, CSV), topics, and play (bag QoS, /clock, every message delivered)."""
from __future__ import annotations

import csv
import io
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

import node_bag  # noqa: E402
from msg_adapters import encode_odometry, encode_tracks, get_msg_types  # noqa: E402

from fusion_poly_ros.bags import layout  # noqa: E402
from fusion_poly_ros.core.types import CLASS_INDEX, Tracks, UpdateKind  # noqa: E402
from fusion_poly_ros.tools.echo import cloud_table, format_table, table_rows, to_plain  # noqa: E402
from fusion_poly_ros.tools.play import TopicQos, bag_qos  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TYPES = get_msg_types("rclpy")
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def two_tracks() -> Tracks:
    return Tracks(id=np.array([3, 17]), label=np.array([CLASS_INDEX["car"], CLASS_INDEX["pedestrian"]]),
                  score=np.array([0.9, 0.25]), boxes=np.array([[1.0, 2.0, 0.5, 1.9, 4.5, 1.7, 0.0],
                                                               [-4.0, 8.25, 0.9, 0.7, 0.7, 1.8, 1.0]]),
                  velocity=np.array([[2.0, 0.0], [0.0, -1.0]]), age=np.array([5, 1]), hits=np.array([4, 1]),
                  update_kind=np.array([UpdateKind.MIX, UpdateKind.BIRTH], dtype=np.int8))


def test_track_table_prints_as_rows_with_class_names():
    from msg_adapters.classes import get_class_map
    names, rows = table_rows(cloud_table(encode_tracks(two_tracks(), 12.5, "map", TYPES)), get_class_map())
    assert names[:5] == ["id", "class_id", "class", "score", "x"]
    assert [r[:5] for r in rows] == [["3", "2", "car", "0.900", "1.000"], ["17", "4", "pedestrian", "0.250", "-4.000"]]
    text = format_table(names, rows, max_rows=1).splitlines()
    assert text[0].split()[:3] == ["id", "class_id", "class"] and text[1].split()[:3] == ["3", "2", "car"]
    assert text[-1] == "... (1 more rows)"


def test_messages_become_plain_yaml_data_with_long_arrays_cut():
    odom = encode_odometry(3.25, np.eye(4), "map", "base_link", TYPES)
    plain = to_plain(odom)
    assert plain["header"] == {"stamp": {"sec": 3, "nanosec": 250000000}, "frame_id": "map"}
    assert plain["pose"]["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    assert len(plain["pose"]["covariance"]) == 36
    cloud = encode_tracks(two_tracks(), 1.0, "map", TYPES)
    cut = to_plain(cloud)["data"]
    assert len(cut) == 129 and cut[-1] == "..." and len(to_plain(cloud, full_length=True)["data"]) == len(cloud.data)


def test_bag_qos_follows_the_recorded_profiles(tmp_path):
    from rosbags.highlevel import AnyReader
    bag = node_bag.write_bag(tmp_path / "bag")
    with AnyReader([bag]) as reader:
        qos = {c.topic: bag_qos(c) for c in reader.connections}
    assert qos[layout.camera_topic("CAM_FRONT", "extrinsics")] == TopicQos(reliable=True, transient_local=True)
    assert qos[layout.LIDAR_TOPIC] == TopicQos(reliable=True, transient_local=False)
    assert qos[layout.ODOMETRY_TOPIC].depth == 100


# ----------------------------------------------------------------------------- over DDS
@pytest.fixture
def node():
    ctx = Context()
    rclpy.init(context=ctx)
    n = rclpy.create_node("tools_peer", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(n)
    n.executor_ = executor
    yield n
    executor.shutdown()
    n.destroy_node()
    rclpy.try_shutdown(context=ctx)


def cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "fusion_poly_ros.cli", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def spin_while(node, proc: subprocess.Popen, timeout: float = 60.0) -> tuple[str, str]:
    """Spin `node` (its timers publish) until the subprocess exits; its stdout and stderr."""
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        node.executor_.spin_once(timeout_sec=0.02)
    if proc.poll() is None:
        proc.kill()
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    return out, err


def test_echo_and_topics_against_live_publishers(node):
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import PointCloud2
    tracks_pub = node.create_publisher(PointCloud2, "/tools/tracks", RELIABLE)
    odom_pub = node.create_publisher(Odometry, "/tools/odom", RELIABLE)
    node.create_timer(0.05, lambda: (tracks_pub.publish(encode_tracks(two_tracks(), 12.5, "map", TYPES)),
                                     odom_pub.publish(encode_odometry(3.25, np.eye(4), "map", "base_link", TYPES))))

    out, _ = spin_while(node, cli("topics"))             # waits until discovery settles
    assert "/tools/tracks [sensor_msgs/msg/PointCloud2]" in out.splitlines()
    assert "/tools/odom [nav_msgs/msg/Odometry]" in out.splitlines()

    out, _ = spin_while(node, cli("echo", "/tools/odom", "--once", "--timeout", "30"))
    doc = yaml.safe_load(out.split("---")[0])
    assert doc["header"]["frame_id"] == "map" and doc["child_frame_id"] == "base_link"
    assert doc["pose"]["pose"]["position"] == {"x": 0.0, "y": 0.0, "z": 0.0}

    out, _ = spin_while(node, cli("echo", "/tools/tracks", "--once", "--timeout", "30"))
    head, table = out.split("---")[0].split("rows: 2\n")
    assert yaml.safe_load(head)["header"] == {"stamp": {"sec": 12, "nanosec": 500000000}, "frame_id": "map"}
    lines = table.strip().splitlines()
    assert lines[0].split()[:4] == ["id", "class_id", "class", "score"]
    assert [ln.split()[2] for ln in lines[1:]] == ["car", "pedestrian"]

    out, _ = spin_while(node, cli("echo", "/tools/tracks", "--once", "--csv", "--timeout", "30"))
    rows = list(csv.DictReader(io.StringIO(out)))
    assert [(r["stamp"], r["id"], r["class"], r["update_kind"]) for r in rows] == [
        ("12.500000000", "3", "car", "1"), ("12.500000000", "17", "pedestrian", "0")]


def test_echo_of_a_missing_topic_fails_with_a_message():
    proc = cli("echo", "/tools/nobody", "--timeout", "1")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "topic /tools/nobody not found" in err


def test_play_delivers_every_message_with_bag_qos_and_clock(node, tmp_path):
    from geometry_msgs.msg import TransformStamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    bag = node_bag.write_bag(tmp_path / "bag")
    odometry = [m for m in node_bag.messages() if m.topic == layout.ODOMETRY_TOPIC]
    latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    got = {"odom": [], "ext": [], "clock": []}
    node.create_subscription(Odometry, layout.ODOMETRY_TOPIC, got["odom"].append, RELIABLE)
    node.create_subscription(TransformStamped, layout.camera_topic("CAM_FRONT", "extrinsics"), got["ext"].append,
                             latched)
    node.create_subscription(Clock, "/clock", got["clock"].append,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
    topics = [layout.ODOMETRY_TOPIC, layout.camera_topic("CAM_FRONT", "extrinsics")]
    spin_while(node, cli("play", str(bag), "--rate", "3", "--clock", "50", "--topics", *topics,
                         "--wait-for-subscribers", "20", "--delay", "0.5"))
    deadline = time.monotonic() + 10
    while len(got["odom"]) < len(odometry) and time.monotonic() < deadline:
        node.executor_.spin_once(timeout_sec=0.05)

    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in got["odom"]]
    assert stamps == pytest.approx([m.log_time * 1e-9 for m in odometry], abs=1e-9)
    assert [m.child_frame_id for m in got["ext"]] == ["CAM_FRONT"]       # transient local matched
    clock = np.array([c.clock.sec + 1e-9 * c.clock.nanosec for c in got["clock"]])
    assert len(clock) > 20 and np.all(np.diff(clock) >= 0)
    assert clock[0] >= node_bag.T0 - 0.2 - 1e-9 and clock[-1] <= stamps[-1] + 1e-9


class FakeGraph:
    """A node whose topic list changes at given (fake) times; `sleep` advances the fake clock."""

    def __init__(self, changes: list[tuple[float, list[str]]]) -> None:
        self.now, self.changes, self.polls = 0.0, changes, 0

    def clock(self) -> float:
        return self.now

    def sleep(self, dt: float) -> None:
        self.now += dt

    def get_topic_names_and_types(self):
        self.polls += 1
        names = [names for at, names in self.changes if at <= self.now + 1e-9][-1]
        return [(n, ["std_msgs/msg/String"]) for n in names]


def test_discovery_returns_once_the_topic_list_settled():
    from fusion_poly_ros.tools.common import discover
    graph = FakeGraph([(0.0, ["/rosout"]), (0.4, ["/rosout", "/a"]), (1.3, ["/rosout", "/a", "/fusion_poly/tracks"])])
    topics = discover(graph, wait=10.0, settle=1.0, poll=0.05, clock=graph.clock, sleep=graph.sleep)
    assert sorted(topics) == ["/a", "/fusion_poly/tracks", "/rosout"]
    assert graph.now == pytest.approx(2.3, abs=0.051)          # 1 s after the last change, not 10 s


def test_discovery_gives_up_after_wait_when_the_list_keeps_changing():
    from fusion_poly_ros.tools.common import discover
    graph = FakeGraph([(0.3 * k, [f"/t{i}" for i in range(k + 1)]) for k in range(100)])
    topics = discover(graph, wait=2.0, settle=1.0, poll=0.05, clock=graph.clock, sleep=graph.sleep)
    assert graph.now == pytest.approx(2.0, abs=0.051) and len(topics) == 7
    graph = FakeGraph([(0.0, ["/rosout"])])
    discover(graph, wait=2.0, settle=0.0, poll=0.05, clock=graph.clock, sleep=graph.sleep)
    assert graph.now == pytest.approx(2.0, abs=0.051)         # settle 0: the fixed wait
    graph = FakeGraph([(0.0, ["/rosout"]), (1.5, ["/rosout", "/late"])])
    topics = discover(graph, wait=5.0, settle=1.0, poll=0.05, clock=graph.clock, sleep=graph.sleep)
    assert "/late" in topics and graph.now == pytest.approx(2.5, abs=0.051)   # own topics alone never settle
