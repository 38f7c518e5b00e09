"""The `fusion_poly` ROS 2 node: LiDAR 3D detections + one 2D-detection topic per camera -> tracks.

Inputs (sensor-data QoS unless noted): the 3D detection table, per camera its 2D detection table, CameraInfo
(reliable, transient local by default) and extrinsics TransformStamped (reliable, transient local, or the
`extrinsics.<camera>` parameter), and the ego Odometry. The callbacks decode each message and queue it
(fusion_poly_ros.intake); once every subscription is drained, the queued messages go in arrival order to the
Pipeline (fusion_poly_ros.pipeline, shared with bag replay) with the node clock at their DDS reception as
arrival time: timestamp buffer, pose wait, tick building and the tracker. Parameters:
fusion_poly_ros.node_settings. Every tick publishes `~/tracks` (track table) and `~/markers` (MarkerArray;
reliable QoS). /diagnostics at 1 Hz.
See docs/node.md.
"""
from __future__ import annotations

from fusion_poly_ros.threads import single_thread_env

single_thread_env()     # one BLAS thread (an explicit setting wins); must run before numpy loads

import gc  # noqa: E402
import inspect  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402  (imports after the environment set-up above)
import threading  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from typing import Any, Callable, Sequence  # noqa: E402

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import TransformStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rcl_interfaces.msg import ParameterDescriptor  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup  # noqa: E402
from rclpy.executors import ExternalShutdownException  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.exceptions import InvalidHandle  # noqa: E402
from rclpy.impl.implementation_singleton import rclpy_implementation  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from sensor_msgs.msg import CameraInfo, PointCloud2  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from msg_adapters import topics as default_topics  # noqa: E402
from msg_adapters.backend import get_msg_types  # noqa: E402
from msg_adapters.calib import decode_camera_info, decode_extrinsics, decode_odometry  # noqa: E402
from msg_adapters.classes import ClassMap  # noqa: E402
from msg_adapters.detections import decode_detections2d, decode_detections3d  # noqa: E402
from msg_adapters.diagnostics import Status, encode_diagnostics_cdr  # noqa: E402
from msg_adapters.errors import DecodeError  # noqa: E402
from msg_adapters.markers import MarkerPublisherState  # noqa: E402
from msg_adapters.tracks import encode_tracks_cdr  # noqa: E402
from msg_adapters.vision import encode_tracks_detection3d_array, has_vision_msgs  # noqa: E402

from fusion_poly_ros.bags.layout import GT_TOPIC, SAMPLE_TOKEN_TOPIC  # noqa: E402
from fusion_poly_ros.core.config import ConfigError  # noqa: E402
from fusion_poly_ros.core.types import Tracks  # noqa: E402
from fusion_poly_ros.intake import IntakeQueue, Queued  # noqa: E402
from fusion_poly_ros.node_diagnostics import (ERROR, WARN, LatencyWindow, LogThrottle, Periodic,  # noqa: E402
                                              RateMeter, StatusEntry, camera_statuses, drop_status, flatten_counts, fmt,
                                              input_status, tick_status)
from fusion_poly_ros.node_guard import (ERROR as LOG_ERROR, INFO as LOG_INFO, WARN as LOG_WARN,  # noqa: E402
                                        TickWatch, log_safely)
from fusion_poly_ros.node_settings import PARAMETERS, NodeSettings, SettingsError, settings_from_values  # noqa: E402
from fusion_poly_ros.pipeline import Pipeline, TrackedTick, decode_error_key, load_tracker_config  # noqa: E402

NODE_NAME = "fusion_poly"
CALIBRATION_DEPTH = 5           # history of the camera_info and extrinsics subscriptions
STOP_POLL = 0.1                 # s: the spin loop looks at the stop flag at least this often


RCLError = rclpy_implementation.RCLError

# what rclpy reads to decide that a subscription callback takes (message, message info)
_WITH_INFO = inspect.Signature([inspect.Parameter(name, inspect.Parameter.POSITIONAL_OR_KEYWORD)
                                for name in ("msg", "info")])


