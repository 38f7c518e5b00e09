"""nuScenes tracking evaluation (config tracking_nips_2019): the fast engine or the official devkit.

Both engines share the submission checks and write metrics_summary.json / metrics_details.json in the
devkit's schema; the fast engine (fusion_poly_ros.tracking_eval) gives the devkit's numbers.
"""
from __future__ import annotations

import contextlib
import io
import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from fusion_poly_ros.core.types import CLASSES
from fusion_poly_ros.errors import UserError

EVAL_CONFIG = "tracking_nips_2019"
METRICS = ("amota", "amotp", "mota", "ids", "fp", "fn")
COUNT_METRICS = ("ids", "fp", "fn")
SUMMARY_JSON = "metrics_summary.json"
DETAILS_JSON = "metrics_details.json"
CHART_PNG = "metrics_per_class.png"
ENGINES = ("fast", "devkit")


@dataclass(frozen=True)
class EvalResult:
    """Overall and per-class metrics (AMOTA, AMOTP, MOTA as fractions; IDS, FP, FN as counts)."""

    overall: dict[str, float]
    per_class: dict[str, dict[str, float]]   # class -> metric -> value (NaN: class absent from GT)
    summary: dict                            # the devkit's serialised TrackingMetrics
    out_dir: Path | None


def _devkit():
    try:
        from nuscenes.eval.common.config import config_factory
        from nuscenes.eval.tracking.evaluate import TrackingEval
    except ImportError as exc:
        raise UserError("evaluation needs the nuScenes devkit (the 'eval' extra): "
                        f"pip install -e '.[eval]' ({exc})") from exc
    return config_factory, TrackingEval


def evaluate(results: str | Path, dataroot: str | Path, version: str, split: str,
             out_dir: str | Path | None = None, verbose: bool = False, jobs: int = 1,
             engine: str = "fast") -> EvalResult:
    """Evaluate a submission; write metrics JSONs and a per-class chart to `out_dir`.

    engine "fast" is our vectorised implementation; "devkit" runs the devkit's TrackingEval, whose per-class
    accumulation (the expensive part) then runs in `jobs` forked processes and is aggregated as sequentially.
    """
    if engine not in ENGINES:
        raise UserError(f"unknown evaluation engine {engine!r}; expected one of {', '.join(ENGINES)}")
    results = Path(results)
    out = Path(out_dir) if out_dir is not None else results.with_name(results.stem + "_eval")
    if engine == "fast":
        from fusion_poly_ros.tracking_eval.engine import evaluate_fast
        fast = evaluate_fast(results, dataroot, version, split)
        summary, details = fast.summary, fast.details
    else:
        summary, details = _evaluate_devkit(results, dataroot, version, split, out, verbose, jobs)
    out.mkdir(parents=True, exist_ok=True)
    (out / SUMMARY_JSON).write_text(json.dumps(summary, indent=2, sort_keys=True))
    (out / DETAILS_JSON).write_text(json.dumps(details, indent=2, sort_keys=True))
    result = _result(summary, out)
    plot_per_class(result, out / CHART_PNG)
    return result


def _evaluate_devkit(results: Path, dataroot, version: str, split: str, out: Path, verbose: bool,
                     jobs: int) -> tuple[dict, dict]:
    """(summary, details) from the devkit's TrackingEval, after the shared submission checks."""
    from fusion_poly_ros.tracking_eval.data import split_sample_tokens
    from fusion_poly_ros.tracking_eval.submission import load_checked
    load_checked(results, split_sample_tokens(dataroot, version, split))
    config_factory, TrackingEval = _devkit()
    out.mkdir(parents=True, exist_ok=True)
    cfg = config_factory(EVAL_CONFIG)
    quiet = contextlib.ExitStack()
    if not verbose:
        quiet.enter_context(contextlib.redirect_stdout(io.StringIO()))
        quiet.enter_context(contextlib.redirect_stderr(io.StringIO()))
    try:
        with quiet, warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            ev = TrackingEval(cfg, str(results), split, str(out), version, str(dataroot), verbose=verbose)
            metrics, details = _evaluate(ev, jobs)
    except AssertionError as exc:
        raise UserError(f"the devkit rejected {results} for {version}/{split}: {exc or 'assertion failed'}"
                        ) from exc
    summary = metrics.serialize()
    summary["meta"] = dict(ev.meta)
    return summary, details.serialize()


_FORKED_EVAL: list = []     # the TrackingEval that forked class workers inherit


