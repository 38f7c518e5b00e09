"""The paper's ablation (Exp0..Exp7: async data, FACM, FATE, GAAM on/off) on the same bags, as a markdown table."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from fusion_poly_ros.core.config import TrackerConfig
from fusion_poly_ros.nuscenes.formats import write_submission

from .bagio import find_bags
from .evaluate import EvalResult, evaluate
from .replay import ReplayResult, ReplaySettings, replay_job, run_jobs, submission_results

SWITCHES = ("use_async", "facm", "fate", "gaam")


@dataclass(frozen=True)
class Experiment:
    name: str
    use_async: bool
    facm: bool
    fate: bool
    gaam: bool

    @property
    def switches(self) -> dict[str, bool]:
        return {k: getattr(self, k) for k in SWITCHES}


# The switch table of the paper's ablation (Table "Ablation experiment of Fusion-Poly on nuScenes val set").
EXPERIMENTS: tuple[Experiment, ...] = (
    Experiment("Exp0", False, False, False, False),
    Experiment("Exp1", False, True, False, False),
    Experiment("Exp2", False, True, True, False),
    Experiment("Exp3", False, True, True, True),
    Experiment("Exp4", True, False, False, False),
    Experiment("Exp5", True, True, False, False),
    Experiment("Exp6", True, True, True, False),
    Experiment("Exp7", True, True, True, True),
)


@dataclass(frozen=True)
class AblationRow:
    experiment: Experiment
    metrics: dict[str, float]        # overall AMOTA, AMOTP, MOTA, IDS, FP, FN
    ticks: dict[str, int]            # sync_ticks, async_ticks, tracks


def _eval_job(args: tuple) -> EvalResult:
    *positional, engine = args
    return evaluate(*positional, engine=engine)


def run_ablation(dataroot: str | Path, version: str, split: str, bags: Sequence[str | Path], out_dir: str | Path,
                 config: TrackerConfig, jobs: int = 1, experiments: Sequence[Experiment] = EXPERIMENTS,
                 progress: bool = True, engine: str = "fast") -> list[AblationRow]:
    """Replay the bags once per experiment, evaluate each (fast engine or devkit), write ablation.md and .json."""
    paths = find_bags(bags)
    out = Path(out_dir)
    settings = ReplaySettings()
    args = [(str(b), config.with_switches(**e.switches), settings) for e in experiments for b in paths]
    replays = run_jobs(replay_job, args, jobs, progress, "ablation replay")
    chunks = [replays[i * len(paths):(i + 1) * len(paths)] for i in range(len(experiments))]
    per_exp = [ReplayResult(c, submission_results(c)) for c in chunks]
    eval_args = []
    for e, r in zip(experiments, per_exp):
        write_submission(out / e.name / "results.json", r.results)
        eval_args.append((out / e.name / "results.json", dataroot, version, split, out / e.name / "eval", engine))
    eval_jobs = jobs if engine == "devkit" else 1       # the fast engine takes seconds: no process pool
    evals = run_jobs(_eval_job, eval_args, eval_jobs, progress, "ablation eval", "eval")
    rows = [AblationRow(e, ev.overall, {k: int(r.counts[k]) for k in ("sync_ticks", "async_ticks", "tracks")})
            for e, r, ev in zip(experiments, per_exp, evals)]
    (out / "ablation.md").write_text(markdown_table(rows) + "\n")
    (out / "ablation.json").write_text(json.dumps(
        [{"name": r.experiment.name, "switches": r.experiment.switches, "metrics": r.metrics, "ticks": r.ticks}
         for r in rows], indent=2))
    return rows


def markdown_table(rows: Sequence[AblationRow]) -> str:
    """The paper's layout: AMOTA and MOTA in %, AMOTP in m, IDS / FP / FN as counts."""
    head = ["Index", "Async. Data", "FACM", "FATE", "GAAM", "AMOTA", "AMOTP", "MOTA", "IDS", "FP", "FN"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for r in rows:
        m = r.metrics
        marks = ["✓" if v else "–" for v in r.experiment.switches.values()]
        cells = [r.experiment.name, *marks, f"{100 * m['amota']:.1f}", f"{m['amotp']:.3f}", f"{100 * m['mota']:.1f}",
                 f"{int(m['ids'])}", f"{int(m['fp'])}", f"{int(m['fn'])}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
