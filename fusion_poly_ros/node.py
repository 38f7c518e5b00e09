"""The `fusion_poly` ROS 2 node: LiDAR 3D detections + one 2D-detection topic per camera -> tracks.

Inputs (sensor-data QoS unless noted): the 3D detection table, per camera its 2D detection table, CameraInfo
(reliable, transient local by default) and extrinsics TransformStamped (reliable, transient local, or the
`extrinsics.<camera>` parameter), and the ego Odometry. Detection messages go into the TimestampBuffer with
their header stamps and the node clock as arrival time; the ticks it emits are built into core Ticks (waiting
up to buffer.max_latency for the ego pose to cover the tick) and stepped through the tracker. Every tick
publishes `~/tracks` (track table) and `~/markers` (MarkerArray; reliable QoS). /diagnostics at 1 Hz.
See docs/node.md.
"""
from __future__ import annotations

import os

# The core batches many tiny matrix products; multi-threaded OpenBLAS makes them ~100x slower (threads spin
# and contend, most of all next to the DDS threads). Must be set before numpy loads; an explicit setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import sys  # noqa: E402  (imports after the environment set-up above)
import time  # noqa: E402
import traceback  # noqa: E402
from collections import Counter, deque  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, Callable, Sequence  # noqa: E402

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import TransformStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rcl_interfaces.msg import ParameterDescriptor  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo, PointCloud2  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from msg_adapters import topics as default_topics  # noqa: E402
from msg_adapters.backend import get_msg_types  # noqa: E402
from msg_adapters.calib import decode_camera_info, decode_extrinsics, decode_odometry  # noqa: E402
from msg_adapters.classes import ClassMap  # noqa: E402
from msg_adapters.detections import decode_detections2d, decode_detections3d  # noqa: E402
from msg_adapters.errors import DecodeError  # noqa: E402
from msg_adapters.markers import MarkerPublisherState  # noqa: E402
from msg_adapters.tracks import encode_tracks  # noqa: E402
from msg_adapters.transforms import pose_matrix  # noqa: E402
from msg_adapters.vision import encode_tracks_detection3d_array, has_vision_msgs  # noqa: E402

from fusion_poly_ros.core.config import ConfigError, TrackerConfig, default_config, load_config  # noqa: E402
from fusion_poly_ros.core.tracker import FusionPolyTracker  # noqa: E402
from fusion_poly_ros.core.types import CAMERAS, CLASSES, Detections2D, Detections3D, Tracks  # noqa: E402
from fusion_poly_ros.frontend import CameraRegistry, PoseBuffer, TickBuilder  # noqa: E402
from fusion_poly_ros.node_diagnostics import (ERROR, LatencyWindow, LogThrottle, RateMeter,  # noqa: E402
                                              StatusEntry, camera_statuses, drop_status, flatten_counts,
                                              input_status, tick_status)
from fusion_poly_ros.paths import config_path  # noqa: E402
from fusion_poly_ros.sync import LIDAR, RawTick, TimestampBuffer  # noqa: E402

NODE_NAME = "fusion_poly"
CAMERA_PLACEHOLDER = "{camera}"
RELIABILITIES = ("best_effort", "reliable")
DURABILITIES = ("volatile", "transient_local")
BUFFER_DROPS = ("late", "duplicate", "superseded", "unknown_source", "bad_stamp", "async_disabled", "forced")

