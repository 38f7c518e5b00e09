"""The node benchmark behind `fusion-poly bench --node` (its options are in commands/bench.py).

A nuScenes-density stream (bench.scenes "nuscenes": ~300 3D detections per LiDAR message, six cameras with ~40
2D boxes each, ~150 live tracks) is generated once: 3D detections (ego frame) at 20 Hz, every camera at 12 Hz
(each with its own exposure offset), odometry at 100 Hz, each message sent at its own stamp (zero detector
latency). For each rate factor f the stream is published (pre-serialised bytes) at f x real time into a fresh
`fusion_poly_node` subprocess, while this process records every ~/tracks message.

Latency of a tick = arrival of its ~/tracks here - sending of the input that released it (the message that
completed the tick in the timestamp buffer, or the odometry sample the tick waited for), both on this process's
clock, so it includes DDS delivery both ways; the node's own figure (DDS reception of its input -> publication of
~/tracks) comes from its /diagnostics. A rate is sustained when every expected tick arrives, the latency does
not grow over the run (its least-squares slope against wall time stays below 0.05 s/s; a node short of a
fraction x of the compute it needs grows it by x s/s until DDS history overflows and drops input) and no
backlog builds up (median latency below two LiDAR periods).

`fusion-poly bench` pins this process to one core (unless --no-pin); the node then gets another core of its own
when there is one.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, PointCloud2
from tqdm import tqdm
from visualization_msgs.msg import MarkerArray

from msg_adapters import (encode_camera_info, encode_detections2d, encode_detections3d, encode_extrinsics,
                          encode_odometry, get_msg_types)
from msg_adapters import topics as node_topics

from fusion_poly_ros.bags.convert import world_to_ego
from fusion_poly_ros.node_settings import PARAMETERS
from fusion_poly_ros.pipeline import load_tracker_config
from fusion_poly_ros.sync import LIDAR, TimestampBuffer
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.tools.common import ros_session

from .scenes import IMAGE_SIZE, SCENARIOS, Scene

WORLD, EGO = "map", "base_link"
T0 = 1000.0                     # stamp of the first message (s)
WARMUP = 1.0                    # s of wall time at the start of a level left out of the latency figures
MAX_SLOPE = 0.05                # s of latency gained per s of wall time beyond which the node falls behind


@dataclass(frozen=True)
class Outgoing:
    """One pre-serialised message: when to send it (stream seconds), where, and its buffer identity."""

    at: float
    topic: str
    data: bytes
    source: str = ""            # buffer source (LIDAR or a camera name), "" for other topics
    stamp: float = 0.0


@dataclass
class Stream:
    """The generated input: static calibration, then timed messages; densities for the report."""

    calibration: list[Outgoing]
    messages: list[Outgoing]
    cameras: tuple[str, ...]
    dets_3d: float
    dets_2d: float


@dataclass
class LevelResult:
    """One rate factor."""

    factor: float
    lidar_hz: float
    camera_hz: float
    expected_ticks: int
    received_ticks: int
    e2e_p50_ms: float
    e2e_p99_ms: float
    node_p50_ms: float
    node_p99_ms: float
    tracks_mean: float
    live_tracks: float
    latency_slope: float        # s of latency gained per s of wall time
    sustained: bool
    drops: dict[str, int] = field(default_factory=dict)


# ----------------------------------------------------------------------------- the stream
def build_stream(seconds: float, lidar_hz: float = 20.0, camera_hz: float = 12.0, odom_hz: float = 100.0,
                 scenario: str = "nuscenes", seed: int = 0) -> Stream:
    """`seconds` of stream time, messages sorted by send time; stamps start at T0."""
    types = get_msg_types("rclpy")
    ser = types.serialize
    scene = Scene(SCENARIOS[scenario], seed=seed)
    width, height = IMAGE_SIZE
    calibration = []
    for cam in scene.rig:
        calibration.append(Outgoing(0.0, node_topics.camera_topic(cam.name, "extrinsics"),
                                    ser(encode_extrinsics(cam.cam_to_ego, EGO, cam.name, T0, types))))
        calibration.append(Outgoing(0.0, node_topics.camera_topic(cam.name, "camera_info"),
                                    ser(encode_camera_info(cam.K, width, height, cam.name, T0, types))))
    events = sorted([(k / lidar_hz, 0) for k in range(int(seconds * lidar_hz))] +
                    [(0.01 + k / camera_hz, 1) for k in range(int(seconds * camera_hz))])
    out, n3, n2 = [], [], []
    for t, kind in events:
        scene.advance(t)
        if kind == 0:
            dets = scene.detections_3d()
            n3.append(len(dets))
            msg = encode_detections3d(world_to_ego(dets, scene.ego_to_world(t)), T0 + t, EGO, types)
            out.append(Outgoing(t, node_topics.DETECTIONS_3D, ser(msg), LIDAR, T0 + t))
            continue
        for view in scene.cameras(t):
            n2.append(len(view.dets))
            msg = encode_detections2d(view.dets, T0 + view.stamp, view.name, types)
            out.append(Outgoing(max(view.stamp, 0.0), node_topics.camera_topic(view.name, "detections_2d"),
                                ser(msg), view.name, T0 + view.stamp))
    for k in range(int(-0.1 * odom_hz), int((seconds + 0.1) * odom_hz)):
        t = k / odom_hz
        out.append(Outgoing(max(t, 0.0), node_topics.EGO_POSE,
                            ser(encode_odometry(T0 + t, scene.ego_to_world(t), WORLD, EGO, types)), "", T0 + t))
    out.sort(key=lambda m: (m.at, m.topic != node_topics.EGO_POSE))
    return Stream(calibration, out, tuple(c.name for c in scene.rig), float(np.mean(n3)), float(np.mean(n2)))


def releases(messages: list[Outgoing], cameras: tuple[str, ...], factor: float) -> dict[float, int]:
    """Tick stamp -> index of the message that releases it, from the node's buffer run offline at f x real time.

    Like the node: the buffer (default settings) is polled after every detection message and every
    poll_period. A tick completed by a message is released by it, a tick forced out by max_latency by its
    newest member (the node measures that wait too); a tick whose stamps the ego pose does not cover yet is
    released by the first odometry sample that covers them.
    """
    p = {name: value for name, value, _ in PARAMETERS}
    buffer = TimestampBuffer(cameras, p["buffer.sync_tolerance"], p["buffer.async_window"],
                             p["buffer.max_latency"], reset_jump=p["buffer.reset_jump"])
    odom = [i for i, m in enumerate(messages) if m.topic == node_topics.EGO_POSE]
    odom_stamps = np.array([messages[i].stamp for i in odom])
    out: dict[float, int] = {}

    def collect(raws, by: int | None) -> None:
        for raw in raws:
            members = [i for _, i in raw.cameras.values()] + ([raw.lidar] if raw.lidar is not None else [])
            needed = max([raw.stamp] + [s for s, _ in raw.cameras.values()])
            k = odom[min(int(np.searchsorted(odom_stamps, needed - 1e-9)), len(odom) - 1)]
            out[raw.stamp] = max(max(members) if by is None or raw.forced else by, k)

    next_poll = 0.0
    for i, m in enumerate(messages):
        if not m.source:
            continue
        now = m.at / factor
        while next_poll < now:
            collect(buffer.poll(next_poll), None)
            next_poll += p["poll_period"]
        buffer.push(m.source, m.stamp, i, arrival=now)
        collect(buffer.poll(now), i)
    collect(buffer.flush(), None)
    return out


# ----------------------------------------------------------------------------- one rate level
def _stamp_and_width(raw: bytes) -> tuple[float, int]:
    """Header stamp and width of a CDR-serialised PointCloud2 without deserialising it."""
    sec, nanosec, n = struct.unpack_from("<iII", raw, 4)
    off = 16 + n
    off += (-(off - 4)) % 4
    _, width = struct.unpack_from("<II", raw, off)
    return sec + nanosec * 1e-9, width


class Bench:
    """This process's publishers and subscribers around one node subprocess."""

    def __init__(self, node: Any, stream: Stream, markers: bool) -> None:
        self.node, self.stream = node, stream
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        kinds = {"extrinsics": (TransformStamped, latched), "camera_info": (CameraInfo, latched)}
        self.pubs = {}
        for m in stream.calibration + stream.messages:
            if m.topic not in self.pubs:
                kind = m.topic.rsplit("/", 1)[-1]
                msg_type, qos = kinds.get(kind, (Odometry if m.topic == node_topics.EGO_POSE else PointCloud2,
                                                 reliable))
                self.pubs[m.topic] = node.create_publisher(msg_type, m.topic, qos)
        self.received: list[tuple[float, float, int]] = []
        self.diagnostics: list[Any] = []
        out_qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.tracks_sub = node.create_subscription(
            PointCloud2, "/fusion_poly/tracks", lambda raw: self.received.append((time.perf_counter(),
                                                                                 *_stamp_and_width(raw))),
            out_qos, raw=True)
        node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, out_qos)
        if markers:
            node.create_subscription(MarkerArray, "/fusion_poly/markers", lambda raw: None, out_qos, raw=True)
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)

    def spin_for(self, seconds: float) -> None:
        end = time.perf_counter() + seconds
        while (left := end - time.perf_counter()) > 0:
            self.executor.spin_once(timeout_sec=left)

    def wait_until(self, done, timeout: float) -> bool:
        end = time.perf_counter() + timeout
        while not done():
            if time.perf_counter() > end:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def publish(self, messages: list[Outgoing], factor: float) -> list[float]:
        """Send at f x real time, spinning in between; returns the wall send time of each message."""
        start = time.perf_counter() + 0.05
        sent = []
        for m in messages:
            due = start + m.at / factor
            while (left := due - time.perf_counter()) > 0:
                self.executor.spin_once(timeout_sec=left)
            self.pubs[m.topic].publish(m.data)
            sent.append(time.perf_counter())
        return sent


