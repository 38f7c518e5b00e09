"""Bag replay: messages in log order -> the node's timestamp buffer and tick builder -> the core -> results.

One bag is one scene: the tracker, buffer, pose buffer and camera registry are fresh per bag. Keyframe
results are the tracks reported at sync ticks whose LiDAR message shares its log time with a
/nuscenes/sample_token message; every sample token in a bag gets an entry, empty if no tick reported it.
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from msg_adapters import (DecodeError, MarkerPublisherState, decode_camera_info, decode_detections2d,
                          decode_detections3d, decode_extrinsics, decode_odometry, encode_tracks)

from fusion_poly_ros.core.config import ConfigError, TrackerConfig, default_config, load_config
from fusion_poly_ros.core.tracker import FusionPolyTracker
from fusion_poly_ros.core.types import CAMERAS, Tracks
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.faults import SensorFaults
from fusion_poly_ros.frontend import CameraRegistry, PoseBuffer, TickBuilder
from fusion_poly_ros.nuscenes.formats import tracking_records, write_submission
from fusion_poly_ros.sync import LIDAR, RawTick, TimestampBuffer

from . import layout
from .bagio import BagMessage, ReadMessage, find_bags, read_messages, rosbags_types, write_mcap
from .faults import apply_faults


@dataclass(frozen=True)
class ReplaySettings:
    """Timestamp-buffer and pose settings (the node's defaults) and whether to keep every tick's tracks."""

    buffer: Mapping[str, float] = field(default_factory=dict)   # TimestampBuffer keyword arguments
    max_pose_extrapolation: float = 0.1
    keep_ticks: bool = False
    faults: SensorFaults = SensorFaults()                       # applied to the bag's messages (robustness)
    fault_seed: int = 0


@dataclass
class BagResult:
    """Replay of one bag."""

    bag: str
    tokens: list[str]                                  # sample tokens in log order
    keyframes: dict[str, Tracks]                       # sample token -> tracks reported at its sync tick
    ticks: list[tuple[float, bool, Tracks]]            # (stamp, sync, tracks) per tick if keep_ticks
    counts: Counter                                    # sync_ticks, async_ticks, tracks, drops ...
    timings: dict[str, float]                          # tracker ms per stage (cumulative)
    seconds: float                                     # wall time of this bag


@dataclass
class ReplayResult:
    """All bags, merged in the order given."""

    bags: list[BagResult]
    results: dict[str, list[dict]]                     # nuScenes tracking submission "results"

    @property
    def counts(self) -> Counter:
        total: Counter = Counter()
        for b in self.bags:
            total.update(b.counts)
        return total

    @property
    def timings(self) -> dict[str, float]:
        total: Counter = Counter()
        for b in self.bags:
            total.update(b.timings)
        return dict(sorted(total.items()))


def tracker_config(path: str | Path | None) -> TrackerConfig:
    """The tracker config at `path` (default: config/nuscenes.yaml); config problems become UserErrors."""
    try:
        return default_config() if path is None else load_config(path)
    except (ConfigError, FileNotFoundError) as exc:
        raise UserError(str(exc)) from exc


class _Topics:
    """Topic name -> role in a converted bag."""

    def __init__(self, cameras: Iterable[str]) -> None:
        self.role: dict[str, tuple[str, str]] = {
            layout.LIDAR_TOPIC: ("lidar", ""), layout.ODOMETRY_TOPIC: ("odometry", ""),
            layout.SAMPLE_TOKEN_TOPIC: ("token", "")}
        for cam in cameras:
            for kind in ("detections_2d", "camera_info", "extrinsics"):
                self.role[layout.camera_topic(cam, kind)] = (kind, cam)
        self.rank = {s.name: s.rank for s in layout.input_topics(tuple(cameras), with_gt=True)}


class _BagReplay:
    """State of one bag's replay: buffer, poses, cameras, tracker and collected output."""

    def __init__(self, bag: str, cameras: Sequence[str], config: TrackerConfig, settings: ReplaySettings) -> None:
        self.bag, self.settings = bag, settings
        kwargs = {"use_async": config.switches.use_async, **settings.buffer}
        self.buffer = TimestampBuffer(cameras, **kwargs)
        self.poses = PoseBuffer(max_extrapolation=settings.max_pose_extrapolation)
        self.registry = CameraRegistry()
        self.builder = TickBuilder(self.poses, self.registry, layout.WORLD_FRAME, layout.EGO_FRAME)
        self.tracker = FusionPolyTracker(config)
        self.counts: Counter = Counter()
        self.token_at: dict[int, str] = {}          # log time (ns) -> sample token
        self.lidar_log: dict[float, int] = {}       # LiDAR header stamp -> log time (ns)
        self.tokens: list[str] = []
        self.keyframes: dict[str, Tracks] = {}
        self.ticks: list[tuple[float, bool, Tracks]] = []
        self.track_ids: set[tuple[int, int]] = set()     # (tracker life, track id)
        self.tracker_stats: Counter = Counter()     # of earlier tracker lives (a looped bag resets it)
        self.tracker_timings: Counter = Counter()

    def feed(self, m: ReadMessage, role: str, camera: str) -> None:
        try:
            self._dispatch(m, role, camera)
        except DecodeError:
            self.counts[f"decode_error[{m.topic}]"] += 1
            self.counts["decode_errors"] += 1
            return
        for raw in self.buffer.poll(m.log_time * 1e-9):
            self._tick(raw)

    def finish(self) -> None:
        for raw in self.buffer.flush():
            self._tick(raw)

    def _dispatch(self, m: ReadMessage, role: str, camera: str) -> None:
        now = m.log_time * 1e-9
        if role == "token":
            self.token_at[m.log_time] = str(m.msg.data)
            self.tokens.append(str(m.msg.data))
        elif role == "odometry":
            pose = decode_odometry(m.msg)
            self.poses.add(pose.stamp, pose.matrix)
        elif role == "extrinsics":
            self.registry.set_extrinsics(camera, decode_extrinsics(m.msg).matrix)
        elif role == "camera_info":
            info = decode_camera_info(m.msg)
            self.registry.set_intrinsics(camera, info.K, info.width, info.height, info.frame_id)
        elif role == "lidar":
            dets = decode_detections3d(m.msg)
            self._count_dropped(dets.dropped)
            self.lidar_log[dets.stamp] = m.log_time
            self.buffer.push(LIDAR, dets.stamp, dets, arrival=now)
        elif role == "detections_2d":
            dets = decode_detections2d(m.msg)
            self._count_dropped(dets.dropped)
            self.buffer.push(camera, dets.stamp, dets, arrival=now)

    def _count_dropped(self, dropped: Mapping[str, int]) -> None:
        for reason, n in dropped.items():
            self.counts[f"rows_dropped[{reason}]"] += n

    def _tick(self, raw: RawTick) -> None:
        if raw.reset_before:
            self._keep_tracker_stats()
            self.tracker.reset()
            self.counts["tracker_resets"] += 1
        token = self.token_at.get(self.lidar_log.get(raw.stamp, -1), "") if raw.sync else ""
        tick = self.builder.build(raw, token)
        if tick is None:
            self.counts["ticks_not_built"] += 1
            return
        tracks = self.tracker.step(tick)
        life = self.counts["tracker_resets"]
        self.track_ids.update((life, i) for i in tracks.id.tolist())
        if token:
            self.keyframes[token] = tracks
        if self.settings.keep_ticks:
            self.ticks.append((tick.stamp, tick.sync, tracks))

    def _keep_tracker_stats(self) -> None:
        self.tracker_stats.update(self.tracker.stats)
        self.tracker_timings.update(self.tracker.timings)

    def result(self, seconds: float) -> BagResult:
        self._keep_tracker_stats()
        counts, stats = self.counts, self.tracker_stats
        counts["sync_ticks"] = stats.get("sync_ticks", 0)
        counts["async_ticks"] = stats.get("async_ticks", 0)
        counts["tracks"] = len(self.track_ids)
        for key, value in stats.items():
            if key not in ("sync_ticks", "async_ticks"):
                counts[f"tracker[{key}]"] += value
        _flatten(counts, "buffer", self.buffer.stats, skip=("accepted", "sync_ticks", "async_ticks"))
        _flatten(counts, "builder", self.builder.stats, skip=("sync_built", "async_built"))
        _flatten(counts, "poses", self.poses.stats, skip=("added", "interpolated"))
        return BagResult(self.bag, self.tokens, self.keyframes, self.ticks, +counts, dict(self.tracker_timings),
                         seconds)


def _flatten(counts: Counter, prefix: str, stats: Mapping[str, Any], skip: Sequence[str] = ()) -> None:
    for key, value in stats.items():
        if key in skip:
            continue
        if isinstance(value, Mapping):
            for sub, n in value.items():
                if n:
                    counts[f"{prefix}[{key}][{sub}]"] += n
        elif value:
            counts[f"{prefix}[{key}]"] += value


def replay_bag(bag: str | Path, config: TrackerConfig, settings: ReplaySettings = ReplaySettings()) -> BagResult:
    """Replay one bag (one scene) with a fresh tracker.

    BLAS runs single-threaded here: its thread count changes float rounding, and results must not depend on
    whether the bag is replayed in this process or in a worker (it is also faster for the core's small arrays).
    """
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=1, user_api="blas"):
        return _replay_bag(bag, config, settings)


