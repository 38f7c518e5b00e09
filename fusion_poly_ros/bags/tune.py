"""`fusion-poly tune`: search tracker parameters with Ray Tune (Optuna's TPE sampler), each trial = replay + fast eval.

A parameter is a per-class key of the `classes` section (`sf_thre_3d`, `theta_fm`, `sigma_sync`, `alpha`, ...),
tuned separately for every class in `classes` (one search variable per class), or a global numeric key given
as `section.key` (`fate.camera_center_std_px`). The objective is AMOTA: the mean AMOTA of the tuned classes when
a per-class parameter is tuned, the overall AMOTA otherwise. Trials run as Ray tasks that read the bags from
their paths (local `ray.init()` with `jobs` CPUs, or a cluster at `address`); suggestions come in batches of
`jobs` and each batch is told to the sampler whole, so a seed gives the same trials whatever finishes first.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Sequence

import yaml

from fusion_poly_ros.core.config import ClassParams, ConfigError, from_dict, load_config, SECTIONS
from fusion_poly_ros.core.types import CLASSES
from fusion_poly_ros.errors import UserError

from .bagio import find_bags

_PER_CLASS = {f.name: f.metadata["spec"] for f in fields(ClassParams)}
_GLOBAL = {f"{name}.{f.name}": f.metadata["spec"] for name, kind in SECTIONS.items() for f in fields(kind)}
_SPREAD = 0.5          # default range: the current value +- 50 %, inside the key's valid range


@dataclass(frozen=True)
class Variable:
    """One search variable: a key (with its class for per-class keys) and its range."""

    key: str
    cls: str | None
    low: float
    high: float
    integer: bool

    @property
    def name(self) -> str:
        return f"{self.cls}.{self.key}" if self.cls else self.key


@dataclass(frozen=True)
class Trial:
    number: int
    params: dict[str, float]
    amota: float                               # the objective (NaN if the trial failed)
    per_class: dict[str, float] = field(default_factory=dict)
    error: str = ""


def search_space(base_raw: dict, params: Sequence[str], classes: Sequence[str]) -> list[Variable]:
    """Variables for `NAME` or `NAME=LOW:HIGH` entries; per-class keys get one variable per class."""
    out = []
    for text in params:
        key, _, bounds = text.partition("=")
        spec = _PER_CLASS.get(key) or _GLOBAL.get(key)
        if spec is None or spec.kind not in (int, float):
            known = sorted(k for k, s in {**_PER_CLASS, **_GLOBAL}.items() if s.kind in (int, float))
            raise UserError(f"--param {key!r} is not a numeric config key (known: {', '.join(known)})")
        for cls in (classes if key in _PER_CLASS else [None]):
            current = base_raw["classes"][cls][key] if cls else _global_value(base_raw, key)
            low, high = _bounds(bounds, current, spec, text)
            out.append(Variable(key, cls, low, high, spec.kind is int))
    if not out:
        raise UserError("tune needs at least one --param")
    return out


def _global_value(raw: dict, key: str) -> float:
    section, name = key.split(".", 1)
    return raw[section][name]


def _bounds(text: str, current: float, spec, where: str) -> tuple[float, float]:
    if text:
        try:
            low, high = (float(v) for v in text.split(":"))
        except ValueError:
            raise UserError(f"--param {where}: expected NAME=LOW:HIGH") from None
    else:
        low, high = current * (1 - _SPREAD), current * (1 + _SPREAD)
        if current == 0:
            low, high = spec.low, spec.high
        low, high = max(low, spec.low), min(high, spec.high)
    if not (spec.low <= low < high <= spec.high) or (spec.above and low <= spec.low):
        raise UserError(f"--param {where}: range [{low:g}, {high:g}] must be increasing and inside "
                        f"{spec.range_text()}")
    return (math.ceil(low), math.floor(high)) if spec.kind is int else (low, high)


def apply(base_raw: dict, variables: Sequence[Variable], values: dict[str, float]) -> dict:
    """A copy of the YAML dict with the variables set (ints stay ints)."""
    raw = copy.deepcopy(base_raw)
    for v in variables:
        value = int(round(values[v.name])) if v.integer else float(values[v.name])
        if v.cls:
            raw["classes"][v.cls][v.key] = value
        else:
            section, name = v.key.split(".", 1)
            raw[section][name] = value
    return raw


@dataclass(frozen=True)
class TuneJob:
    """What every trial needs; plain data, shipped to the Ray workers."""

    base_raw: dict
    variables: tuple[Variable, ...]
    bags: tuple[str, ...]
    dataroot: str
    version: str
    split: str
    objective_classes: tuple[str, ...]     # empty: overall AMOTA


def run_trial(job: TuneJob, values: dict[str, float]) -> tuple[float, dict[str, float]]:
    """Replay every bag with the trial's config and evaluate with the fast engine: (objective, AMOTA per class)."""
    from fusion_poly_ros.tracking_eval.data import load_tables
    from fusion_poly_ros.tracking_eval.engine import evaluate_arrays
    from fusion_poly_ros.tracking_eval.submission import validate_submission

    from .replay import ReplaySettings, replay_bag, submission_results
    config = from_dict(apply(job.base_raw, job.variables, values), "<trial>")
    bags = [replay_bag(b, config, ReplaySettings()) for b in job.bags]
    results = submission_results(bags)
    tables = load_tables(job.dataroot, job.version, job.split)
    validate_submission({"meta": {}, "results": results}, "<trial>", tables.frames.sample_tokens)
    summary, _ = evaluate_arrays(tables, results)
    per_class = {c: summary["label_metrics"]["amota"][c] for c in CLASSES}
    if job.objective_classes:
        scores = [per_class[c] for c in job.objective_classes]
        objective = math.nan if any(math.isnan(s) for s in scores) else sum(scores) / len(scores)
    else:
        objective = summary["amota"]
    return objective, per_class


def make_job(base_config: str | Path, params: Sequence[str], classes: Sequence[str], bags: Sequence[str | Path],
             dataroot: str | Path, version: str, split: str) -> TuneJob:
    """Validate the inputs on the driver (base YAML, parameter names and ranges, bags) into a TuneJob."""
    try:
        base_raw = yaml.safe_load(Path(base_config).read_text())
        load_config(base_config)
    except (OSError, ConfigError, yaml.YAMLError) as exc:
        raise UserError(f"tune: base config: {exc}") from exc
    unknown = [c for c in classes if c not in CLASSES]
    if unknown:
        raise UserError(f"--classes: unknown class {unknown[0]!r} (known: {', '.join(CLASSES)})")
    variables = tuple(search_space(base_raw, params, classes))
    per_class = any(v.cls for v in variables)
    return TuneJob(base_raw, variables, tuple(str(b) for b in find_bags(bags)), str(dataroot), version, split,
                   tuple(classes) if per_class else ())


def best_yaml(job: TuneJob, best: Trial, path: Path, source: str) -> Path:
    """Write the base YAML with the best values; it must load with the strict loader."""
    raw = apply(job.base_raw, job.variables, best.params)
    from_dict(raw, source)
    header = (f"# Tuned by `fusion-poly tune` from {source}: trial {best.number}, objective AMOTA "
              f"{best.amota:.4f}.\n# Tuned: " + ", ".join(f"{k} = {v:.6g}" for k, v in best.params.items()) + "\n")
    path.write_text(header + yaml.safe_dump(raw, sort_keys=False))
    load_config(path)
    return path
