"""`fusion-poly bench`: scenario densities, determinism, report schema (no timing assertions)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fusion_poly_ros import cli
from fusion_poly_ros.bench import core as bench
from fusion_poly_ros.bench.scenes import SCENARIOS, Scene, load_rig
from fusion_poly_ros.core.types import CAMERAS
from fusion_poly_ros.threads import THREAD_VARIABLES

REPO = Path(__file__).resolve().parents[1]
RIG_FILE = Path("/work/shared/data/nuscenes_camera_rig_sample.json")
STAGE_KEYS = set(bench.STAGES) | {"other"}


@pytest.fixture(autouse=True)
def _restore_thread_variables(monkeypatch):
    """The command sets OMP/OPENBLAS/MKL_NUM_THREADS in os.environ; undo that after each test."""
    for name in THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)


def _check_summary(s: dict, n: int) -> None:
    assert s["n"] == n
    assert 0.0 <= s["median"] <= s["p99"] <= s["max"]
    assert s["median"] <= s["max"] and s["mean"] <= s["max"]


def _check_report(r: dict, sync: int, async_: int) -> None:
    assert r["benchmark"] == "core"
    assert r["timed_ticks"] == {"sync": sync, "async": async_}
    for key, n in (("sync_ms", sync), ("async_ms", async_), ("sync_cpu_ms", sync), ("async_cpu_ms", async_)):
        _check_summary(r[key], n)
    assert r["ticks_per_s"] > 0
    assert set(r["stages_ms"]) == STAGE_KEYS
    for name in ("fusion", "nms", "stage1", "stage2", "stage3", "update"):
        assert r["stages_ms"][name]["async"]["max"] == 0.0          # sync-only stages
    assert r["stages_ms"]["async"]["sync"]["max"] == 0.0
    assert r["stages_ms"]["gaam"]["sync"]["max"] > 0.0              # there are mixed detections to refine
    assert sum(row["share"] for row in r["stages_ms"].values()) == pytest.approx(1.0)
    assert r["peak_rss_mb"] > 10
    env = r["environment"]
    assert env["threads"]["variables"] == {k: "1" for k in THREAD_VARIABLES}
    assert env["numpy"] == np.__version__


def test_cli_json_line_nuscenes_pinned_single_threaded():
    """The real command in a fresh process: pinned, variables set before numpy, one JSON line on stdout."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    for name in THREAD_VARIABLES:
        env.pop(name, None)
    proc = subprocess.run([sys.executable, "-m", "fusion_poly_ros.cli", "bench", "--ticks", "4", "--warmup", "2",
                           "--json"], capture_output=True, text=True, env=env, timeout=120, check=True)
    lines = proc.stdout.splitlines()
    assert len(lines) == 1
    r = json.loads(lines[0])
    _check_report(r, 2, 2)
    assert r["scenario"] == "nuscenes" and r["long"] is None
    assert r["environment"]["threads"]["set_before_numpy"] is True
    if hasattr(os, "sched_setaffinity"):
        assert r["environment"]["pinned_cpu"] in os.sched_getaffinity(0)
    sc = r["scene"]
    assert 220 < sc["dets3d_per_sync"] < 400          # nuScenes density before score filtering
    assert 35 < sc["mixed_per_sync"] < 90              # ~60 matched to 2D
    assert 30 < sc["dets2d_per_camera"] < 55           # ~40 per camera


@pytest.mark.parametrize("scenario, lo, hi", [("dense", 700, 1100), ("sparse", 15, 80)])
def test_in_process_scenarios(scenario, lo, hi, capsys):
    status = cli.main(["bench", "--scenario", scenario, "--ticks", "4", "--warmup", "2", "--json", "--no-pin"])
    assert status == 0
    r = json.loads(capsys.readouterr().out)
    _check_report(r, 2, 2)
    assert r["scenario"] == scenario and r["environment"]["pinned_cpu"] is None
    assert lo < r["scene"]["dets3d_per_sync"] < hi


