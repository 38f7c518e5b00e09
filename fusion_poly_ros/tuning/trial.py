"""One trial of `fusion-poly tune`: replay a split's bags with a candidate config, score it with the fast engine.

Runs inside a Ray worker: the bags and the nuScenes tables are read there from their paths.
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from fusion_poly_ros.core.config import from_dict
from fusion_poly_ros.core.types import CLASSES
from fusion_poly_ros.nuscenes.formats import DEFAULT_META

from .space import Dimension, apply


@dataclass(frozen=True)
class Split:
    """The bags to replay (one scene each) and the tables and split they are scored against."""

    bags: tuple[str, ...]
    dataroot: str
    version: str
    split: str


@functools.lru_cache(maxsize=4)
def _tables(dataroot: str, version: str, split: str):
    from fusion_poly_ros.tracking_eval.data import load_tables
    return load_tables(dataroot, version, split)


def objective_classes(dims: Sequence[Dimension]) -> list[str]:
    """The classes whose AMOTA is the objective: those of per-class dimensions (none: overall AMOTA)."""
    return list(dict.fromkeys(d.cls for d in dims if d.cls))


def objective(metrics: Mapping[str, float], classes: Sequence[str]) -> float:
    """Mean AMOTA of `classes`, or the overall AMOTA when no class is named."""
    if not classes:
        return float(metrics["amota"])
    return sum(float(metrics[f"amota.{c}"]) for c in classes) / len(classes)


def run_trial(split: Split, base: Mapping[str, Any], dims: Sequence[Dimension],
              values: Mapping[str, float]) -> dict[str, float]:
    """AMOTA overall and per class (keys "amota", "amota.<class>"), the objective and the trial's seconds."""
    from fusion_poly_ros.bags.replay import replay_bag, submission_results
    from fusion_poly_ros.tracking_eval.engine import evaluate_arrays
    from fusion_poly_ros.tracking_eval.submission import validate_submission
    start = time.perf_counter()
    config = from_dict(apply(base, dims, values), "trial config")
    results = submission_results([replay_bag(b, config) for b in split.bags])
    tables = _tables(split.dataroot, split.version, split.split)
    validate_submission({"meta": DEFAULT_META, "results": results}, "trial submission", tables.frames.sample_tokens)
    summary, _ = evaluate_arrays(tables, results)
    metrics = {"amota": float(summary["amota"])}
    metrics.update({f"amota.{c}": float(summary["label_metrics"]["amota"][c]) for c in CLASSES})
    metrics["objective"] = objective(metrics, objective_classes(dims))
    metrics["seconds"] = time.perf_counter() - start
    return metrics
