"""The paper's ablation (Exp0..Exp7: async data, FACM, FATE, GAAM on/off, the image-plane motion update off as in
the paper) on the same bags, Exp8 (the full configuration with the motion update: the shipped config), and with
12 Hz bags of the same scenes Exp9 / Exp10: every camera image, without and with the update; as a markdown table."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from fusion_poly_ros.core.config import TrackerConfig, from_dict
from fusion_poly_ros.errors import UserError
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
    camera_hz: int = 4                    # 12: replays the 12 Hz bags
    camera_update: bool = False           # fate.camera_motion_update (off in the paper's rows)

    @property
    def switches(self) -> dict[str, bool]:
        return {k: getattr(self, k) for k in SWITCHES}

    @property
    def label(self) -> str:
        """The table's index cell: the name, with the camera stream and the motion update unless a paper row."""
        if not self.camera_update and self.camera_hz == 4:
            return self.name
        update = "2D motion update" if self.camera_update else "no 2D update"
        return f"{self.name} ({self.camera_hz} Hz 2D, {update})"

    def config(self, base: TrackerConfig) -> TrackerConfig:
        cfg = base.with_switches(**self.switches)
        if cfg.fate.camera_motion_update == self.camera_update:
            return cfg
        raw = cfg.raw
        raw["fate"]["camera_motion_update"] = self.camera_update
        return from_dict(raw, cfg.source)


# The switch table of the paper's ablation (Table "Ablation experiment of Fusion-Poly on nuScenes val set"),
# without the motion update (the paper has none).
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
# The full configuration with the motion update on the 4 Hz stream: config/nuscenes.yaml.
EXPERIMENTS_UPDATE: tuple[Experiment, ...] = (Experiment("Exp8", True, True, True, True, camera_update=True),)
# The full configuration on the 12 Hz camera stream (run when 12 Hz bags are given).
EXPERIMENTS_12HZ: tuple[Experiment, ...] = (
    Experiment("Exp9", True, True, True, True, camera_hz=12, camera_update=False),
    Experiment("Exp10", True, True, True, True, camera_hz=12, camera_update=True),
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
                 config: TrackerConfig, jobs: int = 1, experiments: Sequence[Experiment] | None = None,
                 progress: bool = True, bags_12hz: Sequence[str | Path] | None = None,
                 engine: str = "fast") -> list[AblationRow]:
    """Replay the bags once per experiment, evaluate each (fast engine or devkit), write ablation.md and .json.

    experiments: default Exp0..Exp8, and Exp9, Exp10 when `bags_12hz` (12 Hz bags of the same scenes) is given.
    """
    if experiments is None:
        experiments = EXPERIMENTS + EXPERIMENTS_UPDATE + (EXPERIMENTS_12HZ if bags_12hz else ())
    twelve = any(e.camera_hz == 12 for e in experiments)
    if twelve and not bags_12hz:
        raise UserError("the 12 Hz experiments need --bags-12hz")
    streams = {4: find_bags(bags), **({12: find_bags(bags_12hz)} if twelve else {})}
    out = Path(out_dir)
    settings = ReplaySettings()
    args = [(str(b), e.config(config), settings) for e in experiments for b in streams[e.camera_hz]]
    replays = run_jobs(replay_job, args, jobs, progress, "ablation replay")
    ends = np.cumsum([0] + [len(streams[e.camera_hz]) for e in experiments])
    chunks = [replays[a:b] for a, b in zip(ends[:-1], ends[1:])]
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
        [{"name": r.experiment.name, "switches": r.experiment.switches, "camera_hz": r.experiment.camera_hz,
          "camera_update": r.experiment.camera_update, "metrics": r.metrics, "ticks": r.ticks}
         for r in rows], indent=2))
    return rows


def markdown_table(rows: Sequence[AblationRow]) -> str:
    """The paper's layout: AMOTA and MOTA in %, AMOTP in m, IDS / FP / FN as counts."""
    head = ["Index", "Async. Data", "FACM", "FATE", "GAAM", "AMOTA", "AMOTP", "MOTA", "IDS", "FP", "FN"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for r in rows:
        m = r.metrics
        marks = ["✓" if v else "–" for v in r.experiment.switches.values()]
        cells = [r.experiment.label, *marks, f"{100 * m['amota']:.1f}", f"{m['amotp']:.3f}", f"{100 * m['mota']:.1f}",
                 f"{int(m['ids'])}", f"{int(m['fp'])}", f"{int(m['fn'])}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