def test_long_run_samples_rss_and_the_table(monkeypatch):
    monkeypatch.setattr(bench, "RSS_EVERY", 2)
    r = bench.run_benchmark(bench.BenchOptions("sparse", ticks=4, warmup=2, long_ticks=10), progress=False)
    long = r["long"]
    assert long["ticks"] == 10 and long["every"] == 2
    assert len(long["rss_mb"]) == len(long["tracks"]) == 6          # start + every 2 ticks
    assert long["warmup_ticks"] == 2
    assert long["growth_mb"] == pytest.approx(long["rss_mb"][-1] - long["rss_mb"][1])
    table = bench.format_report(r)
    assert "not pinned" in table and "long run: 10 ticks" in table
    for name in STAGE_KEYS:
        assert f"\n  {name} " in table


def test_profile_writes_pstats_and_lists_the_core(tmp_path):
    path = tmp_path / "core.prof"
    r = bench.run_benchmark(bench.BenchOptions("sparse", ticks=2, warmup=2, profile=str(path)), progress=False)
    assert path.stat().st_size > 0
    top = r["profile"]["top_own_time"]
    assert len(top) == 15 and all(row["calls"] > 0 for row in top)
    assert "profile (cProfile" in bench.format_report(r)


def test_bad_options_are_user_errors(capsys):
    assert cli.main(["bench", "--ticks", "1", "--no-pin"]) == 2
    assert "--ticks must be at least 2" in capsys.readouterr().err
    assert cli.main(["bench", "--ticks", "2", "--config", "/nonexistent.yaml", "--no-pin"]) == 2
    assert "cannot read config" in capsys.readouterr().err


def test_node_flag_dispatches_to_the_node_bench(monkeypatch):
    node = pytest.importorskip("fusion_poly_ros.bench.node")
    seen = []
    monkeypatch.setattr(node, "run", lambda args: seen.append(args) or 0)
    assert cli.main(["bench", "--node", "--no-pin"]) == 0
    assert len(seen) == 1 and seen[0].node and "threads" in seen[0].environment


def test_scene_is_deterministic_per_seed():
    a, b, c = (Scene(SCENARIOS["nuscenes"], seed=s).ticks() for s in (3, 3, 4))
    for _ in range(3):
        ta, tb, tc = next(a), next(b), next(c)
        assert ta.stamp == tb.stamp == tc.stamp
        assert np.array_equal(ta.dets3d.boxes, tb.dets3d.boxes)
        for ca, cb in zip(ta.cameras, tb.cameras):
            assert ca.stamp == cb.stamp and np.array_equal(ca.dets.boxes, cb.dets.boxes)
    assert not np.array_equal(ta.dets3d.boxes[:5], tc.dets3d.boxes[:5])


def test_stream_alternates_sync_and_async_with_own_camera_stamps():
    ticks = Scene(SCENARIOS["sparse"], seed=0).ticks()
    first = [next(ticks) for _ in range(4)]
    assert [t.sync for t in first] == [True, False, True, False]
    assert [t.stamp for t in first] == [0.0, 0.25, 0.5, 0.75]
    assert len(first[1].dets3d) == 0
    offsets = [cam.stamp - first[1].stamp for cam in first[1].cameras]
    assert len(set(offsets)) == 6 and max(map(abs, offsets)) <= 0.025


def test_builtin_rig_is_the_nuscenes_sample():
    rig = load_rig()
    assert tuple(c.name for c in rig) == CAMERAS
    front = rig[0]
    assert front.K[0, 0] == pytest.approx(1266.417203046554)
    assert np.allclose(front.cam_to_ego[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=0.02)   # looks forward
    if RIG_FILE.exists():
        from_file = load_rig(RIG_FILE)
        for a, b in zip(rig, from_file):
            assert a.name == b.name
            assert np.allclose(a.K, b.K) and np.allclose(a.cam_to_ego, b.cam_to_ego)
