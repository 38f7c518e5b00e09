"""The reliability suite behind `fusion-poly reliability`: the node under what a vehicle and a careless user send.

One `fusion_poly_node` subprocess (reliable input QoS, so every message sent is delivered and must be accounted
for) is fed, in this order:
  warm-up        nuScenes density (bench.scenes "nuscenes"), 20 Hz LiDAR + 6 cameras at 12 Hz, 3 s;
  camera stops   the same stream for 3 s more without one camera;
  oversized      3D tables of 10 000 and 200 000 rows, a 10 000-row camera table;
  malformed      PointCloud2, Odometry, CameraInfo and extrinsics variants that cannot be decoded or are invalid;
  stamp storm    LiDAR and camera messages stamped 0, negative, int32-max, NaN-free garbage and repeats;
  3x density     bench.scenes "dense" (~3x the detections) for `load_seconds` at half the nuScenes rates;
  player killed  `fusion-poly play` of the repository's sample bag, killed (SIGKILL) mid-bag, then played again
                 with --wait-for-subscribers (which returns at once when the node subscribes to every topic);
  SIGINT         while the node works on a 10 000-row table: it must exit, promptly and with status 0.
Checked: the node never dies; every message sent arrived (the node's per-topic receive counters, read once the
node is idle before the player phase, and for the bag played to the end the counters' growth against the bag's
message counts) and each one ended up consumed or under a drop counter (detection messages: accepted by the
timestamp buffer or dropped before it; odometry: added to the pose buffer or dropped); /diagnostics keeps coming
(the largest gap between their header stamps is reported, also around the oversized tables); resident memory
from after the oversized tables to the end.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from msg_adapters import (encode_camera_info, encode_detections2d, encode_detections3d, encode_extrinsics,
                          encode_odometry, get_msg_types)
from msg_adapters import topics as node_topics

from fusion_poly_ros.bench.node import EGO, T0, WORLD, Bench, Outgoing, _diagnostic_values, build_stream
from fusion_poly_ros.bench.scenes import SCENARIOS, Scene
from fusion_poly_ros.core.types import Detections2D, Detections3D
from fusion_poly_ros.tools.common import ros_session

REPO_BAG = Path(__file__).resolve().parent.parent / "bags" / "scene-0003"
NODE_NAME = "fusion_poly"
DIAG_PERIOD = 0.5
QUEUE_DEPTH = 2000              # history of the input topics on both sides


@dataclass
class SuiteReport:
    """What was tried and how the node came through it."""

    cases: list[str] = field(default_factory=list)
    sent: dict[str, int] = field(default_factory=dict)          # topic -> messages sent
    received: dict[str, int] = field(default_factory=dict)      # topic -> messages the node counted in
    bag_sent: dict[str, int] = field(default_factory=dict)      # topic -> messages of the bag played to the end
    bag_received: dict[str, int] = field(default_factory=dict)  # topic -> the node's counters' growth meanwhile
    unaccounted: dict[str, int] = field(default_factory=dict)   # received, but neither consumed nor a drop counter
    drops: dict[str, int] = field(default_factory=dict)         # the node's drop counters at the end
    ticks: dict[str, str] = field(default_factory=dict)         # the node's tick status at the end
    rss_mb: list[tuple[str, float]] = field(default_factory=list)
    diag_gap_s: float = math.nan                                # largest gap between /diagnostics stamps
    diag_gap_oversized_s: float = math.nan
    p99_dense_ms: float = math.nan
    play_wait_s: float = math.nan                               # play --wait-for-subscribers start-up
    sigint_exit_s: float = math.nan
    exit_code: int | None = None
    crashed: bool = False
    stderr_tail: str = ""

    @property
    def missing(self) -> dict[str, int]:
        """Per topic: messages sent (by the suite, or by the bag played to the end) that the node never counted
        in."""
        out: dict[str, int] = {}
        for sent, received, prefix in ((self.sent, self.received, ""), (self.bag_sent, self.bag_received, "bag ")):
            out.update({prefix + t: n - received.get(t, 0) for t, n in sorted(sent.items()) if n > received.get(t, 0)})
        return out

    @property
    def uncounted(self) -> int:
        """Messages sent that the node never counted in, plus received ones it neither consumed nor dropped
        under a counter."""
        return sum(self.missing.values()) + sum(abs(v) for v in self.unaccounted.values())

    @property
    def rss_growth_mb(self) -> float:
        base = dict(self.rss_mb).get("after oversized", math.nan)
        return max(v for _, v in self.rss_mb) - base if self.rss_mb else math.nan


class Suite:
    """Publishers around one node subprocess, with bookkeeping of what was sent."""

    def __init__(self, node: Any, proc: subprocess.Popen, report: SuiteReport) -> None:
        self.proc, self.report = proc, report
        self.types = get_msg_types("rclpy")
        self.stream = build_stream(6.0)
        self.cameras = self.stream.cameras
        self.scene = Scene(SCENARIOS["nuscenes"], seed=0)
        self.bench = Bench(node, self.stream, markers=False)
        self._deepen_publishers(node)
        self.diag_times: list[float] = []         # header stamps: when the node published (this process may lag)
        self.bench.node.create_subscription(
            _diag_type(), "/diagnostics",
            lambda msg: self.diag_times.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec), 1000)
        self.stamp = T0 + 6.2                 # next stamp for the hand-made phases

    def _deepen_publishers(self, node: Any) -> None:
        """Stream publishers with a history deep enough that DDS never overwrites a sample the node has not
        taken yet (the node's input depth matches): what is sent is delivered, however slow the node is."""
        from nav_msgs.msg import Odometry
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2
        deep = QoSProfile(depth=QUEUE_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        for topic, pub in list(self.bench.pubs.items()):
            if topic.endswith(("camera_info", "extrinsics")):
                continue
            node.destroy_publisher(pub)
            msg_type = Odometry if topic == node_topics.EGO_POSE else PointCloud2
            self.bench.pubs[topic] = node.create_publisher(msg_type, topic, deep)

    # ------------------------------------------------------------------ sending
    def send(self, messages: list[Outgoing], factor: float = 1.0, count: bool = True) -> None:
        self.bench.publish(messages, factor)
        if count:
            for m in messages:
                topic = "/" + m.topic.lstrip("/")
                self.report.sent[topic] = self.report.sent.get(topic, 0) + 1

    def send_now(self, topic: str, msg: Any, count: bool = True) -> None:
        self.send([Outgoing(0.0, topic, self.types.serialize(msg))], count=count)

    def pose(self, stamp: float, count: bool = True) -> None:
        self.send_now(node_topics.EGO_POSE, encode_odometry(stamp, self.scene.ego_to_world(stamp - T0), WORLD, EGO,
                                                             self.types), count)

    def next_stamp(self, step: float = 0.05) -> float:
        self.stamp += step
        return self.stamp

    def settle(self, seconds: float = 1.0) -> None:
        self.bench.spin_for(seconds)
        self.check_alive()

    def check_alive(self) -> None:
        if self.proc.poll() is not None:
            self.report.crashed = True
            raise RuntimeError(f"the node died (exit status {self.proc.returncode})")

    def rss(self, label: str) -> None:
        self.report.rss_mb.append((label, _rss_mb(self.proc.pid)))

    def case(self, name: str) -> None:
        self.report.cases.append(name)

    # ------------------------------------------------------------------ phases
    def warm_up_and_camera_stop(self) -> None:
        first = [m for m in self.stream.messages if m.at < 3.0]
        quiet = self.cameras[-1]
        rest = [m for m in self.stream.messages if m.at >= 3.0 and m.source != quiet]
        for m in self.stream.calibration:
            self.bench.pubs[m.topic].publish(m.data)
        self.settle(1.0)
        self.send(first)
        self.case("nuScenes density, 3 s")
        self.send(rest)
        self.case(f"camera {quiet} stops for 3 s")
        self.settle(1.0)
        self.rss("after warm-up")

    def oversized(self) -> None:
        start = len(self.diag_times)
        rng = np.random.default_rng(0)
        for rows in (10_000, 200_000):
            stamp = self.next_stamp(0.5)
            self.pose(stamp)
            self.send_now(node_topics.DETECTIONS_3D, encode_detections3d(_clutter_3d(rng, rows, self.scene, stamp),
                                                                         stamp, WORLD, self.types))
            self.case(f"3D table of {rows} rows")
            self.settle(2.0)
        stamp = self.next_stamp(0.5)
        self.pose(stamp)
        self.send_now(node_topics.camera_topic(self.cameras[0], "detections_2d"),
                      encode_detections2d(_clutter_2d(rng, 10_000), stamp, self.cameras[0], self.types))
        self.case("camera table of 10000 rows")
        self.settle(2.0)
        self.counted_in(self.report.sent)         # the node is done with them (it may lag on a busy machine)
        times = self.diag_times[max(0, start - 1):]
        self.report.diag_gap_oversized_s = float(np.max(np.diff(times))) if len(times) > 1 else math.inf
        self.rss("after oversized")

    def malformed(self) -> None:
        for name, topic, msg in self._malformed_messages():
            self.send_now(topic, msg)
            self.case(f"malformed: {name}")
        self.settle(1.0)

    def stamp_storm(self) -> None:
        values = [0.0, -1.0, -1e9, 2.0 ** 31 - 1, 2.0 ** 32, 1e-9] * 20
        base = Detections3D(np.array([[5.0, 1.0, 0.9, 1.9, 4.5, 1.7, 0.1]]), None, [0.9], [2])
        cam = self.cameras[0]
        for k, stamp in enumerate(values):
            self.send_now(node_topics.DETECTIONS_3D, encode_detections3d(base, stamp, WORLD, self.types))
            if k % 3 == 0:
                self.send_now(node_topics.camera_topic(cam, "detections_2d"),
                              encode_detections2d(_clutter_2d(np.random.default_rng(k), 3), stamp, cam, self.types))
        self.case(f"stamp storm: {len(values)} LiDAR + {len(values[::3])} camera messages stamped 0, negative, "
                  "int32-max, 2^32, 1 ns")
        self.settle(1.0)

    def dense(self, seconds: float) -> None:
        stream = build_stream(seconds * 0.5 + 0.2, scenario="dense", seed=1)
        messages = [m for m in stream.messages if m.at < seconds * 0.5]
        self.send(messages, factor=0.5)
        self.case(f"3x nuScenes density for {seconds:g} s (10 Hz LiDAR, 6 Hz cameras)")
        self.settle(1.5)
        values = self.latest_diagnostics()
        self.report.p99_dense_ms = float(values.get(f"{NODE_NAME}: ticks", {}).get("latency_p99_ms", "nan"))
        self.rss("after 3x density")

    def account(self) -> None:
        """Once the node is idle: what it counted in of what this suite sent, and whether each received
        message was consumed or dropped under a counter."""
        self.report.received = {t: n for t, n in self.counted_in(self.report.sent).items() if t in self.report.sent}
        for topic in self.report.sent:
            self.report.received.setdefault(topic, 0)
        self.report.unaccounted = _unaccounted(self.latest_diagnostics())

    def counted_in(self, expect: dict[str, int], quiet: float = 10.0, timeout: float = 120.0) -> dict[str, int]:
        """The node's per-topic receive counters once they reached `expect` (or stopped growing for `quiet` s,
        longer than DDS takes to repair a lost sample, at the latest after `timeout` s) and the node is idle (no
        callback running, nothing in its intake queue: then its counters are current)."""
        end, last, since = time.monotonic() + timeout, None, time.monotonic()
        while time.monotonic() < end:
            self.bench.spin_for(DIAG_PERIOD)
            self.check_alive()
            values = self.latest_diagnostics()
            counts, ticks = _received(values), values.get(f"{NODE_NAME}: ticks", {})
            idle = float(ticks.get("tick_running_ms", "1")) == 0 and ticks.get("queued") == "0"
            if counts != last:
                last, since = counts, time.monotonic()
            elif idle and (all(counts.get(t, 0) >= n for t, n in expect.items())
                           or time.monotonic() - since >= quiet):
                break
        return last or {}

    def player_killed(self) -> None:
        cmd = [sys.executable, "-m", "fusion_poly_ros.cli", "play", str(REPO_BAG), "--rate", "4"]
        player = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=os.environ)
        self.bench.spin_for(4.0)
        player.kill()
        player.wait()
        self.case("player killed (SIGKILL) mid-bag")
        self.settle(1.0)
        bag = _bag_counts(REPO_BAG)
        before = self.counted_in({})
        bag = {t: n for t, n in bag.items() if t in before}          # the topics the node subscribes to
        t0 = time.monotonic()
        player = subprocess.Popen(cmd + ["--wait-for-subscribers", "30"], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True, env=os.environ)
        while player.poll() is None:
            self.bench.spin_for(0.2)
            self.check_alive()
        wait_line = player.stderr.read()
        self.report.play_wait_s = time.monotonic() - t0
        self.case("the bag played again to the end" + (" (waited for subscribers)" if "no subscriber" in wait_line
                                                        else ""))
        after = {t: n for t, n in self.counted_in({t: before[t] + n for t, n in bag.items()}).items()}
        self.report.bag_sent = bag
        self.report.bag_received = {t: after.get(t, 0) - before.get(t, 0) for t in bag}
        self.report.unaccounted = _unaccounted(self.latest_diagnostics())      # the counters are cumulative
        self.rss("after the bag")

    def latest_diagnostics(self) -> dict[str, dict[str, str]]:
        arrays = self.bench.diagnostics
        return _diagnostic_values(arrays[-1]) if arrays else {}

    def collect(self) -> None:
        seen = len(self.bench.diagnostics)
        self.bench.wait_until(lambda: len(self.bench.diagnostics) > seen + 1, 10.0)
        values = self.latest_diagnostics()
        self.report.drops = {k: int(v) for k, v in values.get(f"{NODE_NAME}: drops", {}).items()
                             if v.isdigit() and int(v)}
        self.report.ticks = values.get(f"{NODE_NAME}: ticks", {})
        self.report.diag_gap_s = float(np.max(np.diff(self.diag_times))) if len(self.diag_times) > 1 else math.inf

    def interrupt_during_big_tick(self) -> None:
        """SIGINT while the node works on a 10 000-row table (sent after the accounting, not counted)."""
        stamp = self.next_stamp(0.5)
        self.pose(stamp, count=False)
        rng = np.random.default_rng(5)
        self.send_now(node_topics.DETECTIONS_3D, encode_detections3d(_clutter_3d(rng, 10_000, self.scene, stamp),
                                                                     stamp, WORLD, self.types), count=False)
        self.bench.spin_for(0.3)
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGINT)
        try:
            self.report.exit_code = self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.report.exit_code = None
        self.report.sigint_exit_s = time.monotonic() - t0
        self.case("SIGINT while a 10000-row table is tracked")

    # ------------------------------------------------------------------ malformed inputs
    def _malformed_messages(self) -> list[tuple[str, str, Any]]:
        t = self.types
        stamp = self.next_stamp()
        lidar, cam = node_topics.DETECTIONS_3D, self.cameras[0]
        cam_topic = node_topics.camera_topic(cam, "detections_2d")
        def good3() -> Any:
            boxes = np.array([[5.0, 1.0, 0.9, 1.9, 4.5, 1.7, 0.1]] * 4)
            return encode_detections3d(Detections3D(boxes, None, [0.9] * 4, [2] * 4), self.next_stamp(), WORLD, t)

        def good2() -> Any:
            return encode_detections2d(_clutter_2d(np.random.default_rng(1), 4), self.next_stamp(), cam, t)

        out: list[tuple[str, str, Any]] = []
        for kind, topic, make in (("3D", lidar, good3), ("2D", cam_topic, good2)):
            for name, mutate in _CLOUD_MUTATIONS:
                msg = make()
                mutate(msg)
                out.append((f"{kind} {name}", topic, msg))
        nan_pose = np.eye(4)
        nan_pose[0, 3] = np.nan
        out.append(("odometry with a NaN position", node_topics.EGO_POSE,
                    encode_odometry(stamp, nan_pose, WORLD, EGO, t)))
        out.append(("odometry in a foreign frame", node_topics.EGO_POSE,
                    encode_odometry(stamp, np.eye(4), "odom", EGO, t)))
        out.append(("CameraInfo with K = 0", node_topics.camera_topic(cam, "camera_info"),
                    encode_camera_info(np.zeros((3, 3)), 1600, 900, cam, stamp, t)))
        out.append(("extrinsics with a foreign parent", node_topics.camera_topic(cam, "extrinsics"),
                    encode_extrinsics(np.eye(4), "odom", cam, stamp, t)))
        return out


