"""The fast engine: the devkit's TrackingEval (config tracking_nips_2019) on numpy arrays, same numbers."""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from fusion_poly_ros.core.types import CLASSES

from .data import Boxes, build_tracks, load_tables, prediction_boxes
from .matching import gated_pairs, match_lanes, predictions_per_lane
from .metrics import lanes_of, metric_data, per_threshold, summarise, thresholds_per_class
from .settings import config_dict
from .submission import load_submission, validate_submission


@dataclass(frozen=True)
class FastResult:
    summary: dict       # metrics_summary.json content
    details: dict       # metrics_details.json content


def evaluate_fast(results: str | Path, dataroot: str | Path, version: str, split: str) -> FastResult:
    """Evaluate a tracking submission file against the split's GT; raises UserError on bad input."""
    start = time.time()
    data = load_submission(results)
    tables = load_tables(dataroot, version, split)
    validate_submission(data, results, tables.frames.sample_tokens)
    summary, details = evaluate_arrays(tables, data["results"])
    summary["eval_time"] = time.time() - start
    summary["cfg"] = config_dict()
    summary["meta"] = dict(data["meta"])
    return FastResult(summary, details)


def evaluate_arrays(tables, results: Mapping[str, list]) -> tuple[dict, dict]:
    """(summary without eval_time/cfg/meta, details) of validated `results` against loaded tables."""
    gt = build_tracks(tables.gt, tables.frames, tables.racks, average_scores=False)
    pred = build_tracks(prediction_boxes(results), tables.frames, tables.racks, average_scores=True)
    n_obj = int(gt.track.max(initial=-1)) + 1
    n_hyp = int(pred.track.max(initial=-1)) + 1
    obj_label = np.zeros(max(n_obj, 1), dtype=np.int64)
    obj_label[gt.track] = gt.label
    pairs = gated_pairs(gt, pred, len(CLASSES))
    everyone = np.ones(len(pred), dtype=np.int64)
    first = match_lanes(pairs, np.ones(len(pairs), dtype=np.int64), n_obj, n_hyp,
                        predictions_per_lane(gt, pred, everyone, len(CLASSES)))
    thresholds = thresholds_per_class(first, gt, obj_label)
    main = match_lanes(pairs, lanes_of(pairs.label, pairs.score, thresholds), n_obj, n_hyp,
                       predictions_per_lane(gt, pred, lanes_of(pred.label, pred.score, thresholds), len(CLASSES)))
    values = per_threshold(gt, pred, main, thresholds, obj_label, n_obj)
    details = metric_data(thresholds, values, gt)
    return summarise(details), {c: {k: np.asarray(v, dtype=np.float64).tolist() for k, v in md.items()}
                                for c, md in details.items()}
