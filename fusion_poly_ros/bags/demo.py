"""End-to-end demo: synth -> convert -> replay -> eval, plus the detections-as-tracks baseline and a BEV plot."""
from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from fusion_poly_ros.core.config import TrackerConfig
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.nuscenes.synth import DETECTIONS_2D, DETECTIONS_3D, VERSION, generate
from fusion_poly_ros.nuscenes.tables import load_tables

from .baseline import detections_as_tracks
from .convert import convert
from .evaluate import EvalResult, evaluate
from .plots import plot_scene_bev
from .replay import ReplayResult, replay_bags

SPLIT = "val"
BEV_MIN_SCORE = 0.3
MARKER = ".fusion-poly-demo"          # written into every output directory the demo created


@dataclass(frozen=True)
class DemoResult:
    replay: ReplayResult
    tracker: EvalResult
    baseline: EvalResult
    bev_png: Path
    out: Path


def prepare_out(out: Path, outputs: list[Path], force: bool) -> None:
    """Make `out` ready for a demo run without ever deleting what the demo did not write.

    A missing or empty directory is created and marked; in a marked one (an earlier demo's) the demo's own
    outputs are removed. Any other non-empty directory is refused, or with `force` used as long as none of
    the demo's output paths exists in it.
    """
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a directory")
    if (out / MARKER).is_file():
        for p in outputs:
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
        return
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise UserError(f"--out {out}: directory is not empty and was not created by the demo; "
                            "choose a new directory, or pass --force to write into it")
        taken = [str(p) for p in outputs if p.exists()]
        if taken:
            raise UserError(f"--out {out}: would overwrite {', '.join(taken)}, which the demo did not create; "
                            "choose a new directory")
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("created by fusion-poly demo: its outputs here are replaced by the next run\n")


def run_demo(out: str | Path, config: TrackerConfig, scenes: int, seed: int = 0, jobs: int = 1,
             progress: bool = True, force: bool = False) -> DemoResult:
    """Write data/, bags/, results.json, tracks.mcap, eval/, baseline/ and bev_<scene>.png under `out`."""
    out = Path(out)
    data, bags = out / "data", out / "bags"
    results, tracks_bag, baseline = out / "results.json", out / "tracks.mcap", out / "baseline_results.json"
    prepare_out(out, [data, bags, results, tracks_bag, baseline, out / "eval", out / "baseline_eval"], force)
    generate(data, scenes=scenes, seed=seed, progress=progress)
    convert(data, VERSION, SPLIT, data / DETECTIONS_3D, data / DETECTIONS_2D, bags, with_gt=True,
            progress=progress)
    replay = replay_bags([bags], config, out=results, out_bag=tracks_bag, jobs=jobs, progress=progress)
    tracker_eval = evaluate(results, data, VERSION, SPLIT, out / "eval", jobs=jobs)
    tables = load_tables(data, VERSION, SPLIT, with_gt=True)
    detections_as_tracks(data / DETECTIONS_3D, tables.sample_tokens(), baseline)
    baseline_eval = evaluate(baseline, data, VERSION, SPLIT, out / "baseline_eval", jobs=jobs)
    scene = tables.scenes[0].name
    submitted = json.loads(results.read_text())["results"]
    bev = plot_scene_bev(tables, scene, submitted, out / f"bev_{scene}.png", min_score=BEV_MIN_SCORE)
    return DemoResult(replay, tracker_eval, baseline_eval, bev, out)