# name, default, description (every parameter is read-only: restart the node to change one)
PARAMETERS: tuple[tuple[str, Any, str], ...] = (
    ("tracker_config", "", "tracker YAML: a path, or a file name in the package config dir ('' = nuscenes.yaml)"),
    ("cameras", list(CAMERAS), "camera names; each has a 2D-detection, a camera_info and an extrinsics topic"),
    ("class_names", list(CLASSES), "wire class list: class_id k on the wire means class_names[k]"),
    ("frames.world", "map", "fixed frame of the ego pose; tracks are published in it"),
    ("frames.ego", "base_link", "vehicle frame: 3D detections in it are moved to world with the ego pose"),
    ("topics.detections_3d", default_topics.DETECTIONS_3D, "3D detection table (PointCloud2)"),
    ("topics.ego_pose", default_topics.EGO_POSE, "ego pose (nav_msgs/Odometry, world <- ego)"),
    ("topics.detections_2d", default_topics.camera_topic(CAMERA_PLACEHOLDER, "detections_2d"),
     "per-camera 2D detection table (PointCloud2); {camera} is replaced by the camera name"),
    ("topics.camera_info", default_topics.camera_topic(CAMERA_PLACEHOLDER, "camera_info"),
     "per-camera sensor_msgs/CameraInfo; {camera} is replaced by the camera name"),
    ("topics.extrinsics", default_topics.camera_topic(CAMERA_PLACEHOLDER, "extrinsics"),
     "per-camera TransformStamped ego -> camera optical frame (transient local)"),
    ("buffer.sync_tolerance", 0.05, "s: a camera message this close to a LiDAR stamp joins its sync tick"),
    ("buffer.async_window", 0.06, "s: camera messages this close to each other form one async tick"),
    ("buffer.max_latency", 0.3, "s (node clock): emit a tick at the latest this long after its newest input"),
    ("buffer.reset_jump", 1.0, "s: a LiDAR stamp this far behind the newest one resets buffer and tracker"),
    ("pose.max_extrapolation", 0.1, "s: ego poses are extrapolated at most this far beyond the samples"),
    ("poll_period", 0.01, "s (steady clock): period of the timer that emits expired ticks"),
    ("diagnostics_period", 1.0, "s (steady clock): period of /diagnostics"),
    ("log_throttle", 5.0, "s: at most one log line per kind of bad input in this time"),
    ("qos.input_depth", 10, "history depth of the detection subscriptions (sensor-data QoS)"),
    ("qos.input_reliability", "best_effort", "detection and odometry subscriptions: best_effort or reliable"),
    ("qos.pose_depth", 100, "history depth of the odometry subscription"),
    ("qos.camera_info_durability", "transient_local",
     "camera_info subscriptions: transient_local (latched publishers) or volatile (per-image publishers)"),
)


class SettingsError(ValueError):
    """A node parameter with an unusable value (the message names the parameter)."""


@dataclass(frozen=True)
class NodeSettings:
    """Validated node parameters."""

    tracker_config: str
    cameras: tuple[str, ...]
    class_names: tuple[str, ...]
    world_frame: str
    ego_frame: str
    topics: dict[str, str]
    sync_tolerance: float
    async_window: float
    max_latency: float
    reset_jump: float
    pose_max_extrapolation: float
    poll_period: float
    diagnostics_period: float
    log_throttle: float
    input_depth: int
    input_reliability: str
    pose_depth: int
    camera_info_durability: str
    extrinsics: dict[str, np.ndarray]

    def camera_topic(self, kind: str, camera: str) -> str:
        """The topic of `kind` ("detections_2d", "camera_info", "extrinsics") for `camera`."""
        return self.topics[kind].replace(CAMERA_PLACEHOLDER, camera)