# a queued message's work: decode, then the pipeline, given the arrival as node clock and perf_counter
Handler = Callable[[Any, float, float], list[TrackedTick]]


class FusionPolyNode(Node):
    """rclpy node running Fusion-Poly over separate LiDAR and per-camera detection topics."""

    def __init__(self, diagnostics_thread: bool = False, **node_kwargs: Any) -> None:
        """`diagnostics_thread`: publish /diagnostics from a thread of its own instead of an executor timer (for
        a single-threaded executor, so that they keep coming while a tick runs)."""
        super().__init__(node_kwargs.pop("node_name", NODE_NAME), **node_kwargs)
        self.settings = self._declare_settings()
        s = self.settings
        self.types = get_msg_types("rclpy")
        self.classes = ClassMap(s.class_names)
        self.markers = MarkerPublisherState(self.types)
        self.pipeline = Pipeline(load_tracker_config(s.tracker_config), s.pipeline(), report=self._report,
                                 on_reset=self.markers.reset)
        self.latency = LatencyWindow()
        self.meters: dict[str, RateMeter] = {}
        self.throttle = LogThrottle(s.log_throttle)
        self.last_tracks = Tracks.empty()
        self._previous_drops: dict[str, int] = {}
        self.watch = TickWatch(s.tick_budget)
        self._busy = threading.Lock()             # held by every input and timer callback, not by /diagnostics
        self._last_entries: list[StatusEntry] = []
        self._overruns_reported = 0
        self.intake = IntakeQueue()
        self.pump_budget = s.poll_period          # s of queued work per pump before the executor serves again
        self._diagnostics_thread: Periodic | None = None
        self._create_io(diagnostics_thread)
        self.get_logger().info(
            f"tracking {len(s.cameras)} cameras ({', '.join(s.cameras)}), config {self.pipeline.tracker.cfg.source}, "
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
    def _create_io(self, diagnostics_thread: bool) -> None:
        s = self.settings
        inputs = _qos(s.input_reliability, "volatile", s.input_depth)
        latched = _qos("reliable", "transient_local", CALIBRATION_DEPTH)
        # _pump again, as an executor task, after it stopped at its time budget with work left (or an exception)
        self._pump_again = self._guard("intake", self._pump_task)
        self._pump_pending = False
        self._takers: list[tuple[Any, Callable[..., None], int]] = []    # (subscription, intake, depth)
        det3d_type, det2d_type = self._detection_types()
        tables = s.input_format == "table"         # taken raw: decoded from their CDR bytes (msg_adapters.cdr)
        self._subscribe(det3d_type, s.topics["detections_3d"], inputs, "lidar", self._on_lidar, raw=tables,
                        sweep=True)
        self._subscribe(Odometry, s.topics["ego_pose"], _qos(s.input_reliability, "volatile", s.pose_depth),
                        "odometry", self._on_odometry, raw=True, depth=s.pose_depth, sweep=True)
        for cam in s.cameras:
            self._subscribe(det2d_type, s.camera_topic("detections_2d", cam), inputs, f"camera.{cam}",
                            lambda msg, now, wall, cam=cam: self._on_camera(cam, msg, now, wall), raw=tables,
                            sweep=True)
            self._subscribe(CameraInfo, s.camera_topic("camera_info", cam),
                            _qos("reliable", s.camera_info_durability, CALIBRATION_DEPTH), f"camera_info.{cam}",
                            lambda msg, now, wall, cam=cam: self._on_camera_info(cam, msg), depth=CALIBRATION_DEPTH)
            if cam not in s.extrinsics:
                self._subscribe(TransformStamped, s.camera_topic("extrinsics", cam), latched, f"extrinsics.{cam}",
                                lambda msg, now, wall, cam=cam: self._on_extrinsics(cam, msg), depth=CALIBRATION_DEPTH)
        outputs = _qos("reliable", "volatile", 10)
        self.tracks_pub = self.create_publisher(PointCloud2, default_topics.TRACKS, outputs)
        self.markers_pub = self.create_publisher(MarkerArray, default_topics.MARKERS, outputs)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", outputs)
        self.vision_pub = None
        if has_vision_msgs(self.types):          # a full ROS install: also offer vision_msgs/Detection3DArray
            self.vision_pub = self.create_publisher(self.types.get("vision_msgs/msg/Detection3DArray"),
                                                    default_topics.TRACKS_VISION, outputs)
        # bag-only topics, subscribed so that players waiting for subscribers (play --wait-for-subscribers) start
        for topic, msg_type in ((SAMPLE_TOKEN_TOPIC, String), (GT_TOPIC, PointCloud2)):
            self._subscribe(msg_type, topic, inputs, "", None, raw=True)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(s.poll_period, self._guard("timer", self._on_timer), clock=steady)
        diagnostics = self._guard("diagnostics", self.publish_diagnostics, busy=False)
        if diagnostics_thread:
            self._diagnostics_thread = Periodic(s.diagnostics_period, diagnostics, "diagnostics")
        else:       # its own callback group: with a multi-threaded executor they keep coming while a tick runs
            self.create_timer(s.diagnostics_period, diagnostics, clock=steady,
                              callback_group=MutuallyExclusiveCallbackGroup())

    def _detection_types(self) -> tuple[type, type]:
        """Message types of the 3D and 2D detection subscriptions (the input_format parameter)."""
        if self.settings.input_format == "table":
            return PointCloud2, PointCloud2
        if not has_vision_msgs(self.types):
            raise SettingsError("input_format: vision_msgs needs the vision_msgs package, which is not importable")
        return (self.types.get("vision_msgs/msg/Detection3DArray"),
                self.types.get("vision_msgs/msg/Detection2DArray"))

    def _subscribe(self, msg_type: type, topic: str, qos: Any, source: str, handler: Handler | None,
                   raw: bool = False, depth: int | None = None, sweep: bool = False) -> None:
        """Count each message, queue `handler(msg, now, wall)` (decode, then the pipeline) for the pump under
        `source` (at most `depth` waiting, default qos.input_depth; no handler: count only); `sweep`: the pump
        takes this topic's waiting messages (the streams: detections and odometry). The subscription's
        callback is `(msg, info=None)`: rclpy passes the message info (the DDS reception time) since its
        signature says `info` is required (its EventsExecutor as one `(msg, info)` tuple); a direct call (tests) may
        leave it out, and the arrival is then now."""
        meter = self.meters.setdefault(self.resolve_topic_name(topic), RateMeter())
        depth = self.settings.input_depth if depth is None else depth

        def on_message(msg: Any, info: Any) -> None:
            meter.tick(time.monotonic())
            if handler is not None:
                self._queue(source, depth, self._arrival(info), lambda now, wall: handler(msg, now, wall))

        guarded = self._guard(topic, lambda msg, info: (on_message(msg, info), self._pump()))

        def on_subscription(msg: Any, info: Any = None) -> None:
            if info is None and type(msg) is tuple:     # rclpy's EventsExecutor passes take_message's (msg, info)
                msg, info = msg
            guarded(msg, info)

        on_subscription.__signature__ = _WITH_INFO          # type: ignore[attr-defined]
        sub = self.create_subscription(msg_type, topic, on_subscription, qos, raw=raw)
        if sweep:       # the pump's way in: errors counted like the callback's, without the lock (the pump holds it)
            self._takers.append((sub, self._guard(topic, on_message, busy=False), depth))

    def _arrival(self, info: Any) -> tuple[int, float, float]:
        """Arrival key (DDS reception time, ns) and the node clock and perf_counter at that time."""
        now_ns, wall, now = time.time_ns(), time.perf_counter(), self._now()
        received = int(info.get("received_timestamp", 0) or 0) if isinstance(info, dict) else 0
        if not 0 < received <= now_ns:          # not supported by the middleware, or a clock step
            received = now_ns
        age = (now_ns - received) * 1e-9
        return received, now - age, wall - age

    def _guard(self, where: str, fn: Callable[..., None], busy: bool = True) -> Callable[..., None]:
        """Callbacks never raise: an unexpected exception is counted, logged (throttled) and swallowed; and
        should counting or logging it fail too, that is swallowed as well (on stderr if at all possible).
        A `busy` callback (inputs, the poll timer) holds the node's state lock and is timed against the budget."""
        def guarded(*args: Any) -> None:
            if busy:
                with self._busy:
                    self.watch.start()
                    try:
                        run(*args)
                    finally:
                        self.watch.stop()
            else:
                run(*args)

        def run(*args: Any) -> None:
            try:
                fn(*args)
            except Exception as exc:  # noqa: BLE001 - the node must survive any input
                if isinstance(exc, (InvalidHandle, RCLError)) and not self.context.ok():
                    return                  # an entity destroyed or the context shut down under it: shutting down
                try:
                    self._bad(f"internal_error.{where}", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}",
                              error=True)
                except Exception as inner:  # noqa: BLE001 - the guard itself must never take the node down
                    log_safely(None, LOG_ERROR, f"{where}: {exc!r}; counting it failed: {inner!r}")   # to stderr
        return guarded

    # ------------------------------------------------------------------ queued handlers: decode, then the pipeline
    def _on_lidar(self, msg: Any, now: float, wall: float) -> list[TrackedTick]:
        try:
            decoded = decode_detections3d(msg, self.classes)
        except DecodeError as exc:
            self._bad(decode_error_key("lidar"), str(exc))
            return []
        return self.pipeline.lidar(decoded, now, wall)

    def _on_camera(self, cam: str, msg: Any, now: float, wall: float) -> list[TrackedTick]:
        try:
            decoded = decode_detections2d(msg, self.classes)
        except DecodeError as exc:
            self._bad(decode_error_key("detections_2d", cam), str(exc))
            return []
        return self.pipeline.camera(cam, decoded, now, wall)

    def _on_camera_info(self, cam: str, msg: Any) -> list[TrackedTick]:
        try:
            self.pipeline.camera_info(cam, decode_camera_info(msg))
        except DecodeError as exc:
            self._bad(decode_error_key("camera_info", cam), str(exc))
        return []

    def _on_extrinsics(self, cam: str, msg: Any) -> list[TrackedTick]:
        try:
            self.pipeline.extrinsics(cam, decode_extrinsics(msg))
        except DecodeError as exc:
            self._bad(decode_error_key("extrinsics", cam), str(exc))
        return []

    def _on_odometry(self, msg: Any, now: float, wall: float) -> list[TrackedTick]:
        try:
            pose = decode_odometry(msg)
        except DecodeError as exc:
            self._bad(decode_error_key("odometry"), str(exc))
            return []
        return self.pipeline.odometry(pose, now, wall)

    def _queue(self, source: str, depth: int, arrival: tuple[int, float, float],
               work: Callable[[float, float], list[TrackedTick]]) -> None:
        """Queue work for the pump; a source over `depth` loses its oldest (counted)."""
        if self.intake.put(source, depth, Queued(*arrival, work)) is not None:
            self._bad(f"{source}.queue_overflow", f"{source}: more than {depth} messages waiting for the node; "
                      "the oldest dropped")

    # ------------------------------------------------------------------ the pump: DDS queues -> intake -> pipeline
    def _pump(self) -> None:
        """Take every message waiting in the streams' DDS queues, then process the queued ones in arrival order
        (whatever arrives meanwhile is later than all of them) until the intake is empty (then expire ticks by
        the node clock) or about `pump_budget` (`poll_period`) has passed; the executor then serves the
        subscriptions first and a task pumps again. Every input callback and that task run this."""
        end = time.perf_counter() + self.pump_budget
        try:
            self._take_waiting()
            while (item := self.intake.pop()) is not None:
                self._process(item)
                if time.perf_counter() >= end or not self.context.ok():
                    return
            self._publish(self.pipeline.poll(self._now()))
        finally:
            if len(self.intake):
                self._wake_up()

    def _wake_up(self) -> None:
        """Have the executor pump again once it has served what is ready (not at all without an executor:
        then the next callback or the poll timer pumps)."""
        executor = self.executor
        if self._pump_pending or executor is None or not self.context.ok():
            return
        self._pump_pending = True
        executor.create_task(self._pump_again)

    def _pump_task(self) -> None:
        self._pump_pending = False
        self._pump()

    def _on_timer(self) -> None:
        if len(self.intake):
            return self._pump()
        self._publish(self.pipeline.poll(self._now()))

    def _take_waiting(self) -> None:
        """Every message waiting in a subscription's DDS queue, decoded and queued (at most its depth per call)."""
        for sub, intake, depth in self._takers:
            try:
                with sub.handle:
                    for _ in range(max(1, depth)):
                        taken = sub.handle.take_message(sub.msg_type, sub.raw)
                        if taken is None:
                            break
                        intake(*taken)
            except InvalidHandle:           # destroyed while shutting down
                continue

    def _process(self, item: Queued) -> None:
        self._publish(item.work(item.now, item.wall))

    def process_queued(self) -> None:
        """Process every queued message now (for flush and tests)."""
        while (item := self.intake.pop()) is not None:
            self._process(item)

    def flush(self) -> None:
        """Process every queued message, then emit and process everything still buffered (end of input; used
        by tests and benchmarks)."""
        self.process_queued()
        self._publish(self.pipeline.flush())

    # ------------------------------------------------------------------ outputs
    def _publish(self, done: list[TrackedTick]) -> None:
        """Publish each tick's tracks, then run the tracker's deferred work (camera health's observation: off
        the latency path) and log the camera states that changed."""
        for t in done:
            stamp, tracks = t.tick.stamp, t.tracks
            self.tracks_pub.publish(encode_tracks_cdr(tracks, stamp, self.settings.world_frame, self.classes))
            self.latency.add(time.perf_counter() - t.release_wall)
            self.last_tracks = tracks
            if self.vision_pub is not None and self.vision_pub.get_subscription_count():
                self.vision_pub.publish(encode_tracks_detection3d_array(tracks, stamp, self.settings.world_frame,
                                                                        self.types))
            self._publish_markers(tracks, stamp)
        if done:
            self.pipeline.settle()
            self._log_camera_states()

    def _log_camera_states(self) -> None:
        """Log every camera-health state change once (ok / correcting / excluded)."""
        health = self.pipeline.tracker.health
        while health.changes:
            cam, old, new = health.changes.popleft()
            h = health.report()[cam]
            text = (f"camera {cam}: {old} -> {new} (reprojection {h['reprojection_px']:.1f} px, correction "
                    f"{h['correction_deg']:.2f} deg, {h['pairs']} pairs, match rate {h['match_rate']:.2f})")
            log_safely(self.get_logger(), LOG_WARN if new == "excluded" else LOG_INFO, text)

    def _publish_markers(self, tracks: Tracks, stamp: float) -> None:
        if self.markers_pub.get_subscription_count() == 0:
            self.markers.reset()            # a later subscriber first gets a DELETEALL, then the full set
            return
        self.markers_pub.publish(self.markers.build(tracks, stamp, self.settings.world_frame))

    # ------------------------------------------------------------------ bad input
    def _bad(self, key: str, text: str, error: bool = False) -> None:
        self.pipeline.drop(key, text, error)

    def _report(self, key: str, text: str, error: bool) -> None:
        """The pipeline's report hook: log (throttled per key) a drop or event it has counted."""
        self._log_drop(key, text, error=error)

    def _log_drop(self, key: str, text: str, error: bool = False) -> None:
        """Log (throttled per key) a drop that is already counted."""
        suppressed = self.throttle.allow(key, time.monotonic())
        if suppressed is None:
            return
        more = f" (+{suppressed} similar since last report)" if suppressed else ""
        log_safely(self.get_logger(), LOG_ERROR if error else LOG_WARN, f"{text}{more}")

    # ------------------------------------------------------------------ diagnostics
    def diagnostics(self) -> list[StatusEntry]:
        """Inputs, drops by reason, ticks/latency/tracks, and one status per camera the health estimator saw."""
        drops = self.drop_counts()
        p = self.pipeline
        entries = [
            input_status(f"{self.get_name()}: inputs", self.meters, time.monotonic(), stale_after=2.0),
            drop_status(f"{self.get_name()}: drops", drops, self._previous_drops),
            tick_status(f"{self.get_name()}: ticks", dict(p.events), self.latency, len(self.last_tracks),
                        extra=[("live_tracks", len(p.tracker.tracks)), ("buffer_accepted", p.buffer.stats["accepted"]),
                               ("poses_added", p.poses.stats["added"]), ("queued", len(self.intake)), *sorted(
                            flatten_counts("tracker", p.tracker_stats()).items())]),
            *camera_statuses(self.get_name(), p.tracker.health.report()),
        ]
        if drops.get("tracker_error", 0) or any(k.startswith("internal_error") for k in drops):
            entries[1].level = ERROR
        self._previous_drops = drops
        return entries

    def drop_counts(self) -> dict[str, int]:
        """Every drop counter by reason (the pipeline's ledger)."""
        return self.pipeline.drop_counts()

    def publish_diagnostics(self) -> None:
        """Publish /diagnostics; while a callback holds the state (a long tick), the last statuses with the
        running tick's time instead of waiting for it."""
        if self._busy.acquire(blocking=False):
            try:
                self._last_entries = self.diagnostics()
            finally:
                self._busy.release()
        entries = [StatusEntry(e.name, e.level, e.message, dict(e.values)) for e in self._last_entries]
        self._add_watch(entries)
        hardware_id = self.get_fully_qualified_name()
        self.diagnostics_pub.publish(encode_diagnostics_cdr(
            *self.get_clock().now().seconds_nanoseconds(),
            [Status(e.level, e.name, e.message, hardware_id, e.values) for e in entries]))

    def _add_watch(self, entries: list[StatusEntry]) -> None:
        """Tick budget figures into the ticks status; WARN while a tick runs over budget or overran since the
        last report."""
        snap = self.watch.snapshot()
        ticks = next((e for e in entries if e.name.endswith(": ticks")), None)
        if ticks is None:
            return
        ticks.values.update({k: fmt(v) for k, v in snap.items()})
        budget, running = snap["tick_budget_ms"], snap["tick_running_ms"]
        if running > budget:
            ticks.level, ticks.message = WARN, f"a tick has been running for {running:.0f} ms (budget {budget:.0f} ms)"
        elif snap["tick_overruns"] > self._overruns_reported:
            ticks.level = WARN
            ticks.message = f"{snap['tick_overruns']} callbacks over the {budget:.0f} ms budget so far"
            self._overruns_reported = int(snap["tick_overruns"])

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def destroy_node(self) -> None:
        """Stop the diagnostics thread (if any), then destroy the node."""
        if self._diagnostics_thread is not None:
            self._diagnostics_thread.stop()
        super().destroy_node()