def _start_node(cameras: tuple[str, ...], config: str) -> subprocess.Popen:
    """The node in its own process, on a core other than this process's when this one is pinned."""
    ros_args = ["-p", f"cameras:=[{','.join(cameras)}]", "-p", "diagnostics_period:=0.5"]
    if config:
        ros_args += ["-p", f"tracker_config:={config}"]
    proc = subprocess.Popen([sys.executable, "-m", "fusion_poly_ros.node", "--ros-args", *ros_args],
                            env=os.environ, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    node_cpu = _other_cpu()
    if node_cpu is not None:
        try:
            os.sched_setaffinity(proc.pid, {node_cpu})
        except OSError:                  # a CPU this container may not use: leave the node unpinned
            pass
    return proc


def _other_cpu() -> int | None:
    """A CPU outside this process's affinity when this process is pinned to a subset (None otherwise)."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    mine = os.sched_getaffinity(0)
    others = sorted(set(range(os.cpu_count() or 1)) - mine)
    return others[0] if others else None


def _stop_node(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return err


def _diagnostic_values(array: Any) -> dict[str, dict[str, str]]:
    return {s.name: {kv.key: kv.value for kv in s.values} for s in array.status}


def run_level(args: argparse.Namespace, stream: Stream, factor: float, config: str) -> LevelResult:
    """Publish the stream prefix lasting `args.node_seconds` of wall time at `factor` into a fresh node."""
    horizon = args.node_seconds * factor
    messages = [m for m in stream.messages if m.at < horizon]
    released = releases(messages, stream.cameras, factor)
    proc = _start_node(stream.cameras, config)
    try:
        with ros_session("fusion_poly_bench") as node:
            bench = Bench(node, stream, args.node_markers)
            ok = bench.wait_until(lambda: all(p.get_subscription_count() for p in bench.pubs.values())
                                  and bench.tracks_sub.get_publisher_count(), 60.0)
            if not ok:
                raise RuntimeError(f"the node did not come up: {_stop_node(proc)[-2000:]}")
            for m in stream.calibration:
                bench.pubs[m.topic].publish(m.data)
            bench.spin_for(1.0)
            sent = bench.publish(messages, factor)
            bench.wait_until(lambda: len(bench.received) >= len(released), 5.0 + 2.0 / factor)
            seen = len(bench.diagnostics)
            bench.wait_until(lambda: len(bench.diagnostics) > seen + 1, 5.0)
            return _summarise(factor, sent, released, bench)
    finally:
        _stop_node(proc)


def latency_slope(send_times: list[float], latencies: list[float]) -> float:
    """Least-squares growth of the latency per second of wall time (a node that keeps up: about 0)."""
    if len(latencies) < 3 or np.ptp(send_times) == 0:
        return float("inf")
    return float(np.polyfit(np.asarray(send_times) - send_times[0], latencies, 1)[0])


def keeps_up(all_ticks: bool, slope: float, median_latency_ms: float, lidar_hz: float) -> bool:
    """Every tick arrived, the latency does not grow, and no backlog: median below two LiDAR periods."""
    return all_ticks and slope < MAX_SLOPE and median_latency_ms < 2e3 / lidar_hz


def _summarise(factor: float, sent: list[float], released: dict[float, int], bench: Bench) -> LevelResult:
    got = {round(stamp, 6): (recv, width) for recv, stamp, width in bench.received}
    lat, widths, send_times = [], [], []
    for stamp, index in sorted(released.items()):
        hit = got.get(round(stamp, 6))
        if hit is not None and stamp - T0 >= WARMUP * factor:
            lat.append(hit[0] - sent[index])
            widths.append(hit[1])
            send_times.append(sent[index])
    lat_ms = 1e3 * np.array(lat) if lat else np.full(1, np.nan)
    diag = _diagnostic_values(bench.diagnostics[-1]) if bench.diagnostics else {}
    ticks = diag.get("fusion_poly: ticks", {})
    drops = {k: int(v) for k, v in diag.get("fusion_poly: drops", {}).items() if v.isdigit() and int(v)}
    received = sum(1 for s in released if round(s, 6) in got)
    slope = latency_slope(send_times, lat)
    return LevelResult(
        factor=factor, lidar_hz=20.0 * factor, camera_hz=12.0 * factor, expected_ticks=len(released),
        received_ticks=received, e2e_p50_ms=float(np.percentile(lat_ms, 50)),
        e2e_p99_ms=float(np.percentile(lat_ms, 99)), node_p50_ms=float(ticks.get("latency_p50_ms", "nan")),
        node_p99_ms=float(ticks.get("latency_p99_ms", "nan")),
        tracks_mean=float(np.mean(widths)) if widths else 0.0, live_tracks=float(ticks.get("live_tracks", "nan")),
        latency_slope=slope, sustained=keeps_up(received == len(released), slope, float(np.median(lat_ms)),
                                                20.0 * factor), drops=drops)


# ----------------------------------------------------------------------------- all levels
def _format(r: LevelResult) -> str:
    verdict = "sustained" if r.sustained else "falls behind"
    return (f"x{r.factor:<5g} LiDAR {r.lidar_hz:5.1f} Hz, cameras {r.camera_hz:5.1f} Hz: ticks "
            f"{r.received_ticks}/{r.expected_ticks}, latency e2e p50 {r.e2e_p50_ms:7.1f} ms p99 "
            f"{r.e2e_p99_ms:7.1f} ms, node p50 {r.node_p50_ms:7.1f} ms p99 {r.node_p99_ms:7.1f} ms, "
            f"tracks {r.tracks_mean:5.1f} reported / {r.live_tracks:5.0f} live, latency slope "
            f"{r.latency_slope:+.3f} s/s: {verdict}")



def node_config(path: str, no_gaam: bool, tmp: Path) -> str:
    """The tracker_config parameter for the node: as given, or a copy with switches.gaam = false."""
    if not no_gaam:
        return path
    raw = load_tracker_config(path).raw
    raw.setdefault("switches", {})["gaam"] = False
    out = tmp / "tracker_no_gaam.yaml"
    out.write_text(yaml.safe_dump(raw))
    return str(out)



def run(args: argparse.Namespace) -> int:
    """`fusion-poly bench --node`: check the options, then benchmark the node at each rate factor."""
    try:
        factors = [float(f) for f in args.node_rates.split(",")]
    except ValueError as exc:
        raise UserError(f"--node-rates: expected comma-separated numbers, got {args.node_rates!r}") from exc
    if not factors or min(factors) <= 0 or args.node_seconds <= 0:
        raise UserError("--node-rates and --node-seconds must be positive")
    with tempfile.TemporaryDirectory(prefix="fusion_poly_bench_") as tmp:
        return run_levels(args, factors, node_config(args.config or "", args.node_no_gaam, Path(tmp)))


def run_levels(args: argparse.Namespace, factors: list[float], config: str) -> int:
    """Run the rate levels, print one line per level and the maximum sustained rate (or one JSON line)."""
    stream = build_stream(args.node_seconds * max(factors) + 0.5, scenario=args.scenario, seed=args.seed)
    print(f"bench --node: {stream.dets_3d:.0f} 3D detections per LiDAR message, {stream.dets_2d:.1f} 2D boxes "
          f"per camera image, {len(stream.cameras)} cameras, {os.cpu_count()} CPUs, "
          f"GAAM {'off' if args.node_no_gaam else 'on'}", file=sys.stderr if args.json else sys.stdout, flush=True)
    results = []
    for factor in tqdm(factors, desc="bench --node", unit="rate", file=sys.stderr):
        result = run_level(args, stream, factor, config)
        results.append(result)
        tqdm.write(_format(result), file=sys.stderr if args.json else sys.stdout)
        if not result.sustained:
            break
    best = max((r for r in results if r.sustained), key=lambda r: r.factor, default=None)
    if args.json:
        print(json.dumps({"benchmark": "node", "scenario": args.scenario, "seed": args.seed,
                          "gaam": not args.node_no_gaam, "environment": getattr(args, "environment", {}),
                          "levels": [asdict(r) for r in results],
                          "max_sustained_factor": best.factor if best else None}))
    elif best is None:
        print("bench --node: no rate was sustained")
    else:
        print(f"bench --node: max sustained input x{best.factor:g}: LiDAR {best.lidar_hz:g} Hz + "
              f"{len(stream.cameras)} cameras at {best.camera_hz:g} Hz; latency p99 {best.e2e_p99_ms:.1f} ms "
              f"end to end, {best.node_p99_ms:.1f} ms in the node")
    return 0