def settings_from_values(values: dict[str, Any], extrinsics: dict[str, Sequence[float]] | None = None) -> NodeSettings:
    """NodeSettings from parameter values by name; SettingsError naming the first bad parameter."""
    cameras = tuple(str(c) for c in values["cameras"])
    if not cameras or len(set(cameras)) != len(cameras) or any(not c or c == LIDAR for c in cameras):
        raise SettingsError(f"cameras: need unique non-empty names other than {LIDAR!r}, got {list(cameras)}")
    for kind in ("detections_2d", "camera_info", "extrinsics"):
        if CAMERA_PLACEHOLDER not in values[f"topics.{kind}"]:
            raise SettingsError(f"topics.{kind}: must contain {CAMERA_PLACEHOLDER}, got {values[f'topics.{kind}']!r}")
    for name in ("buffer.sync_tolerance", "buffer.async_window", "buffer.max_latency", "buffer.reset_jump",
                 "pose.max_extrapolation"):
        _require(values[name] >= 0, name, "must be >= 0", values[name])
    for name in ("poll_period", "diagnostics_period"):
        _require(values[name] > 0, name, "must be > 0", values[name])
    for name in ("qos.input_depth", "qos.pose_depth"):
        _require(values[name] >= 1, name, "must be >= 1", values[name])
    _require(values["qos.input_reliability"] in RELIABILITIES, "qos.input_reliability",
             f"must be one of {RELIABILITIES}", values["qos.input_reliability"])
    _require(values["qos.camera_info_durability"] in DURABILITIES, "qos.camera_info_durability",
             f"must be one of {DURABILITIES}", values["qos.camera_info_durability"])
    try:
        classes = ClassMap(values["class_names"])
    except ValueError as exc:
        raise SettingsError(f"class_names: {exc}") from exc
    return NodeSettings(
        tracker_config=str(values["tracker_config"]), cameras=cameras, class_names=classes.names,
        world_frame=str(values["frames.world"]), ego_frame=str(values["frames.ego"]),
        topics={k.split(".", 1)[1]: str(v) for k, v in values.items() if k.startswith("topics.")},
        sync_tolerance=float(values["buffer.sync_tolerance"]), async_window=float(values["buffer.async_window"]),
        max_latency=float(values["buffer.max_latency"]), reset_jump=float(values["buffer.reset_jump"]),
        pose_max_extrapolation=float(values["pose.max_extrapolation"]),
        poll_period=float(values["poll_period"]), diagnostics_period=float(values["diagnostics_period"]),
        log_throttle=float(values["log_throttle"]), input_depth=int(values["qos.input_depth"]),
        input_reliability=str(values["qos.input_reliability"]), pose_depth=int(values["qos.pose_depth"]),
        camera_info_durability=str(values["qos.camera_info_durability"]),
        extrinsics={cam: _extrinsics_param(cam, v) for cam, v in (extrinsics or {}).items()})


def _require(ok: bool, name: str, what: str, value: Any) -> None:
    if not ok:
        raise SettingsError(f"{name}: {what}, got {value!r}")


def _extrinsics_param(camera: str, values: Sequence[float]) -> np.ndarray:
    v = [float(x) for x in values]
    if len(v) != 7:
        raise SettingsError(f"extrinsics.{camera}: expected [x, y, z, qx, qy, qz, qw], got {len(v)} numbers")
    try:
        return pose_matrix(v[:3], v[3:], f"extrinsics.{camera}")
    except DecodeError as exc:
        raise SettingsError(str(exc)) from exc


def load_tracker_config(name: str) -> TrackerConfig:
    """'' -> the packaged nuscenes.yaml; a plain file name -> config/<name>; anything else -> a path."""
    if not name:
        return default_config()
    if Path(name).name == name and not Path(name).exists():
        try:
            return load_config(config_path(name))
        except FileNotFoundError as exc:
            raise ConfigError(f"tracker_config: {exc}") from exc
    return load_config(name)


@dataclass(frozen=True)
class Inbound:
    """A decoded detection message as buffered: what TickBuilder needs plus the wall-clock arrival."""

    dets: Detections3D | Detections2D
    frame_id: str
    wall: float


def _newest_wall(raw: RawTick) -> float:
    walls = [payload.wall for _, payload in raw.cameras.values()]
    if raw.lidar is not None:
        walls.append(raw.lidar.wall)
    return max(walls)