def _replay_bag(bag: str | Path, config: TrackerConfig, settings: ReplaySettings) -> BagResult:
    t0 = time.perf_counter()
    messages = list(read_messages(bag))
    if settings.faults != SensorFaults():
        messages = apply_faults(messages, settings.faults, settings.fault_seed, str(bag))
    cameras = [c for c in CAMERAS if any(m.topic == layout.camera_topic(c, "detections_2d") for m in messages)]
    topics = _Topics(CAMERAS)
    messages.sort(key=lambda m: (m.log_time, topics.rank.get(m.topic, 99)))
    state = _BagReplay(str(bag), cameras, config, settings)
    for m in messages:
        role, camera = topics.role.get(m.topic, ("", ""))
        if role:
            state.feed(m, role, camera)
        elif m.topic != layout.GT_TOPIC:
            state.counts[f"unknown_topic[{m.topic}]"] += 1
    state.finish()
    return state.result(time.perf_counter() - t0)


def replay_job(args: tuple) -> BagResult:
    """replay_bag(*args): a picklable worker entry point."""
    return replay_bag(*args)


def replay_bags(paths: Sequence[str | Path], config: TrackerConfig, out: str | Path | None = None,
                out_bag: str | Path | None = None, jobs: int = 1, settings: ReplaySettings | None = None,
                progress: bool = False) -> ReplayResult:
    """Replay bags (bag dirs, .mcap files or directories of bags), scenes in parallel over `jobs` processes.

    Writes the tracking submission to `out` and, if `out_bag` is given, an MCAP with ~/tracks and ~/markers
    at every tick. The merge follows the order of the bags, so the output does not depend on `jobs`.
    """
    bags = find_bags(paths)
    settings = settings or ReplaySettings()
    if out_bag is not None and not settings.keep_ticks:
        settings = replace(settings, keep_ticks=True)
    results = run_jobs(replay_job, [(str(b), config, settings) for b in bags], jobs, progress, "replay")
    replay = ReplayResult(results, submission_results(results))
    if out is not None:
        write_submission(out, replay.results)
    if out_bag is not None:
        write_tracks_bag(out_bag, results)
    return replay


