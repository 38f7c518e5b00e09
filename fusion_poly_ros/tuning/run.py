"""`fusion-poly tune` end to end: space, Ray session, search, report."""
from __future__ import annotations

import shlex
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from fusion_poly_ros.bags.bagio import find_bags
from fusion_poly_ros.core.config import TrackerConfig

from . import report
from .search import TrialRecord, run_search
from .session import ray_session
from .space import Dimension, parse_space
from .trial import Split, objective_classes


@dataclass(frozen=True)
class TuneOutcome:
    dims: list[Dimension]
    records: list[TrialRecord]
    best: TrialRecord | None
    out: Path

    @property
    def failed(self) -> list[TrialRecord]:
        return [r for r in self.records if not r.ok]


def tune(bags: Sequence[str | Path], dataroot: str | Path, version: str, split: str, config: TrackerConfig,
         params: Sequence[str], classes: Sequence[str] | None, out: str | Path, *, sampler: str = "optuna",
         trials: int = 20, points: int = 5, jobs: int = 1, seed: int = 0, address: str | None = None,
         ray_temp: str | Path | None = None, progress: bool = True, command: str = "") -> TuneOutcome:
    """Search the named parameters on the bags' split; writes best.yaml, trials.csv/.md and the plot to `out`.

    The bags are resolved here but read by the workers, from the same paths (on a cluster every node needs them).
    """
    base = config.raw
    dims = parse_space(params, classes, base)
    data = Split(tuple(str(Path(b).resolve()) for b in find_bags(bags)), str(Path(dataroot).resolve()), version, split)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="fptune-") as storage, ray_session(address, jobs, ray_temp):
        records = run_search(data, base, dims, sampler=sampler, trials=trials, jobs=jobs, seed=seed, points=points,
                             storage=Path(storage), progress=progress)
    best = report.best_trial(records)
    report.write_trials(out, records, dims)
    if best is not None:
        target = ", ".join(objective_classes(dims)) or "overall"
        header = (f"fusion-poly tune: best of {len(records)} trials (trial {best.number}), "
                  f"{target} AMOTA {best.metrics['objective']:.4f}\n" + (command and f"command: {command}"))
        report.write_best_yaml(out / report.BEST_YAML, base, dims, best, header)
        report.plot_trials(out / report.PLOT_PNG, records, dims)
    return TuneOutcome(dims, records, best, out)


def summary_lines(outcome: TuneOutcome) -> list[str]:
    """What the command prints: trials, failures with their errors, the best values against the base."""
    lines = [f"tune: {len(outcome.records)} trials, {len(outcome.failed)} failed"]
    lines += [f"tune: trial {r.number} failed: {r.error}" for r in outcome.failed]
    if outcome.best is None:
        what = "every trial failed" if outcome.records else "no trial finished"
        return lines + [f"tune: {what}; no best config written"]
    b = outcome.best
    lines += [f"tune: best trial {b.number}: objective {b.metrics['objective']:.4f}, overall AMOTA "
              f"{b.metrics['amota']:.4f}"]
    lines += [f"  {d.key}: {d.value(b.values[d.key]):g} (base {d.base:g})" for d in outcome.dims]
    lines += [f"tune: wrote {outcome.out / report.BEST_YAML}, {outcome.out / report.TRIALS_MD}, "
              f"{outcome.out / report.TRIALS_CSV}, {outcome.out / report.PLOT_PNG}"]
    return lines


def quoted_command(argv: Sequence[str]) -> str:
    return "fusion-poly " + " ".join(shlex.quote(a) for a in argv)