def _qos(reliability: str, durability: str, depth: int) -> Any:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if durability == "transient_local" else DurabilityPolicy.VOLATILE)


def freeze_startup_objects() -> None:
    """Move every object alive after start (modules, compiled kernels, the node: ~125k) out of the garbage
    collector's reach, so that a full collection during a tick scans only what ticks allocate (a full
    collection over the start's objects takes 60-170 ms)."""
    gc.collect()
    gc.freeze()


def main(args: Sequence[str] | None = None) -> int:
    """Console script `fusion_poly_node`: spin the node until Ctrl-C or SIGTERM with rclpy's EventsExecutor
    (inputs and ticks; no wait set rebuilt at each wake-up), /diagnostics from a thread of their own. The signals
    only set a flag that the spin loop checks: rclpy's own handlers shut the context down from another thread,
    which raced with the multi-threaded executor this node used to spin building its next wait set (an RCLError
    at exit, 1 run in ~15 under load)."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    node, executor = None, EventsExecutor()
    try:
        node = FusionPolyNode(diagnostics_thread=True)
        executor.add_node(node)
        freeze_startup_objects()
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=STOP_POLL)
    except (SettingsError, ConfigError) as exc:
        print(f"fusion_poly_node: error: {exc}", file=sys.stderr)
        return 2
    except ExternalShutdownException:
        pass
    finally:
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