def _set(name: str, value: Any) -> Callable[[Any], None]:
    return lambda msg: setattr(msg, name, value)


def _cut_data(msg: Any) -> None:
    msg.data = bytes(msg.data)[: len(msg.data) // 2]


def _field_type(msg: Any) -> None:
    msg.fields[-1].datatype = 7             # class_id as FLOAT32


def _drop_field(msg: Any) -> None:
    msg.fields = list(msg.fields)[1:]


def _nan_rows(msg: Any) -> None:
    data = bytearray(msg.data)
    data[0:4] = np.float32(np.nan).tobytes()
    msg.data = bytes(data)


def _bad_class(msg: Any) -> None:
    data = bytearray(msg.data)
    off = msg.fields[-1].offset
    data[off:off + 4] = np.int32(99).tobytes()
    msg.data = bytes(data)


_CLOUD_MUTATIONS: tuple[tuple[str, Callable[[Any], None]], ...] = (
    ("truncated data", _cut_data), ("row_step too large", _set("row_step", 10 ** 6)),
    ("point_step 0", _set("point_step", 0)), ("width beyond the data", _set("width", 10 ** 6)),
    ("big-endian", _set("is_bigendian", True)), ("class_id of type FLOAT32", _field_type),
    ("a missing field", _drop_field), ("no fields", _set("fields", [])), ("height 0", _set("height", 0)),
    ("a NaN row", _nan_rows), ("an unknown class id", _bad_class),
)


def _clutter_3d(rng: np.random.Generator, n: int, scene: Scene, stamp: float) -> Detections3D:
    """`n` car-sized boxes scattered within 60 m of the ego (world frame), random classes and scores."""
    centre = scene.ego_to_world(stamp - T0)[:3, 3]
    boxes = np.column_stack([centre[0] + rng.uniform(-60, 60, n), centre[1] + rng.uniform(-60, 60, n),
                             np.full(n, centre[2] + 0.9), rng.uniform(0.5, 3, n), rng.uniform(0.5, 12, n),
                             rng.uniform(1, 3, n), rng.uniform(-np.pi, np.pi, n)])
    return Detections3D(boxes, rng.normal(0, 2, (n, 2)), rng.uniform(0.05, 1, n), rng.integers(0, 7, n))


def _clutter_2d(rng: np.random.Generator, n: int) -> Detections2D:
    x, y = rng.uniform(0, 1500, n), rng.uniform(0, 800, n)
    boxes = np.column_stack([x, y, x + rng.uniform(5, 100, n), y + rng.uniform(5, 100, n)])
    return Detections2D(boxes, rng.uniform(0.05, 1, n), rng.integers(0, 7, n))


def _received(values: dict[str, dict[str, str]]) -> dict[str, int]:
    inputs = values.get(f"{NODE_NAME}: inputs", {})
    return {k[:-len(" received")]: int(v) for k, v in inputs.items() if k.endswith(" received")}


def _unaccounted(values: dict[str, dict[str, str]]) -> dict[str, int]:
    """Received messages that are neither consumed nor under a drop counter, from one /diagnostics: detection
    messages (LiDAR and cameras) against the buffer's accepted ones and the drops before it, odometry against
    the poses added and its drops."""
    received, drops = _received(values), values.get(f"{NODE_NAME}: drops", {})
    ticks = values.get(f"{NODE_NAME}: ticks", {})

    def dropped(pattern: Callable[[str], bool]) -> int:
        return sum(int(v) for k, v in drops.items() if v.isdigit() and pattern(k))

    detections = sum(n for t, n in received.items() if t.endswith("/detections"))     # LiDAR and cameras
    before_buffer = dropped(lambda k: k in ("lidar.decode_error", "lidar.queue_overflow") or (
        k.startswith("camera.") and k.endswith((".decode_error", ".queue_overflow"))))
    in_buffer = int(ticks.get("buffer_accepted", 0)) + sum(int(drops.get(f"buffer.{k}", 0)) for k in (
        "late", "duplicate", "unknown_source", "bad_stamp", "implausible_stamp"))
    odometry = received.get("/" + node_topics.EGO_POSE.lstrip("/"), 0)
    odometry_out = int(ticks.get("poses_added", 0)) + dropped(
        lambda k: k in ("odometry.invalid", "odometry.wrong_frame", "odometry.queue_overflow"))
    return {"detections": detections - before_buffer - in_buffer, "odometry": odometry - odometry_out}


def _bag_counts(path: Path) -> dict[str, int]:
    """Messages per topic of a rosbag2 directory."""
    from rosbags.highlevel import AnyReader
    with AnyReader([path]) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def _diag_type() -> type:
    from diagnostic_msgs.msg import DiagnosticArray
    return DiagnosticArray


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def start_node(cameras: tuple[str, ...]) -> subprocess.Popen:
    """The node in its own process with reliable inputs and /diagnostics every DIAG_PERIOD."""
    ros_args = ["-p", f"cameras:=[{','.join(cameras)}]", "-p", f"diagnostics_period:={DIAG_PERIOD}",
                "-p", "qos.input_reliability:=reliable", "-p", f"qos.input_depth:={QUEUE_DEPTH}",
                "-p", f"qos.pose_depth:={QUEUE_DEPTH}"]
    return subprocess.Popen([sys.executable, "-m", "fusion_poly_ros.node", "--ros-args", *ros_args],
                            env=os.environ, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def run_suite(load_seconds: float = 60.0, progress: Callable[[str], None] = lambda _: None) -> SuiteReport:
    """Run every phase against a fresh node subprocess; the report (also when the node died)."""
    report = SuiteReport()
    proc = start_node(build_stream(0.1).cameras)
    try:
        with ros_session("fusion_poly_reliability") as node:
            suite = Suite(node, proc, report)
            if not suite.bench.wait_until(lambda: all(p.get_subscription_count() for p in suite.bench.pubs.values()),
                                          60.0):
                raise RuntimeError("the node did not come up")
            for name, phase in (("warm-up, camera stop", suite.warm_up_and_camera_stop),
                                ("oversized", suite.oversized), ("malformed", suite.malformed),
                                ("stamp storm", suite.stamp_storm), ("3x density", lambda: suite.dense(load_seconds)),
                                ("accounting", suite.account), ("player killed", suite.player_killed),
                                ("diagnostics", suite.collect),
                                ("SIGINT", suite.interrupt_during_big_tick)):
                progress(name)
                phase()
    except RuntimeError:
        report.crashed = report.crashed or proc.poll() not in (None, 0)
    finally:
        if proc.poll() is None:
            proc.kill()
        _, err = proc.communicate()
        report.stderr_tail = (err or "")[-3000:]
    return report


def format_report(r: SuiteReport) -> str:
    """Printable summary: cases, drops, accounting, memory, diagnostics, latency, shutdown."""
    sent = sum(r.sent.values())
    lines = [f"reliability: {len(r.cases)} cases tried:"] + [f"  - {c}" for c in r.cases]
    lost, bag = r.missing, sum(r.bag_sent.values())
    lines.append(f"reliability: crashes {int(r.crashed)}; {sent} messages sent on input topics and {bag} by the "
                 f"bag played to the end, {sum(lost.values())} not counted in by the node" +
                 (f" ({lost})" if lost else "") + f"; {sum(r.unaccounted.values())} received but neither consumed "
                 "nor counted as dropped" + (f" ({r.unaccounted})" if any(r.unaccounted.values()) else ""))
    lines.append("reliability: drops counted: " + (", ".join(f"{k}={v}" for k, v in sorted(r.drops.items()))
                                                   or "none"))
    lines.append(f"reliability: ticks: sync {r.ticks.get('sync_ticks', '?')}, async {r.ticks.get('async_ticks', '?')}, "
                 f"tracker resets {r.ticks.get('tracker_resets', '0')}")
    lines.append("reliability: RSS " + ", ".join(f"{k} {v:.1f} MB" for k, v in r.rss_mb) +
                 f"; growth after the oversized tables {r.rss_growth_mb:+.1f} MB")
    lines.append(f"reliability: /diagnostics largest gap {r.diag_gap_s:.2f} s (period {DIAG_PERIOD} s), "
                 f"{r.diag_gap_oversized_s:.2f} s around the oversized tables")
    lines.append(f"reliability: tick latency p99 under 3x density {r.p99_dense_ms:.1f} ms; "
                 f"play --wait-for-subscribers run {r.play_wait_s:.1f} s")
    lines.append(f"reliability: SIGINT during a 10000-row tick: exit status {r.exit_code} after "
                 f"{r.sigint_exit_s:.2f} s")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- bounded work, before and after
def bounded_work(rows: int, ticks: int = 3, unbounded: bool = False, seed: int = 0) -> list[float]:
    """CPU seconds per tick (of this process: robust to a busy machine) of the tick builder + tracker on `ticks`
    LiDAR tables of `rows` scattered boxes.

    `unbounded` emulates the code before the caps: no row caps, no pair cap, the dense solver for every size.
    """
    from unittest import mock

    from fusion_poly_ros.core import assignment
    from fusion_poly_ros.core.config import default_config
    from fusion_poly_ros.core.tracker import FusionPolyTracker
    from fusion_poly_ros.frontend import CameraRegistry, PoseBuffer, TickBuilder
    from fusion_poly_ros.sync import RawTick
    from msg_adapters import Decoded3D
    rng = np.random.default_rng(seed)
    scene = Scene(SCENARIOS["nuscenes"], seed=seed)
    big = 10 ** 9
    builder = TickBuilder(PoseBuffer(), CameraRegistry(), WORLD, EGO, *((big, big) if unbounded else ()))
    tracker = FusionPolyTracker(default_config())
    base = _clutter_3d(rng, rows, scene, T0)
    seconds = []
    patches = (mock.patch.object(assignment, "DENSE_MAX", big), mock.patch.object(assignment, "MAX_PAIRS", big))
    with patches[0] if unbounded else _nothing(), patches[1] if unbounded else _nothing():
        for k in range(ticks):
            dets = Detections3D(base.boxes + [0.5 * k, 0, 0, 0, 0, 0, 0], base.velocity, base.score, base.label)
            t0 = time.process_time()
            tick = builder.build(RawTick(stamp=T0 + 0.5 * k, sync=True, lidar=Decoded3D(dets, T0 + 0.5 * k, WORLD)))
            tracker.step(tick)
            seconds.append(time.process_time() - t0)
    return seconds


def _nothing():
    from contextlib import nullcontext
    return nullcontext()
