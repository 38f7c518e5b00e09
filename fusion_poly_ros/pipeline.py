"""The one path from decoded inputs to tracks, shared by the node and bag replay (pure Python/numpy, no ROS).

    decoded detections -> TimestampBuffer -> pose wait -> TickBuilder (poses, cameras) -> FusionPolyTracker

The caller decodes messages (msg_adapters) and hands them over with `now` (node clock, or bag log time) and
optionally `wall` (perf_counter at arrival, for latency). Ticks the buffer emits wait until the ego pose covers
every stamp they need (the camera stamps, and the LiDAR stamp when its detections are in the ego frame) or until
they waited `max_latency`; they are then built and stepped in order. Every drop is counted in one ledger,
`drop_counts()`, under dotted keys (`lidar.rows.non_finite`, `buffer.late`, `tick.no_pose`, ...;
docs/node.md lists them) and reported through the `report` callback.
"""
from __future__ import annotations

import traceback
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from fusion_poly_ros.core.config import ConfigError, TrackerConfig, default_config, load_config
from fusion_poly_ros.core.tracker import FusionPolyTracker
from fusion_poly_ros.core.types import CAMERAS, Detections2D, Detections3D, Tick, Tracks
from fusion_poly_ros.frontend import (MAX_ROWS_2D, MAX_ROWS_3D, CameraRegistry, PoseBuffer, TickBuilder,
                                      norm_frame)
from fusion_poly_ros.node_diagnostics import flatten_counts
from fusion_poly_ros.paths import config_path
from fusion_poly_ros.sync import LIDAR, RawTick, TimestampBuffer

BUFFER_DROPS = ("late", "duplicate", "superseded", "unknown_source", "bad_stamp", "implausible_stamp", "async_disabled",
                "forced")

# report(key, text, error): a counted drop or event to log; key names the kind (for throttling)
Report = Callable[[str, str, bool], None]


def decode_error_key(kind: str, camera: str = "") -> str:
    """Ledger key of an input message that could not be decoded; kind: lidar, detections_2d, camera_info,
    extrinsics or odometry."""
    return {"lidar": "lidar.decode_error", "detections_2d": f"camera.{camera}.decode_error",
            "camera_info": f"camera_info.{camera}.invalid", "extrinsics": f"extrinsics.{camera}.invalid",
            "odometry": "odometry.invalid"}[kind]


def load_tracker_config(name: str | Path | None) -> TrackerConfig:
    """'' or None -> the packaged nuscenes.yaml; a bare file name that is not a file here -> the package's
    config/<name>; anything else -> a path. ConfigError if missing or invalid."""
    if name is None or str(name) == "":
        return default_config()
    name = str(name)
    try:
        if Path(name).name == name and not Path(name).exists():
            return load_config(config_path(name))
        return load_config(name)
    except FileNotFoundError as exc:
        raise ConfigError(f"tracker config: {exc}") from exc


@dataclass(frozen=True)
class PipelineSettings:
    """Cameras, frames, timestamp-buffer and pose settings; the defaults are the node parameters' defaults."""

    cameras: tuple[str, ...] = CAMERAS
    world_frame: str = "map"
    ego_frame: str = "base_link"
    sync_tolerance: float = 0.05        # s: a camera message this close to a LiDAR stamp joins its sync tick
    async_window: float = 0.06          # s: camera messages this close to each other form one async tick
    max_latency: float = 0.3            # s: emit a tick at the latest this long after its newest input
    reset_jump: float = 1.0             # s: a LiDAR stamp this far back resets buffer and tracker
    pose_max_extrapolation: float = 0.1  # s: ego poses are extrapolated at most this far
    extrinsics: Mapping[str, np.ndarray] = field(default_factory=dict)   # fixed T_ego<-camera per camera
    max_rows_3d: int = MAX_ROWS_3D      # a 3D table keeps this many best-scored rows (the rest counted)
    max_rows_2d: int = MAX_ROWS_2D      # a camera message keeps this many


@dataclass(frozen=True)
class Inbound:
    """A decoded detection message as buffered: what TickBuilder needs, the arrival wall time and the token."""

    dets: Detections3D | Detections2D
    frame_id: str
    wall: float
    token: str = ""


@dataclass(frozen=True)
class TrackedTick:
    """One processed tick: the core Tick, the tracks after it, and the wall time its last input arrived."""

    tick: Tick
    tracks: Tracks
    release_wall: float
    life: int                           # tracker resets before this tick (ids keep counting across resets)


def _newest_wall(raw: RawTick) -> float:
    walls = [payload.wall for _, payload in raw.cameras.values()]
    if raw.lidar is not None:
        walls.append(raw.lidar.wall)
    return max(walls)


