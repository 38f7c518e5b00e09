"""Bag replay: messages in log order, decoded into the node's Pipeline (fusion_poly_ros.pipeline) -> results.

Bag log time is the pipeline's clock. One bag is one scene: each bag gets a fresh Pipeline. Keyframe
results are the tracks reported at sync ticks whose LiDAR message shares its log time with a
/nuscenes/sample_token message; every sample token in a bag gets an entry, empty if no tick reported it.
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from msg_adapters import (DecodeError, MarkerPublisherState, decode_camera_info, decode_detections2d,
                          decode_detections3d, decode_extrinsics, decode_odometry, encode_tracks)

from fusion_poly_ros.core.config import ConfigError, TrackerConfig
from fusion_poly_ros.core.types import CAMERAS, Tracks
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.faults import SensorFaults
from fusion_poly_ros.node_diagnostics import flatten_counts
from fusion_poly_ros.nuscenes.formats import tracking_records, write_submission
from fusion_poly_ros.pipeline import (Pipeline, PipelineSettings, TrackedTick, decode_error_key,
                                      load_tracker_config)
from fusion_poly_ros.threads import single_blas

from . import layout
from .bagio import (BagMessage, ReadMessage, check_output_path, find_bags, read_messages, rosbags_types, topics_of,
                    write_mcap)
from .faults import apply_faults

DECODERS: dict[str, Callable[[Any], Any]] = {
    "lidar": decode_detections3d, "detections_2d": decode_detections2d, "odometry": decode_odometry,
    "camera_info": decode_camera_info, "extrinsics": decode_extrinsics}


@dataclass(frozen=True)
class ReplaySettings:
    """Pipeline settings (the node's defaults; cameras and frames come from the bag) and whether to keep every
    tick's tracks."""

    pipeline: PipelineSettings = PipelineSettings()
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


def tracker_config(name: str | Path | None) -> TrackerConfig:
    """pipeline.load_tracker_config(name), its problems as UserErrors (for the CLI)."""
    try:
        return load_tracker_config(name)
    except ConfigError as exc:
        raise UserError(str(exc)) from exc


class _Topics:
    """Topic name -> (input kind, camera) in a converted bag."""

    def __init__(self, cameras: Iterable[str]) -> None:
        self.role: dict[str, tuple[str, str]] = {
            layout.LIDAR_TOPIC: ("lidar", ""), layout.ODOMETRY_TOPIC: ("odometry", ""),
            layout.SAMPLE_TOKEN_TOPIC: ("token", "")}
        for cam in cameras:
            for kind in ("detections_2d", "camera_info", "extrinsics"):
                self.role[layout.camera_topic(cam, kind)] = (kind, cam)
        self.rank = {s.name: s.rank for s in layout.input_topics(tuple(cameras), with_gt=True)}


class _BagReplay:
    """One bag's replay: bag messages decoded into the shared Pipeline, its ticks collected."""

    def __init__(self, bag: str, cameras: Sequence[str], config: TrackerConfig, settings: ReplaySettings) -> None:
        self.bag, self.keep_ticks = bag, settings.keep_ticks
        self.pipeline = Pipeline(config, replace(settings.pipeline, cameras=tuple(cameras),
                                                 world_frame=layout.WORLD_FRAME, ego_frame=layout.EGO_FRAME))
        self.counts: Counter = Counter()
        self.token_at: dict[int, str] = {}          # log time (ns) -> sample token
        self.tokens: list[str] = []
        self.keyframes: dict[str, Tracks] = {}
        self.ticks: list[tuple[float, bool, Tracks]] = []
        self.track_ids: set[tuple[int, int]] = set()     # (tracker life, track id)

    def feed(self, m: ReadMessage, kind: str, camera: str) -> None:
        """Decode one bag message into the pipeline (a sample token only marks its LiDAR message)."""
        now = m.log_time * 1e-9
        if kind == "token":
            self.token_at[m.log_time] = str(m.msg.data)
            self.tokens.append(str(m.msg.data))
        else:
            try:
                decoded = DECODERS[kind](m.msg)
            except DecodeError as exc:
                self.pipeline.drop(decode_error_key(kind, camera), str(exc))
            else:
                self._collect(self._deliver(kind, camera, decoded, now, m.log_time))
        self._collect(self.pipeline.poll(now))

    def _deliver(self, kind: str, camera: str, decoded: Any, now: float, log_time: int) -> list[TrackedTick]:
        p = self.pipeline
        if kind == "lidar":
            return p.lidar(decoded, now, token=self.token_at.get(log_time, ""))
        if kind == "detections_2d":
            return p.camera(camera, decoded, now)
        if kind == "odometry":
            return p.odometry(decoded, now)
        if kind == "camera_info":
            p.camera_info(camera, decoded)
        else:
            p.extrinsics(camera, decoded)
        return []

    def finish(self) -> None:
        self._collect(self.pipeline.flush())

    def _collect(self, done: list[TrackedTick]) -> None:
        for t in done:
            self.track_ids.update((t.life, i) for i in t.tracks.id.tolist())
            if t.tick.token:
                self.keyframes[t.tick.token] = t.tracks
            if self.keep_ticks:
                self.ticks.append((t.tick.stamp, t.tick.sync, t.tracks))

    def result(self, seconds: float) -> BagResult:
        p, counts = self.pipeline, self.counts
        counts.update(p.events)
        counts["tracks"] = len(self.track_ids)
        counts.update(p.drop_counts())
        counts.update(flatten_counts("tracker", {k: v for k, v in p.tracker_stats().items()
                                                 if k not in ("sync_ticks", "async_ticks")}))
        return BagResult(self.bag, self.tokens, self.keyframes, self.ticks, +counts, p.tracker_timings(), seconds)


def replay_bag(bag: str | Path, config: TrackerConfig, settings: ReplaySettings = ReplaySettings()) -> BagResult:
    """Replay one bag (one scene) with a fresh tracker.

    BLAS runs single-threaded here: its thread count changes float rounding, and results must not depend on
    whether the bag is replayed in this process or in a worker (it is also faster for the core's small arrays).
    """
    with single_blas():
        return _replay_bag(bag, config, settings)


def _replay_bag(bag: str | Path, config: TrackerConfig, settings: ReplaySettings) -> BagResult:
    return replay_messages(bag, list(read_messages(bag)), config, settings, time.perf_counter())


def replay_messages(bag: str | Path, messages: list[ReadMessage], config: TrackerConfig,
                    settings: ReplaySettings = ReplaySettings(), t0: float | None = None) -> BagResult:
    """Replay one bag's messages, already read (a grid replays the same messages many times; call it inside
    `single_blas()` as replay_bag does); `bag` names the scene for the faults and the result."""
    t0 = time.perf_counter() if t0 is None else t0
    _require_lidar(bag, messages)
    if settings.faults != SensorFaults():
        messages = apply_faults(messages, settings.faults, settings.fault_seed, str(bag))
    cameras = [c for c in CAMERAS if any(m.topic == layout.camera_topic(c, "detections_2d") for m in messages)]
    topics = _Topics(CAMERAS)
    messages = sorted(messages, key=lambda m: (m.log_time, topics.rank.get(m.topic, 99)))
    state = _BagReplay(str(bag), cameras, config, settings)
    for m in messages:
        role, camera = topics.role.get(m.topic, ("", ""))
        if role:
            state.feed(m, role, camera)
        elif m.topic != layout.GT_TOPIC:
            state.counts[f"unknown_topic.{m.topic}"] += 1
    state.finish()
    return state.result(time.perf_counter() - t0)


def _require_lidar(bag: str | Path, messages: Sequence[ReadMessage]) -> None:
    """A bag without a single message on the LiDAR topic would track nothing: an error listing its topics."""
    if not any(m.topic == layout.LIDAR_TOPIC for m in messages):
        topics = ", ".join(f"{t} ({n})" for t, n in sorted(topics_of(messages).items())) or "none"
        raise UserError(f"{bag}: no message on {layout.LIDAR_TOPIC}, nothing to track; the bag's topics: {topics}")


def replay_job(args: tuple) -> BagResult:
    """replay_bag(*args): a picklable worker entry point."""
    return replay_bag(*args)


ENGINES = ("pool", "ray")


def replay_bags(paths: Sequence[str | Path], config: TrackerConfig, out: str | Path | None = None,
                out_bag: str | Path | None = None, jobs: int = 1, settings: ReplaySettings | None = None,
                progress: bool = False, engine: str = "pool", address: str | None = None) -> ReplayResult:
    """Replay bags (bag dirs, .mcap files or directories of bags), scenes in parallel over `jobs` processes
    (engine "pool") or as Ray tasks (engine "ray": a local Ray with `jobs` CPUs, or the cluster at `address`;
    the workers read the bags from their paths).

    Writes the tracking submission to `out` and, if `out_bag` is given, an MCAP with ~/tracks and ~/markers
    at every tick. The merge follows the order of the bags, so the output depends on neither `jobs` nor engine.
    """
    bags = find_bags(paths)
    out = None if out is None else check_output_path(out, "--out")
    out_bag = None if out_bag is None else check_output_path(out_bag, "--out-bag")
    settings = settings or ReplaySettings()
    if out_bag is not None and not settings.keep_ticks:
        settings = replace(settings, keep_ticks=True)
    if engine == "ray":            # absolute paths: a Ray worker's working directory is not ours
        from fusion_poly_ros.tuning.session import ray_map
        results = ray_map(replay_job, [(str(Path(b).resolve()), config, settings) for b in bags], jobs, address,
                          progress, "replay")
    else:
        results = run_jobs(replay_job, [(str(b), config, settings) for b in bags], jobs, progress, "replay")
    replay = ReplayResult(results, submission_results(results))
    _write_all([(out, lambda p: write_submission(p, replay.results)),
                (out_bag, lambda p: write_tracks_bag(p, results))])
    return replay


def _write_all(outputs: list[tuple[Path | None, Any]]) -> None:
    """Write every output to a temporary name first and rename all at the end: no partial result is left."""
    done: list[tuple[Path, Path]] = []
    try:
        for path, write in outputs:
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_name(f".{path.name}.partial")
                done.append((tmp, path))
                write(tmp)
    except BaseException:
        for tmp, _ in done:
            tmp.unlink(missing_ok=True)
        raise
    for tmp, path in done:
        tmp.replace(path)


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
    source: dict[str, str] = {}
    for b in bags:
        for token in b.tokens:
            if source.setdefault(token, b.bag) != b.bag:
                raise UserError(f"sample {token} is in {source[token]} and in {b.bag}: two copies of one scene? "
                                "Replay each scene once")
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
