"""The node survives bad input of every kind, counts each one under its reason, and reports it on /diagnostics.

Messages are published over real DDS (reliable, so none is lost) one phase at a time; after each phase the test
waits until the node has received every message and then flushes the buffer, so the ticks are exactly known.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from msg_adapters import (encode_camera_info, encode_detections2d, encode_extrinsics, encode_odometry,  # noqa: E402
                          get_msg_types)
from msg_adapters.detections import DET3D_COLUMNS  # noqa: E402
from msg_adapters.markers import DELETEALL  # noqa: E402
from msg_adapters.pointcloud import FLOAT32, encode_table  # noqa: E402
from msg_adapters.tracks import decode_tracks  # noqa: E402

from fusion_poly_ros.bench.scenes import load_rig  # noqa: E402
from fusion_poly_ros.core.types import CLASS_INDEX, Detections2D  # noqa: E402
from fusion_poly_ros.node import FusionPolyNode  # noqa: E402

TYPES = get_msg_types("rclpy")
CAMERAS = ("CAM_FRONT", "CAM_BACK")
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
CAR = CLASS_INDEX["car"]
GOOD_BOX = [5.0, 1.0, 0.9, 1.9, 4.5, 1.7, 0.1]


def table3d(rows: list[list[float]], stamp: float, frame: str = "map"):
    """3D detection table from rows [x y z w l h yaw vx vy score class_id], class ids written as given."""
    a = np.asarray(rows, dtype=np.float64).reshape(-1, 11)
    values = {c.name: a[:, k] for k, c in enumerate(DET3D_COLUMNS)}
    values["class_id"] = a[:, 10].astype(np.int64)
    return encode_table(TYPES, DET3D_COLUMNS, values, stamp, frame)


def good3d(stamp: float, frame: str = "map"):
    return table3d([GOOD_BOX + [0.0, 0.0, 0.9, CAR]], stamp, frame)


def table2d(boxes, stamp: float, frame: str):
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return encode_detections2d(Detections2D(b, np.full(len(b), 0.8), np.full(len(b), CAR)), stamp, frame, TYPES)


def pose_at(t: float) -> np.ndarray:
    m = np.eye(4)
    m[0, 3] = 2.0 * t
    return m


class Rig:
    """The node under test, a publisher node and a listener for ~/tracks, ~/markers and /diagnostics."""

    def __init__(self, ctx: Context, overrides: tuple = ()) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import TransformStamped
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import CameraInfo, PointCloud2
        from visualization_msgs.msg import MarkerArray
        self.node = FusionPolyNode(context=ctx, parameter_overrides=[
            Parameter("cameras", value=list(CAMERAS)), Parameter("qos.input_reliability", value="reliable"),
            Parameter("buffer.max_latency", value=60.0), Parameter("diagnostics_period", value=0.2), *overrides])
        self.peer = rclpy.create_node("robustness_peer", context=ctx)
        p = self.peer
        self.pub = {"lidar": p.create_publisher(PointCloud2, "/lidar/detections", RELIABLE),
                    "odom": p.create_publisher(Odometry, "/ego/odometry", RELIABLE)}
        for cam in CAMERAS:
            self.pub[cam] = p.create_publisher(PointCloud2, f"/{cam}/detections", RELIABLE)
            self.pub[f"{cam}/info"] = p.create_publisher(CameraInfo, f"/{cam}/camera_info", LATCHED)
            self.pub[f"{cam}/ext"] = p.create_publisher(TransformStamped, f"/{cam}/extrinsics", LATCHED)
        self.tracks, self.markers, self.diagnostics = [], [], []
        p.create_subscription(PointCloud2, "/fusion_poly/tracks", self.tracks.append, RELIABLE)
        p.create_subscription(MarkerArray, "/fusion_poly/markers", self.markers.append, RELIABLE)
        p.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, RELIABLE)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(p)
        self.sent = 0
        self.spin_until(lambda: all(pub.get_subscription_count() for pub in self.pub.values())
                        and self.node.tracks_pub.get_subscription_count()
                        and self.node.markers_pub.get_subscription_count())

    def spin_until(self, done, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, "timed out"
            self.executor.spin_once(timeout_sec=0.05)

    def send(self, *items) -> None:
        """Publish (key, msg) pairs, wait until the node received all of them, then flush its buffer."""
        for key, msg in items:
            self.pub[key].publish(msg)
            self.sent += 1
        self.spin_until(lambda: sum(m.total for m in self.node.meters.values()) >= self.sent)
        self.node.flush()

    def close(self) -> None:
        self.executor.shutdown()
        self.peer.destroy_node()
        self.node.destroy_node()


def diagnostics_values(array) -> dict[str, dict[str, str]]:
    return {s.name: {kv.key: kv.value for kv in s.values} for s in array.status}


def test_bad_inputs_are_counted_by_reason_and_the_node_keeps_tracking(context):
    rig = Rig(context)
    try:
        _run_phases(rig)
    finally:
        rig.close()


def _run_phases(rig: Rig) -> None:
    cams = {c.name: c for c in load_rig()}
    back = cams["CAM_BACK"]
    # calibration: CAM_BACK fine; CAM_FRONT with an uncalibrated K and extrinsics relative to a wrong frame
    rig.send(("CAM_BACK/info", encode_camera_info(back.K, 1600, 900, "CAM_BACK", 0.0, TYPES)),
             ("CAM_BACK/ext", encode_extrinsics(back.cam_to_ego, "base_link", "CAM_BACK", 0.0, TYPES)),
             ("CAM_FRONT/info", encode_camera_info(np.zeros((3, 3)), 1600, 900, "CAM_FRONT", 0.0, TYPES)),
             ("CAM_FRONT/ext", encode_extrinsics(np.eye(4), "odom", "CAM_FRONT", 0.0, TYPES)))
    bad_pose = pose_at(10.52)
    bad_pose[1, 3] = math.nan
    rig.send(*[("odom", encode_odometry(t, pose_at(t), "map", "base_link", TYPES))
               for t in np.round(np.arange(10.0, 12.01, 0.05), 2)],
             ("odom", encode_odometry(10.52, bad_pose, "map", "base_link", TYPES)),
             ("odom", encode_odometry(10.53, pose_at(10.53), "odom", "base_link", TYPES)))
    # structurally broken tables
    wrong_type, truncated, missing = good3d(10.1), good3d(10.2), good3d(10.3)
    wrong_type.fields[-1].datatype = FLOAT32
    truncated.data = bytes(truncated.data)[:-3]
    missing.fields = [f for f in missing.fields if f.name != "yaw"]
    cut2d = table2d([[10, 10, 50, 50]], 10.3, "CAM_FRONT")
    cut2d.row_step += 4
    rig.send(("lidar", wrong_type), ("lidar", truncated), ("lidar", missing), ("CAM_FRONT", cut2d))
    # one sync tick with bad rows, a camera without CameraInfo and one with an unknown frame (complete as soon as
    # both cameras delivered at its stamp: the only tick that is not forced out by flush())
    rig.send(("lidar", table3d([[math.nan] + GOOD_BOX[1:] + [0, 0, 0.9, CAR],
                                [5, 1, 0.9, -1.9, 4.5, 1.7, 0.1, 0, 0, 0.9, CAR],
                                GOOD_BOX + [0, 0, 0.9, 42],
                                GOOD_BOX + [0, 0, 0.9, CAR]], 10.5)),
             ("CAM_FRONT", table2d([[math.nan, 1, 20, 20], [30, 30, 30, 60], [100, 100, 200, 200]], 10.5, "CAM_FRONT")),
             ("CAM_BACK", table2d([[100, 100, 200, 200]], 10.5, "CAM_UNKNOWN")))
    rig.spin_until(lambda: len(rig.tracks) == 1)
    # 3D detections in a frame nobody knows, and in the ego frame beyond the last ego pose
    rig.send(("lidar", good3d(11.0, "radar")))
    rig.send(("lidar", good3d(13.0, "base_link")))
    # a repeated stamp, a stamp older than the last tick
    rig.send(("lidar", good3d(13.0)), ("lidar", good3d(12.9)))
    assert rig.node.pipeline.events["sync_ticks"] == 1
    # stamps of 0, negative or far in the future are dropped and counted, not taken for a looped bag
    rig.send(("lidar", good3d(0.0)), ("lidar", good3d(-3.0)), ("lidar", good3d(2.0 ** 31 - 1)))
    # a jump back in time (a looped bag) resets the tracker; the node still tracks
    rig.send(("lidar", good3d(10.0)))
    rig.spin_until(lambda: len(rig.tracks) == 2 and len(rig.markers) == 2)

    expected = {
        "camera_info.CAM_FRONT.invalid": 1, "extrinsics.CAM_FRONT.wrong_parent": 1,
        "odometry.invalid": 1, "odometry.wrong_frame": 1,
        "lidar.decode_error": 3, "camera.CAM_FRONT.decode_error": 1,
        "lidar.rows.non_finite": 1, "lidar.rows.non_positive_size": 1, "lidar.rows.unknown_class": 1,
        "camera.CAM_FRONT.rows.non_finite": 1, "camera.CAM_FRONT.rows.empty_box": 1,
        "tick.no_camera_info.CAM_FRONT": 1, "tick.camera_frame_mismatch.CAM_BACK": 1,
        "tick.unknown_frame": 1, "tick.no_pose": 1,
        "buffer.duplicate": 1, "buffer.late": 1, "buffer.late_by_source.lidar": 1, "buffer.implausible_stamp": 3,
        "buffer.forced": 3, "buffer.missing_camera.CAM_FRONT": 3, "buffer.missing_camera.CAM_BACK": 3,
    }
    assert {k: v for k, v in rig.node.drop_counts().items() if v} == expected

    first, after_reset = decode_tracks(rig.tracks[0]), decode_tracks(rig.tracks[1])
    assert first.tracks.id.tolist() == [0] and after_reset.tracks.id.tolist() == [1]   # ids are never reused
    np.testing.assert_allclose(first.tracks.boxes[0, :6], GOOD_BOX[:6], atol=1e-5)
    assert rig.markers[0].markers[0].action != DELETEALL and rig.markers[1].markers[0].action == DELETEALL

    wanted = len(rig.diagnostics) + 1
    rig.spin_until(lambda: len(rig.diagnostics) > wanted)
    status = diagnostics_values(rig.diagnostics[-1])
    drops = status["fusion_poly: drops"]
    assert {k: int(v) for k, v in drops.items() if int(v)} == expected
    ticks = status["fusion_poly: ticks"]
    assert ticks["sync_ticks"] == "2" and ticks["tracker_resets"] == "1" and ticks["tracks"] == "1"
    assert float(ticks["latency_p99_ms"]) >= float(ticks["latency_p50_ms"]) > 0
    inputs = status["fusion_poly: inputs"]
    assert inputs["/lidar/detections received"] == "12" and inputs["/ego/odometry received"] == "43"


@pytest.fixture(scope="module")
def lone_node():
    ctx = Context()
    rclpy.init(context=ctx)
    node = FusionPolyNode(context=ctx, parameter_overrides=[Parameter("cameras", value=["CAM_FRONT"])])
    yield node
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def _callback(node: FusionPolyNode, topic: str):
    return next(s.callback for s in node.subscriptions if s.topic_name == topic)


FIELD_NAMES = [c.name for c in DET3D_COLUMNS] + ["x1", "extra"]


@st.composite
def clouds(draw):
    """PointCloud2 messages with arbitrary fields, sizes and bytes (mostly malformed), sometimes NaN rows."""
    row = st.tuples(st.lists(st.floats(width=32), min_size=10, max_size=10), st.integers(-3, 9))
    msg = table3d([values + [label] for values, label in draw(st.lists(row, max_size=4))],
                  draw(st.floats(0, 1e6, allow_nan=False)))
    if draw(st.booleans()):
        names = draw(st.lists(st.sampled_from(FIELD_NAMES), max_size=12))
        msg.fields = [TYPES.new("sensor_msgs/msg/PointField", name=n, offset=draw(st.integers(0, 64)),
                                datatype=draw(st.integers(0, 9)), count=draw(st.integers(0, 2))) for n in names]
    if draw(st.booleans()):
        msg.point_step = draw(st.integers(0, 64))
        msg.width = draw(st.integers(0, 8))
        msg.row_step = draw(st.integers(0, 512))
    if draw(st.booleans()):
        msg.data = draw(st.binary(max_size=200))
    msg.is_bigendian = draw(st.booleans())
    return msg


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cloud=clouds(), camera=st.booleans())
def test_fuzzed_tables_never_escape_the_counters(lone_node, cloud, camera):
    node = lone_node
    topic = "/CAM_FRONT/detections" if camera else "/lidar/detections"
    key = "camera.CAM_FRONT.decode_error" if camera else "lidar.decode_error"
    before_errors, before = node.pipeline.drops[key], dict(node.pipeline.buffer.stats)
    _callback(node, topic)(cloud)
    after = node.pipeline.buffer.stats
    handled = (node.pipeline.drops[key] - before_errors) + sum(after[k] - before[k] for k in
                                                              ("accepted", "duplicate", "late", "bad_stamp",
                                                               "implausible_stamp"))
    assert handled == 1
    assert not any(k.startswith("internal_error") or k == "tracker_error" for k in node.pipeline.drops)