def _evaluate(ev, jobs: int):
    """ev.evaluate(), with each class's TrackingEvaluation.accumulate() computed in a pool of `jobs`."""
    if jobs <= 1:
        return ev.evaluate()
    import multiprocessing

    import nuscenes.eval.tracking.evaluate as devkit
    _FORKED_EVAL[:] = [ev]
    try:
        with multiprocessing.get_context("fork").Pool(min(jobs, len(ev.cfg.class_names))) as pool:
            per_class = dict(zip(ev.cfg.class_names, pool.map(_accumulate_class, ev.cfg.class_names, chunksize=1)))
    finally:
        _FORKED_EVAL.clear()
    original = devkit.TrackingEvaluation
    devkit.TrackingEvaluation = _Accumulated(per_class)   # evaluate() builds one per class and accumulates it
    try:
        return ev.evaluate()
    finally:
        devkit.TrackingEvaluation = original


def _accumulate_class(class_name: str):
    from nuscenes.eval.tracking.algo import TrackingEvaluation
    from nuscenes.eval.tracking.data_classes import TrackingMetricData
    ev = _FORKED_EVAL[0]
    cfg = ev.cfg
    return TrackingEvaluation(ev.tracks_gt, ev.tracks_pred, class_name, cfg.dist_fcn_callable, cfg.dist_th_tp,
                              cfg.min_recall, num_thresholds=TrackingMetricData.nelem,
                              metric_worst=cfg.metric_worst, verbose=False, output_dir=ev.output_dir,
                              render_classes=ev.render_classes).accumulate()


class _Accumulated:
    """Stands in for the devkit's TrackingEvaluation class: returns precomputed per-class metric data."""

    def __init__(self, per_class: Mapping[str, Any]) -> None:
        self.per_class = per_class

    def __call__(self, tracks_gt, tracks_pred, class_name: str, *args, **kwargs) -> "_Done":
        return _Done(self.per_class[class_name])


@dataclass(frozen=True)
class _Done:
    data: Any

    def accumulate(self) -> Any:
        return self.data


def _result(summary: Mapping[str, Any], out: Path | None) -> EvalResult:
    labels = summary["label_metrics"]
    per_class = {c: {m: float(labels[m].get(c, math.nan)) for m in METRICS} for c in CLASSES}
    overall = {m: float(summary[m]) for m in METRICS}
    return EvalResult(overall, per_class, dict(summary), out)


def load_result(out_dir: str | Path) -> EvalResult:
    """An EvalResult from a metrics_summary.json written earlier."""
    path = Path(out_dir) / SUMMARY_JSON
    try:
        return _result(json.loads(path.read_text()), Path(out_dir))
    except (OSError, ValueError, KeyError) as exc:
        raise UserError(f"{path}: not a readable metrics summary ({exc})") from exc


def format_table(result: EvalResult) -> str:
    """Per-class and overall metrics as a fixed-width text table."""
    head = f"{'class':<11}" + "".join(f"{m.upper():>8}" for m in METRICS)
    rows = [head, "-" * len(head)]
    for name, values in list(result.per_class.items()) + [("overall", result.overall)]:
        rows.append(f"{name:<11}" + "".join(_cell(m, values[m]) for m in METRICS))
    return "\n".join(rows)


def _cell(metric: str, value: float) -> str:
    if math.isnan(value):
        return f"{'-':>8}"
    if metric in COUNT_METRICS:
        return f"{int(value):>8d}"
    return f"{value:>8.3f}"


def plot_per_class(result: EvalResult, path: str | Path) -> None:
    """PNG: AMOTA / MOTA / AMOTP bars per class, and IDS / FP / FN bars per class (matplotlib Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    names = list(result.per_class)
    x = np.arange(len(names))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for k, metric in enumerate(("amota", "mota", "amotp")):
        values = [result.per_class[c][metric] for c in names]
        top.bar(x + (k - 1) * 0.27, np.nan_to_num(values), 0.27, label=metric.upper())
    top.set_ylabel("fraction (AMOTP in m)")
    top.set_title(f"nuScenes tracking: AMOTA {result.overall['amota']:.3f}, MOTA {result.overall['mota']:.3f}")
    top.legend(ncol=3)
    top.grid(axis="y", alpha=0.3)
    for k, metric in enumerate(COUNT_METRICS):
        values = [result.per_class[c][metric] for c in names]
        bottom.bar(x + (k - 1) * 0.27, np.nan_to_num(values), 0.27, label=metric.upper())
    bottom.set_ylabel("count")
    bottom.legend(ncol=3)
    bottom.grid(axis="y", alpha=0.3)
    bottom.set_xticks(x, names, rotation=20)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
