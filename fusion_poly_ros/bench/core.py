"""Core tracker benchmark: per-tick latency, per-stage breakdown and memory over a synthetic stream.

`run_benchmark` drives `FusionPolyTracker.step` with a `bench.scenes.Scene` stream: `warmup` ticks untimed,
then `ticks` timed ticks (only `step` is timed, not the generation), then optionally `long_ticks` more with
the resident set size sampled every `RSS_EVERY` ticks. Call `bench.env.prepare()` first (before numpy loads).
"""
from __future__ import annotations

import cProfile
import gc
import json
import os
import platform
import pstats
import resource
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fusion_poly_ros import __version__
from fusion_poly_ros.core.config import TrackerConfig, default_config, load_config
from fusion_poly_ros.core.tracker import FusionPolyTracker

from . import env as bench_env
from .scenes import SCENARIOS, Scene

# tracker.timings keys; "fusion" is the 3D-to-2D projection plus the fusion matching.
STAGES = ("fusion", "nms", "gaam", "stage1", "stage2", "stage3", "update", "async", "camera_update", "predict",
          "health", "lifecycle")
RSS_EVERY = 500


@dataclass(frozen=True)
class BenchOptions:
    scenario: str = "nuscenes"
    ticks: int = 400
    warmup: int = 200
    long_ticks: int = 0
    seed: int = 0
    config: str | None = None
    profile: str | None = None      # write a cProfile of the timed ticks here (timings then include it)


@dataclass
class _Samples:
    """Per timed tick: kind, wall and CPU time of this thread, and per-stage wall time (ms)."""

    sync: list[bool]
    wall: list[float]
    cpu: list[float]
    stages: dict[str, list[float]]


def run_benchmark(opts: BenchOptions, environment: dict | None = None, progress: bool = True) -> dict:
    """Run one scenario and return the report dictionary (see `format_report` for its meaning)."""
    if opts.scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {opts.scenario!r} (known: {', '.join(SCENARIOS)})")
    if opts.ticks < 2 or opts.warmup < 0 or opts.long_ticks < 0:
        raise ValueError("ticks must be >= 2, warmup and long_ticks >= 0")
    config = load_config(opts.config) if opts.config else default_config()
    tracker = FusionPolyTracker(config)
    scene = Scene(SCENARIOS[opts.scenario], seed=opts.seed)
    stream = scene.ticks()
    total = opts.warmup + opts.ticks + opts.long_ticks
    with tqdm(total=total, desc=f"bench {opts.scenario}", unit="tick", file=sys.stderr, leave=False,
              disable=None if progress else True) as bar:
        _run_untimed(tracker, stream, opts.warmup, bar)
        gc.collect()
        scene_before = _scene_counters(tracker)
        profiler = cProfile.Profile() if opts.profile else None
        samples, inputs = _run_timed(tracker, stream, opts.ticks, bar, profiler)
        scene_stats = _scene_stats(inputs, scene_before, _scene_counters(tracker), config)
        peak_timed = _peak_rss_mb()
        long = _run_long(tracker, stream, opts.long_ticks, bar) if opts.long_ticks else None
    return {
        "benchmark": "core",
        "scenario": opts.scenario,
        "seed": opts.seed,
        "config": str(Path(opts.config).resolve()) if opts.config else str(config.source),
        "warmup_ticks": opts.warmup,
        "timed_ticks": {"sync": int(sum(samples.sync)), "async": int(len(samples.sync) - sum(samples.sync))},
        "sync_ms": _summary([w for w, s in zip(samples.wall, samples.sync) if s]),
        "async_ms": _summary([w for w, s in zip(samples.wall, samples.sync) if not s]),
        "sync_cpu_ms": _summary([c for c, s in zip(samples.cpu, samples.sync) if s]),
        "async_cpu_ms": _summary([c for c, s in zip(samples.cpu, samples.sync) if not s]),
        "ticks_per_s": len(samples.wall) / (sum(samples.wall) / 1e3),
        "stages_ms": _stage_table(samples),
        "scene": scene_stats,
        "peak_rss_mb": peak_timed,
        "long": long,
        "environment": _environment(environment or {}),
        "profile": _profile_summary(profiler, opts.profile) if profiler else None,
    }


# ---------------------------------------------------------------------- running
def _run_untimed(tracker: FusionPolyTracker, stream, n: int, bar) -> None:
    for _ in range(n):
        tracker.step(next(stream))
        bar.update()


def _step_and_settle(tracker: FusionPolyTracker, tick) -> None:
    """A tick's whole work, as the node does it before its next input: the step, then the camera-health
    observation the step leaves pending (timed with the tick, not with the next one)."""
    tracker.step(tick)
    tracker.settle()