def run_jobs(fn, args: list[tuple], jobs: int, progress: bool, desc: str, unit: str = "bag") -> list:
    """`fn` over `args` in order, in a pool of `jobs` spawned processes when jobs > 1, with a progress bar."""
    from tqdm import tqdm
    bar = tqdm(total=len(args), desc=desc, unit=unit, disable=not progress)
    try:
        if jobs <= 1 or len(args) <= 1:
            out = []
            for a in args:
                out.append(fn(a))
                bar.update()
            return out
        import multiprocessing
        with multiprocessing.get_context("spawn").Pool(min(jobs, len(args))) as pool:
            out = []
            for r in pool.imap(fn, args):
                out.append(r)
                bar.update()
            return out
    finally:
        bar.close()




def submission_results(bags: Sequence[BagResult]) -> dict[str, list[dict]]:
    """Tracking-submission boxes per sample token, bag by bag in log order (empty lists included)."""
    results: dict[str, list[dict]] = {}
    for b in bags:
        for token in b.tokens:
            tracks = b.keyframes.get(token)
            results[token] = tracking_records(token, tracks) if tracks is not None else []
    return results


def write_tracks_bag(path: str | Path, bags: Sequence[BagResult]) -> int:
    """One MCAP with the track table and markers of every tick of every bag (world frame)."""
    types = rosbags_types()
    messages: list[BagMessage] = []
    for b in bags:
        markers = MarkerPublisherState(types)
        markers.reset()
        for stamp, _, tracks in b.ticks:
            ns = int(round(stamp * 1e9))
            messages.append(BagMessage(layout.TRACKS_TOPIC, ns, encode_tracks(tracks, stamp, layout.WORLD_FRAME,
                                                                                types)))
            messages.append(BagMessage(layout.MARKERS_TOPIC, ns, markers.build(tracks, stamp, layout.WORLD_FRAME)))
    return write_mcap(path, layout.output_topics(), messages)


def format_summary(replay: ReplayResult, wall: float) -> str:
    """Ticks, tracks, speed, per-stage tracker time and every drop counter, as printable lines."""
    c = replay.counts
    ticks = c["sync_ticks"] + c["async_ticks"]
    busy = sum(b.seconds for b in replay.bags)
    lines = [f"replay: {len(replay.bags)} bags, {ticks} ticks ({c['sync_ticks']} sync, {c['async_ticks']} async), "
             f"{c['tracks']} tracks, {len(replay.results)} samples; {wall:.1f} s wall, "
             f"{ticks / busy if busy else 0.0:.1f} ticks/s per process"]
    timings = replay.timings
    if timings:
        stages = ", ".join(f"{k} {v:.0f} ({v / max(ticks, 1):.2f})" for k, v in timings.items())
        lines.append(f"replay: tracker ms total (per tick): {stages}")
    other = {k: v for k, v in sorted(c.items()) if k not in ("sync_ticks", "async_ticks", "tracks")}
    lines.append("replay: counters: " + (", ".join(f"{k}={v}" for k, v in other.items()) or "none"))
    return "\n".join(lines)