class FusionPolyNode(Node):
    """rclpy node running Fusion-Poly over separate LiDAR and per-camera detection topics."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(node_kwargs.pop("node_name", NODE_NAME), **node_kwargs)
        self.settings = self._declare_settings()
        s = self.settings
        self.types = get_msg_types("rclpy")
        self.classes = ClassMap(s.class_names)
        self.tracker = FusionPolyTracker(load_tracker_config(s.tracker_config))
        self.buffer = TimestampBuffer(s.cameras, s.sync_tolerance, s.async_window, s.max_latency,
                                      use_async=self.tracker.cfg.switches.use_async, reset_jump=s.reset_jump)
        self.poses = PoseBuffer(max_extrapolation=s.pose_max_extrapolation)
        self.registry = CameraRegistry()
        for cam, matrix in s.extrinsics.items():
            self.registry.set_extrinsics(cam, matrix)
        self.builder = TickBuilder(self.poses, self.registry, s.world_frame, s.ego_frame)
        self.markers = MarkerPublisherState(self.types)
        self.drops: Counter = Counter()
        self.events: Counter = Counter()
        self.tracker_totals: Counter = Counter()
        self.latency = LatencyWindow()
        self.meters: dict[str, RateMeter] = {}
        self.throttle = LogThrottle(s.log_throttle)
        self.last_tracks = Tracks.empty()
        self._ready: deque[tuple[RawTick, float, float]] = deque()
        self._pose_newest = -np.inf
        self._pose_jumps = 0
        self._previous_drops: dict[str, int] = {}
        self._create_io()
        self.get_logger().info(
            f"tracking {len(s.cameras)} cameras ({', '.join(s.cameras)}), config {self.tracker.cfg.source}, "
            f"sync_tolerance {s.sync_tolerance} s, max_latency {s.max_latency} s")

    # ------------------------------------------------------------------ parameters
    def _declare_settings(self) -> NodeSettings:
        values = {}
        for name, default, description in PARAMETERS:
            desc = ParameterDescriptor(name=name, description=description, read_only=True)
            values[name] = self.declare_parameter(name, default, desc).value
        extrinsics = {}
        for cam in values["cameras"]:
            desc = ParameterDescriptor(
                name=f"extrinsics.{cam}", read_only=True,
                description="T_ego<-camera as [x, y, z, qx, qy, qz, qw]; unset = from the extrinsics topic")
            value = self.declare_parameter(f"extrinsics.{cam}", Parameter.Type.DOUBLE_ARRAY, desc).value
            if value is not None:
                extrinsics[cam] = value
        return settings_from_values(values, extrinsics)

    # ------------------------------------------------------------------ subscriptions and publishers
    def _create_io(self) -> None:
        s = self.settings
        inputs = _qos(s.input_reliability, "volatile", s.input_depth)
        latched = _qos("reliable", "transient_local", 5)
        self._subscribe(PointCloud2, s.topics["detections_3d"], inputs, self._on_lidar)
        self._subscribe(Odometry, s.topics["ego_pose"], _qos(s.input_reliability, "volatile", s.pose_depth),
                        self._on_odometry)
        for cam in s.cameras:
            self._subscribe(PointCloud2, s.camera_topic("detections_2d", cam), inputs,
                            lambda msg, cam=cam: self._on_camera(cam, msg))
            self._subscribe(CameraInfo, s.camera_topic("camera_info", cam),
                            _qos("reliable", s.camera_info_durability, 5),
                            lambda msg, cam=cam: self._on_camera_info(cam, msg))
            if cam not in s.extrinsics:
                self._subscribe(TransformStamped, s.camera_topic("extrinsics", cam), latched,
                                lambda msg, cam=cam: self._on_extrinsics(cam, msg))
        outputs = _qos("reliable", "volatile", 10)
        self.tracks_pub = self.create_publisher(PointCloud2, default_topics.TRACKS, outputs)
        self.markers_pub = self.create_publisher(MarkerArray, default_topics.MARKERS, outputs)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", outputs)
        self.vision_pub = None
        if has_vision_msgs(self.types):          # a full ROS install: also offer vision_msgs/Detection3DArray
            self.vision_pub = self.create_publisher(self.types.get("vision_msgs/msg/Detection3DArray"),
                                                    default_topics.TRACKS_VISION, outputs)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(s.poll_period, self._guard("timer", self._on_timer), clock=steady)
        self.create_timer(s.diagnostics_period, self._guard("diagnostics", self.publish_diagnostics), clock=steady)

    def _subscribe(self, msg_type: type, topic: str, qos: Any, callback: Callable[[Any], None]) -> None:
        meter = self.meters.setdefault(self.resolve_topic_name(topic), RateMeter())

        def on_message(msg: Any) -> None:
            meter.tick(time.monotonic())
            callback(msg)

        self.create_subscription(msg_type, topic, self._guard(topic, on_message), qos)

    def _guard(self, where: str, fn: Callable[..., None]) -> Callable[..., None]:
        """Callbacks never raise: an unexpected exception is counted, logged (throttled) and swallowed."""
        def guarded(*args: Any) -> None:
            try:
                fn(*args)
            except Exception as exc:  # noqa: BLE001 - the node must survive any input
                self._bad(f"internal_error.{where}", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}",
                          error=True)
        return guarded

    # ------------------------------------------------------------------ input callbacks
    def _on_lidar(self, msg: Any) -> None:
        wall = time.perf_counter()
        try:
            decoded = decode_detections3d(msg, self.classes)
        except DecodeError as exc:
            return self._bad("lidar.decode_error", str(exc))
        self._count_rows("lidar", decoded.dropped, decoded.stamp)
        self._push(LIDAR, decoded.stamp, Inbound(decoded.dets, decoded.frame_id, wall), wall)

    def _on_camera(self, cam: str, msg: Any) -> None:
        wall = time.perf_counter()
        try:
            decoded = decode_detections2d(msg, self.classes)
        except DecodeError as exc:
            return self._bad(f"camera.{cam}.decode_error", str(exc))
        self._count_rows(f"camera.{cam}", decoded.dropped, decoded.stamp)
        self._push(cam, decoded.stamp, Inbound(decoded.dets, decoded.frame_id, wall), wall)

    def _on_camera_info(self, cam: str, msg: Any) -> None:
        try:
            calib = decode_camera_info(msg)
        except DecodeError as exc:
            return self._bad(f"camera_info.{cam}.invalid", str(exc))
        self.registry.set_intrinsics(cam, calib.K, calib.width, calib.height, calib.frame_id)

    def _on_extrinsics(self, cam: str, msg: Any) -> None:
        try:
            ext = decode_extrinsics(msg)
        except DecodeError as exc:
            return self._bad(f"extrinsics.{cam}.invalid", str(exc))
        if ext.parent_frame.lstrip("/") != self.settings.ego_frame.lstrip("/"):
            return self._bad(f"extrinsics.{cam}.wrong_parent",
                             f"extrinsics of {cam}: parent frame {ext.parent_frame!r}, "
                             f"expected the ego frame {self.settings.ego_frame!r}")
        self.registry.set_extrinsics(cam, ext.matrix)

    def _on_odometry(self, msg: Any) -> None:
        wall = time.perf_counter()
        try:
            pose = decode_odometry(msg)
        except DecodeError as exc:
            return self._bad("odometry.invalid", str(exc))
        world = self.settings.world_frame.lstrip("/")
        if pose.frame_id and pose.frame_id.lstrip("/") != world:
            return self._bad("odometry.wrong_frame", f"odometry in frame {pose.frame_id!r}, expected {world!r}")
        if not self.poses.add(pose.stamp, pose.matrix):
            return self._bad("odometry.invalid", f"odometry at {pose.stamp:.3f}: non-finite pose")
        jumps = self.poses.stats["jumps"]
        if jumps != self._pose_jumps or pose.stamp > self._pose_newest:
            self._pose_newest, self._pose_jumps = pose.stamp, jumps
        self._drain_ready(wall)

    # ------------------------------------------------------------------ buffer -> ticks
    def _push(self, source: str, stamp: float, payload: Inbound, wall: float) -> None:
        before = self.buffer.stats
        if not self.buffer.push(source, stamp, payload, arrival=self._now()):
            after = self.buffer.stats
            reasons = [k for k in BUFFER_DROPS if after[k] > before[k]] or ["dropped"]
            self._log_drop(f"buffer.{reasons[0]}", f"{source} message at {stamp:.3f} dropped ({reasons[0]})")
            return
        self._collect(self.buffer.poll(self._now()), wall)

    def _on_timer(self) -> None:
        for raw in self.buffer.poll(self._now()):
            self._ready.append((raw, _newest_wall(raw), self._now()))
        self._drain_ready(None)

    def _collect(self, raws: list[RawTick], release_wall: float) -> None:
        now = self._now()
        self._ready.extend((raw, release_wall, now) for raw in raws)
        self._drain_ready(None)

    def _drain_ready(self, trigger_wall: float | None) -> None:
        """Process emitted ticks in order once the ego pose covers them (or they waited max_latency)."""
        while self._ready:
            raw, release_wall, emitted = self._ready[0]
            if not self._pose_covers(raw) and self._now() - emitted < self.settings.max_latency:
                return
            self._ready.popleft()
            self._process(raw, release_wall if trigger_wall is None else max(release_wall, trigger_wall))

    def _pose_covers(self, raw: RawTick) -> bool:
        needed = [stamp for stamp, _ in raw.cameras.values()]
        if raw.sync and raw.lidar.frame_id.lstrip("/") == self.settings.ego_frame.lstrip("/"):
            needed.append(raw.stamp)
        return not needed or self._pose_newest >= max(needed)

    def _process(self, raw: RawTick, release_wall: float) -> None:
        if raw.reset_before:
            self.get_logger().warning(f"input stamps jumped back in time (bag looped?) to {raw.stamp:.3f}: "
                                      "tracker reset")
            self._reset_tracker()
        before = self.builder.stats
        tick = self.builder.build(raw)
        self._log_builder_drops(before, raw)
        if tick is None:
            return
        try:
            tracks = self.tracker.step(tick)
        except Exception as exc:  # noqa: BLE001 - keep running; the state may be inconsistent, so reset it
            self._bad("tracker_error", f"tracker step at {tick.stamp:.3f} failed ({exc}); tracker reset\n"
                      f"{traceback.format_exc()}", error=True)
            self._reset_tracker()
            return
        self._log_camera_states()
        self.tracks_pub.publish(encode_tracks(tracks, tick.stamp, self.settings.world_frame, self.types,
                                              self.classes))
        self.latency.add(time.perf_counter() - release_wall)
        self.events["sync_ticks" if tick.sync else "async_ticks"] += 1
        self.last_tracks = tracks
        if self.vision_pub is not None and self.vision_pub.get_subscription_count():
            self.vision_pub.publish(encode_tracks_detection3d_array(tracks, tick.stamp, self.settings.world_frame,
                                                                    self.types))
        self._publish_markers(tracks, tick.stamp)

    def _log_camera_states(self) -> None:
        """Log every camera-health state change once (ok / correcting / excluded)."""
        health = self.tracker.health
        while health.changes:
            cam, old, new = health.changes.popleft()
            h = health.report()[cam]
            text = (f"camera {cam}: {old} -> {new} (reprojection {h['reprojection_px']:.1f} px, correction "
                    f"{h['correction_deg']:.2f} deg, {h['pairs']} pairs, match rate {h['match_rate']:.2f})")
            if new == "excluded":          # separate call sites: rclpy fixes the severity per call site
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)

    def _publish_markers(self, tracks: Tracks, stamp: float) -> None:
        if self.markers_pub.get_subscription_count() == 0:
            self.markers.reset()            # a later subscriber first gets a DELETEALL, then the full set
            return
        self.markers_pub.publish(self.markers.build(tracks, stamp, self.settings.world_frame))

    def _reset_tracker(self) -> None:
        self.tracker_totals.update(self.tracker.stats)
        self.tracker.reset()
        self.markers.reset()
        self.events["tracker_resets"] += 1

    def flush(self) -> None:
        """Emit and process everything still buffered (end of input; used by tests and benchmarks)."""
        raws = self.buffer.flush()
        self._ready.extend((raw, _newest_wall(raw), -np.inf) for raw in raws)
        self._drain_ready(None)

    # ------------------------------------------------------------------ bad input
    def _count_rows(self, source: str, dropped: dict[str, int], stamp: float) -> None:
        for reason, n in dropped.items():
            self.drops[f"{source}.rows.{reason}"] += n
            self._log_drop(f"{source}.rows.{reason}", f"{source} message at {stamp:.3f}: {n} rows dropped ({reason})")

    def _log_builder_drops(self, before: dict[str, Any], raw: RawTick) -> None:
        old, new = flatten_counts("", before), flatten_counts("", self.builder.stats)
        for key in (k for k, v in new.items() if v > old.get(k, 0) and not k.endswith("_built")):
            self._log_drop(f"tick.{key}", f"tick at {raw.stamp:.3f}: {key.replace('.', ' of ')}")

    def _bad(self, key: str, text: str, error: bool = False) -> None:
        self.drops[key] += 1
        self._log_drop(key, text, error=error)

    def _log_drop(self, key: str, text: str, error: bool = False) -> None:
        """Log (throttled per key) a drop that is already counted."""
        suppressed = self.throttle.allow(key, time.monotonic())
        if suppressed is None:
            return
        more = f" (+{suppressed} similar since last report)" if suppressed else ""
        logger = self.get_logger()
        (logger.error if error else logger.warning)(f"{text}{more}")

    # ------------------------------------------------------------------ diagnostics
    def diagnostics(self) -> list[StatusEntry]:
        """Inputs, drops by reason, ticks/latency/tracks, and one status per camera the health estimator saw."""
        drops = self.drop_counts()
        entries = [
            input_status(f"{self.get_name()}: inputs", self.meters, time.monotonic(), stale_after=2.0),
            drop_status(f"{self.get_name()}: drops", drops, self._previous_drops),
            tick_status(f"{self.get_name()}: ticks", dict(self.events), self.latency, len(self.last_tracks),
                        extra=[("live_tracks", len(self.tracker.tracks)), *sorted(
                            flatten_counts("tracker", self.tracker_totals + self.tracker.stats).items())]),
        ]
        entries += camera_statuses(self.get_name(), self.tracker.health.report())
        if drops.get("tracker_error", 0) or any(k.startswith("internal_error") for k in drops):
            entries[1].level = ERROR
        self._previous_drops = drops
        return entries

    def drop_counts(self) -> dict[str, int]:
        """Every drop counter by reason: decoding, rows, calibration, buffer, tick building, poses."""
        out = dict(self.drops)
        b = self.buffer.stats
        out.update({f"buffer.{k}": int(b[k]) for k in BUFFER_DROPS})
        out.update(flatten_counts("buffer.missing_camera", b["missing_camera"]))
        out.update(flatten_counts("buffer.late_by_source", b["late_by_source"]))
        out.update({k: v for k, v in flatten_counts("tick", self.builder.stats).items() if not k.endswith("_built")})
        out["pose.rejected"] = int(self.poses.stats["rejected"])
        return out

    def publish_diagnostics(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        for e in self.diagnostics():
            msg.status.append(DiagnosticStatus(
                level=bytes([e.level]), name=e.name, message=e.message, hardware_id=self.get_fully_qualified_name(),
                values=[KeyValue(key=k, value=v) for k, v in e.values.items()]))
        self.diagnostics_pub.publish(msg)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9


def _qos(reliability: str, durability: str, depth: int) -> Any:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if durability == "transient_local" else DurabilityPolicy.VOLATILE)


def main(args: Sequence[str] | None = None) -> int:
    """Console script `fusion_poly_node`: spin the node in a SingleThreadedExecutor until Ctrl-C."""
    rclpy.init(args=args)
    node, executor = None, SingleThreadedExecutor()
    try:
        node = FusionPolyNode()
        executor.add_node(node)
        executor.spin()
    except (SettingsError, ConfigError) as exc:
        print(f"fusion_poly_node: error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