def _run_timed(tracker: FusionPolyTracker, stream, n: int, bar, profiler=None) -> tuple[_Samples, dict]:
    samples = _Samples([], [], [], {k: [] for k in STAGES})
    inputs: dict[str, list] = {"dets3d": [], "dets2d": [], "tracks": []}
    timings = tracker.timings
    for _ in range(n):
        tick = next(stream)
        before = {k: timings.get(k, 0.0) for k in STAGES}
        c0, t0 = time.thread_time(), time.perf_counter()
        if profiler:
            profiler.runcall(_step_and_settle, tracker, tick)
        else:
            _step_and_settle(tracker, tick)
        wall, cpu = (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3
        samples.sync.append(tick.sync)
        samples.wall.append(wall)
        samples.cpu.append(cpu)
        for k in STAGES:
            samples.stages[k].append(timings.get(k, 0.0) - before[k])
        if tick.sync:
            inputs["dets3d"].append(len(tick.dets3d))
        inputs["dets2d"].append(np.mean([len(c.dets) for c in tick.cameras]) if tick.cameras else 0.0)
        inputs["tracks"].append(len(tracker.tracks))
        bar.update()
    return samples, inputs


def _run_long(tracker: FusionPolyTracker, stream, n: int, bar) -> dict:
    """Current RSS every RSS_EVERY ticks; growth is measured from the end of the warm-up part on."""
    rss, tracks = [_current_rss_mb()], [len(tracker.tracks)]
    for i in range(1, n + 1):
        tracker.step(next(stream))
        bar.update()
        if i % RSS_EVERY == 0:
            rss.append(_current_rss_mb())
            tracks.append(len(tracker.tracks))
    warm = min(len(rss) - 1, max(1, len(rss) // 5))           # first fifth (at least one interval)
    after = np.array(rss[warm:])
    steps = np.arange(len(after)) * RSS_EVERY
    slope = float(np.polyfit(steps, after, 1)[0] * 1000) if len(after) >= 2 else 0.0
    return {"ticks": n, "every": RSS_EVERY, "warmup_ticks": warm * RSS_EVERY, "rss_mb": rss,
            "tracks": tracks, "growth_mb": float(after[-1] - after[0]), "slope_mb_per_1000_ticks": slope,
            "peak_rss_mb": _peak_rss_mb()}


# ---------------------------------------------------------------------- statistics
def _summary(ms: list[float]) -> dict:
    a = np.asarray(ms, dtype=np.float64)
    if not len(a):
        return {"n": 0, "median": None, "p99": None, "mean": None, "max": None}
    return {"n": int(len(a)), "median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "mean": float(a.mean()), "max": float(a.max())}


def _stage_table(samples: _Samples) -> dict:
    """Per stage: median / p99 / mean ms per sync and per async tick, and its share of all timed wall time."""
    sync = np.asarray(samples.sync)
    total = sum(samples.wall)
    table = {}
    for name, values in samples.stages.items():
        v = np.asarray(values)
        table[name] = {"sync": _summary(v[sync].tolist()), "async": _summary(v[~sync].tolist()),
                       "share": float(v.sum() / total) if total else 0.0}
    wall = np.asarray(samples.wall)
    other = wall - np.sum([samples.stages[k] for k in STAGES], axis=0)
    table["other"] = {"sync": _summary(other[sync].tolist()), "async": _summary(other[~sync].tolist()),
                      "share": float(other.sum() / total) if total else 0.0}
    return table


def _scene_counters(tracker: FusionPolyTracker) -> dict:
    st = tracker.stats
    return {"gaam": st["gaam_refined"] + st["gaam_rejected"] + st["gaam_failed"], "born": tracker.next_id,
            "ended": st["tracks_ended"], "sync": st["sync_ticks"]}


def _scene_stats(inputs: dict, before: dict, after: dict, config: TrackerConfig) -> dict:
    n_sync = max(after["sync"] - before["sync"], 1)
    tracks = np.asarray(inputs["tracks"])
    gaam_on = config.switches.gaam
    return {
        "dets3d_per_sync": float(np.mean(inputs["dets3d"])) if inputs["dets3d"] else 0.0,
        "mixed_per_sync": (after["gaam"] - before["gaam"]) / n_sync if gaam_on else None,
        "dets2d_per_camera": float(np.mean(inputs["dets2d"])),
        "live_tracks": {"mean": float(tracks.mean()), "min": int(tracks.min()), "max": int(tracks.max())},
        "born_per_sync": (after["born"] - before["born"]) / n_sync,
        "ended_per_sync": (after["ended"] - before["ended"]) / n_sync,
    }


def _profile_summary(profiler: cProfile.Profile, path: str, top: int = 15) -> dict:
    """Write the pstats file and keep the `top` functions by own time (ms over all timed ticks)."""
    profiler.dump_stats(path)
    stats = pstats.Stats(profiler).stats
    rows = sorted(stats.items(), key=lambda kv: -kv[1][2])[:top]
    return {"path": str(Path(path).resolve()), "top_own_time": [
        {"function": f"{Path(file).name}:{line}({name})", "calls": int(calls), "own_ms": own * 1e3,
         "cumulative_ms": cum * 1e3} for (file, line, name), (_, calls, own, cum, _) in rows]}


def _peak_rss_mb() -> float:
    """Peak resident set size of this process (getrusage; KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def _current_rss_mb() -> float:
    """Current resident set size from /proc/self/statm (falls back to the peak elsewhere)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return _peak_rss_mb()
    return pages * os.sysconf("SC_PAGE_SIZE") / (1024.0 * 1024.0)


def _environment(env: dict) -> dict:
    return {**env, "thread_pools": bench_env.thread_pools(), "python": platform.python_version(),
            "numpy": np.__version__, "machine": platform.machine(), "fusion_poly_ros": __version__}


# ---------------------------------------------------------------------- output
def to_json(result: dict) -> str:
    """The report as one JSON line."""
    return json.dumps(result, separators=(",", ":"), sort_keys=True)


def _f(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def format_report(result: dict) -> str:
    """Human-readable table of a `run_benchmark` result."""
    env, sc = result["environment"], result["scene"]
    pin = env.get("pinned_cpu")
    threads = env.get("threads", {})
    lines = [
        f"fusion-poly bench: scenario {result['scenario']} (seed {result['seed']}), "
        f"{result['warmup_ticks']} warm-up ticks, {result['timed_ticks']['sync']} sync + "
        f"{result['timed_ticks']['async']} async timed ticks",
        f"  pinned to CPU {pin} of {env.get('cpus_available')} (os.sched_setaffinity)" if pin is not None
        else "  not pinned to a CPU",
        f"  threads: {', '.join(f'{k}={v}' for k, v in threads.get('variables', {}).items())} "
        f"({'set before numpy was imported' if threads.get('set_before_numpy') else 'numpy was already loaded'}"
        f"{'; capped with threadpoolctl' if threads.get('threadpoolctl_capped') else ''}); "
        f"pools: {', '.join(env.get('thread_pools') or ['unknown'])}",
        f"  scene: {sc['dets3d_per_sync']:.0f} 3D dets/sync, {_f(sc['mixed_per_sync'], 0)} mixed, "
        f"{sc['dets2d_per_camera']:.0f} 2D/camera, live tracks {sc['live_tracks']['mean']:.0f} "
        f"[{sc['live_tracks']['min']}-{sc['live_tracks']['max']}], born {sc['born_per_sync']:.1f} / "
        f"ended {sc['ended_per_sync']:.1f} per sync tick",
        "",
        f"  {'per tick (ms)':<16}{'median':>9}{'p99':>9}{'mean':>9}{'max':>9}",
    ]
    for label, key in (("sync", "sync_ms"), ("async", "async_ms"), ("sync, CPU time", "sync_cpu_ms"),
                       ("async, CPU time", "async_cpu_ms")):
        s = result[key]
        lines.append(f"  {label:<16}{_f(s['median']):>9}{_f(s['p99']):>9}{_f(s['mean']):>9}{_f(s['max']):>9}")
    lines += [f"  ticks/s {result['ticks_per_s']:.1f}   peak RSS {result['peak_rss_mb']:.1f} MB", "",
              f"  {'stage (ms)':<16}{'sync med':>9}{'sync p99':>9}{'async med':>10}{'async p99':>10}{'share':>8}"]
    for name in (*STAGES, "other"):
        row = result["stages_ms"][name]
        s, a = row["sync"], row["async"]
        lines.append(f"  {name:<16}{_f(s['median']):>9}{_f(s['p99']):>9}{_f(a['median']):>10}{_f(a['p99']):>10}"
                     f"{100 * row['share']:>7.1f}%")
    prof = result.get("profile")
    if prof:
        lines += ["", f"  profile (cProfile, timings above include its overhead) -> {prof['path']}",
                  f"  {'own ms':>9}{'cum ms':>10}{'calls':>8}  function"]
        lines += [f"  {r['own_ms']:>9.1f}{r['cumulative_ms']:>10.1f}{r['calls']:>8}  {r['function']}"
                  for r in prof["top_own_time"]]
    long = result.get("long")
    if long:
        lines += ["", f"  long run: {long['ticks']} ticks, RSS every {long['every']}: "
                      f"{' '.join(f'{x:.0f}' for x in long['rss_mb'])} MB",
                  f"  growth after {long['warmup_ticks']} warm-up ticks: {long['growth_mb']:+.2f} MB "
                  f"(slope {long['slope_mb_per_1000_ticks']:+.3f} MB / 1000 ticks), live tracks "
                  f"{min(long['tracks'])}-{max(long['tracks'])}, peak RSS {long['peak_rss_mb']:.1f} MB"]
    return "\n".join(lines)