class Pipeline:
    """Buffer, pose wait, camera registry, tick builder, tracker and the drop ledger (see module docstring).

    Every input method returns the ticks it completed, in order. `report` receives each counted drop and the
    tracker resets; `on_reset` is called after the tracker was reset (input looped, or the tracker failed).
    """

    def __init__(self, config: TrackerConfig, settings: PipelineSettings = PipelineSettings(),
                 report: Report | None = None, on_reset: Callable[[], None] | None = None) -> None:
        s = self.settings = settings
        self.tracker = FusionPolyTracker(config)
        self.buffer = TimestampBuffer(s.cameras, s.sync_tolerance, s.async_window, s.max_latency,
                                      use_async=config.switches.use_async, reset_jump=s.reset_jump)
        self.poses = PoseBuffer(max_extrapolation=s.pose_max_extrapolation)
        self.registry = CameraRegistry()
        for cam, matrix in s.extrinsics.items():
            self.registry.set_extrinsics(cam, matrix)
        self.builder = TickBuilder(self.poses, self.registry, s.world_frame, s.ego_frame, s.max_rows_3d, s.max_rows_2d)
        self.drops: Counter = Counter()
        self.events: Counter = Counter()          # sync_ticks, async_ticks, tracker_resets
        self._report = report or (lambda key, text, error: None)
        self._on_reset = on_reset or (lambda: None)
        self._tracker_stats: Counter = Counter()    # of earlier tracker lives
        self._tracker_timings: Counter = Counter()
        self._ready: deque[tuple[RawTick, float, float]] = deque()     # (tick, release wall, emitted at)
        self._pose_newest = -np.inf
        self._pose_jumps = 0
        self._builder_seen: tuple[int, dict[str, int]] = (0, {})   # builder drops reported so far

    # ------------------------------------------------------------------ inputs
    def lidar(self, decoded: Any, now: float, wall: float = 0.0, token: str = "") -> list[TrackedTick]:
        """A decoded 3D detection message (msg_adapters Decoded3D); `token` is carried to its sync tick."""
        self._count_rows("lidar", decoded.dropped, decoded.stamp)
        return self._push(LIDAR, decoded.stamp, Inbound(decoded.dets, decoded.frame_id, wall, token), now, wall)

    def camera(self, cam: str, decoded: Any, now: float, wall: float = 0.0) -> list[TrackedTick]:
        """A decoded 2D detection message (msg_adapters Decoded2D) of camera `cam`."""
        self._count_rows(f"camera.{cam}", decoded.dropped, decoded.stamp)
        return self._push(cam, decoded.stamp, Inbound(decoded.dets, decoded.frame_id, wall), now, wall)

    def camera_info(self, cam: str, calib: Any) -> None:
        """Decoded CameraInfo (msg_adapters CameraCalib) of camera `cam`."""
        self.registry.set_intrinsics(cam, calib.K, calib.width, calib.height, calib.frame_id)

    def extrinsics(self, cam: str, ext: Any) -> None:
        """Decoded extrinsics (msg_adapters Extrinsics): T_ego<-camera; dropped unless its parent is the ego."""
        if norm_frame(ext.parent_frame) != norm_frame(self.settings.ego_frame):
            return self.drop(f"extrinsics.{cam}.wrong_parent",
                             f"extrinsics of {cam}: parent frame {ext.parent_frame!r}, "
                             f"expected the ego frame {self.settings.ego_frame!r}")
        self.registry.set_extrinsics(cam, ext.matrix)

    def odometry(self, pose: Any, now: float, wall: float = 0.0) -> list[TrackedTick]:
        """A decoded ego pose (msg_adapters EgoPose, world <- ego); releases ticks that waited for it."""
        world = norm_frame(self.settings.world_frame)
        if pose.frame_id and norm_frame(pose.frame_id) != world:
            self.drop("odometry.wrong_frame", f"odometry in frame {pose.frame_id!r}, expected {world!r}")
            return []
        if not self.poses.add(pose.stamp, pose.matrix):
            self.drop("odometry.invalid", f"odometry at {pose.stamp:.3f}: non-finite pose")
            return []
        jumps = self.poses.stats["jumps"]
        if jumps != self._pose_jumps or pose.stamp > self._pose_newest:
            self._pose_newest, self._pose_jumps = pose.stamp, jumps
        return self._drain(now, wall)

    def poll(self, now: float) -> list[TrackedTick]:
        """Ticks that expired by `now` (call it periodically) and waiting ticks whose pose wait ran out."""
        self._ready.extend((raw, _newest_wall(raw), now) for raw in self.buffer.poll(now))
        return self._drain(now, None)

    def flush(self) -> list[TrackedTick]:
        """Everything still buffered or waiting, processed now (end of input)."""
        self._ready.extend((raw, _newest_wall(raw), -np.inf) for raw in self.buffer.flush())
        return self._drain(np.inf, None)

    def drop(self, key: str, text: str, error: bool = False) -> None:
        """Count a dropped input under `key` and report it (callers use it for messages they cannot decode)."""
        self.drops[key] += 1
        self._report(key, text, error)

    # ------------------------------------------------------------------ buffer -> ticks -> tracks
    def _push(self, source: str, stamp: float, payload: Inbound, now: float, wall: float) -> list[TrackedTick]:
        if not self.buffer.push(source, stamp, payload, arrival=now):
            reason = self.buffer.last_drop
            self._report(f"buffer.{reason}", f"{source} message at {stamp:.3f} dropped ({reason})", False)
            return []
        self._ready.extend((raw, wall, now) for raw in self.buffer.poll(now))
        return self._drain(now, None)

    def _drain(self, now: float, trigger_wall: float | None) -> list[TrackedTick]:
        """Process emitted ticks in order once the ego pose covers them (or they waited max_latency)."""
        out = []
        while self._ready:
            raw, release_wall, emitted = self._ready[0]
            if not self._pose_covers(raw) and now - emitted < self.settings.max_latency:
                break
            self._ready.popleft()
            done = self._process(raw, release_wall if trigger_wall is None else max(release_wall, trigger_wall))
            if done is not None:
                out.append(done)
        return out

    def _pose_covers(self, raw: RawTick) -> bool:
        needed = [stamp for stamp, _ in raw.cameras.values()]
        if raw.sync and norm_frame(raw.lidar.frame_id) == norm_frame(self.settings.ego_frame):
            needed.append(raw.stamp)
        return not needed or self._pose_newest >= max(needed)

    def _process(self, raw: RawTick, release_wall: float) -> TrackedTick | None:
        if raw.reset_before:
            self._report("tracker_reset", f"input stamps jumped back in time (bag looped?) to {raw.stamp:.3f}: "
                         "tracker reset", False)
            self._reset_tracker()
        tick = self.builder.build(raw, raw.lidar.token if raw.sync else "")
        self._report_builder_drops(raw)
        if tick is None:
            return None
        try:
            tracks = self.tracker.step(tick)
        except Exception as exc:  # noqa: BLE001 - keep running; the state may be inconsistent, so reset it
            self._tracker_failed(f"tracker step at {tick.stamp:.3f}", exc)
            return None
        self.events["sync_ticks" if tick.sync else "async_ticks"] += 1
        return TrackedTick(tick, tracks, release_wall, self.events["tracker_resets"])

    def settle(self) -> None:
        """Run the tracker's work that may wait until the last tick's tracks are out (camera health's
        observation; the next tick runs it otherwise). The node calls this after publishing."""
        try:
            self.tracker.settle()
        except Exception as exc:  # noqa: BLE001 - as a failed step
            self._tracker_failed("tracker settle", exc)

    def _tracker_failed(self, what: str, exc: Exception) -> None:
        self.drop("tracker_error", f"{what} failed ({exc}); tracker reset\n{traceback.format_exc()}", error=True)
        self._reset_tracker()

    def _reset_tracker(self) -> None:
        self._tracker_stats.update(self.tracker.stats)
        self._tracker_timings.update(self.tracker.timings)
        self.tracker.reset()
        self.events["tracker_resets"] += 1
        self._on_reset()

    # ------------------------------------------------------------------ the ledger
    def _count_rows(self, source: str, dropped: Mapping[str, int], stamp: float) -> None:
        for reason, n in dropped.items():
            self.drops[f"{source}.rows.{reason}"] += n
            self._report(f"{source}.rows.{reason}", f"{source} message at {stamp:.3f}: {n} rows dropped ({reason})",
                         False)

    def _report_builder_drops(self, raw: RawTick) -> None:
        """Report the tick builder's counts that grew since the last report (none in the usual tick)."""
        total, old = self._builder_seen
        if self.builder.drop_total == total:
            return
        new = flatten_counts("", self.builder.stats)
        self._builder_seen = (self.builder.drop_total, new)
        for key in (k for k, v in new.items() if v > old.get(k, 0) and not k.endswith("_built")):
            self._report(f"tick.{key}", f"tick at {raw.stamp:.3f}: {key.replace('.', ' of ')}", False)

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

    def tracker_stats(self) -> Counter:
        """Tracker counters summed over every tracker life (a reset starts a new one)."""
        return self._tracker_stats + Counter(self.tracker.stats)

    def tracker_timings(self) -> dict[str, float]:
        """Tracker ms per stage summed over every tracker life."""
        total = Counter(self._tracker_timings)
        total.update(self.tracker.timings)
        return dict(total)
