"""End-to-end demo: synth -> convert -> replay -> eval, plus the detections-as-tracks baseline and a BEV plot."""
from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from fusion_poly_ros.core.config import TrackerConfig
from fusion_poly_ros.nuscenes.synth import DETECTIONS_2D, DETECTIONS_3D, VERSION, generate
from fusion_poly_ros.nuscenes.tables import load_tables

from .baseline import detections_as_tracks
from .convert import convert
from .evaluate import EvalResult, evaluate
from .plots import plot_scene_bev
from .replay import ReplayResult, replay_bags

SPLIT = "val"
BEV_MIN_SCORE = 0.3


@dataclass(frozen=True)
class DemoResult:
    replay: ReplayResult
    tracker: EvalResult
    baseline: EvalResult
    bev_png: Path
    out: Path


def _fresh(*paths: Path) -> None:
    """Remove outputs of an earlier demo run (only the demo's own paths)."""
    for p in paths:
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def run_demo(out: str | Path, config: TrackerConfig, scenes: int, seed: int = 0, jobs: int = 1,
             progress: bool = True, engine: str = "fast") -> DemoResult:
    """Write data/, bags/, results.json, tracks.mcap, eval/, baseline/ and bev_<scene>.png under `out`."""
    out = Path(out)
    data, bags = out / "data", out / "bags"
    results, tracks_bag, baseline = out / "results.json", out / "tracks.mcap", out / "baseline_results.json"
    _fresh(data, bags, results, tracks_bag, baseline, out / "eval", out / "baseline_eval")
    generate(data, scenes=scenes, seed=seed, progress=progress)
    convert(data, VERSION, SPLIT, data / DETECTIONS_3D, data / DETECTIONS_2D, bags, with_gt=True,
            progress=progress)
    replay = replay_bags([bags], config, out=results, out_bag=tracks_bag, jobs=jobs, progress=progress)
    tracker_eval = evaluate(results, data, VERSION, SPLIT, out / "eval", jobs=jobs, engine=engine)
    tables = load_tables(data, VERSION, SPLIT, with_gt=True)
    detections_as_tracks(data / DETECTIONS_3D, tables.sample_tokens(), baseline)
    baseline_eval = evaluate(baseline, data, VERSION, SPLIT, out / "baseline_eval", jobs=jobs, engine=engine)
    scene = tables.scenes[0].name
    submitted = json.loads(results.read_text())["results"]
    bev = plot_scene_bev(tables, scene, submitted, out / f"bev_{scene}.png", min_score=BEV_MIN_SCORE)
    return DemoResult(replay, tracker_eval, baseline_eval, bev, out)
