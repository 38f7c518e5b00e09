"""Recall thresholds, the per-threshold CLEAR-MOT / nuScenes metrics, and their summary, in the devkit's schema.

Definitions (nuScenes tracking benchmark; Stiefelhagen 2008 for MOTA/MOTP, Li 2009 for MT/ML, Weng 2019 for
AMOTA/AMOTP): per class, the scores of the matches made with no score cut, sorted, give the score thresholds
at 40 recall levels from 0.1 to 1 (by linear interpolation; levels above the recall reached are unachieved).
At each distinct threshold the boxes scoring at least that much are matched again, giving
MOTAR = max(0, 1 - (FN + IDS + FP - (1 - r) P) / (r P)) with r = TP / P, MOTA = max(0, 1 - (FN + IDS + FP) / P),
MOTP (mean matched distance), FAF (false positives per 100 frames), MT / ML (objects tracked in at least 80 %
/ under 20 % of their frames), FRAG (tracked-to-missed transitions inside an object's tracked span), TID
(frames from an object's first appearance to its first match) and LGD (its longest unmatched stretch), both
in seconds over the tracked objects. AMOTA / AMOTP average MOTAR / MOTP over the 40 levels (unachieved ones
count as 0 and 2 m); the other metrics are taken at the threshold of best MOTA.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .data import Boxes
from .matching import Matches
from .settings import (AVERAGE_OF, CLASS_NAMES, METRIC_WORST, MIN_RECALL, NUM_THRESHOLDS, PER_THRESHOLD,
                       SAMPLE_PERIOD, SUMMED, TRACKING_METRICS)

_MT, _ML = 0.8, 0.2


@dataclass(frozen=True)
class Thresholds:
    """Per class: the 40 thresholds and recall levels (high recall first, NaN = unachieved) and the distinct ones."""

    confidence: np.ndarray      # (classes, 40)
    recall_hypo: np.ndarray     # (classes, 40)
    distinct: list[np.ndarray]  # per class, ascending distinct achieved thresholds (the lanes)


def recall_thresholds(scores: np.ndarray, n_gt: int) -> tuple[np.ndarray, np.ndarray]:
    """Score thresholds at the recall levels, from the scores of the matches found without a score cut."""
    levels = np.linspace(MIN_RECALL, 1, NUM_THRESHOLDS).round(12)
    if len(scores) == 0:
        return np.full(NUM_THRESHOLDS, np.nan), np.full(NUM_THRESHOLDS, np.nan)
    ranked = np.sort(scores)[::-1]
    recall = np.arange(1, len(ranked) + 1) / n_gt
    thresholds = np.interp(levels, recall, ranked, right=0)
    thresholds[levels > recall.max()] = np.nan
    return thresholds[::-1].copy(), levels[::-1].copy()


def thresholds_per_class(first_pass: Matches, gt: Boxes, obj_label: np.ndarray) -> Thresholds:
    """Thresholds of every class from the non-switch matches of the pass without a score cut."""
    conf = np.full((len(CLASS_NAMES), NUM_THRESHOLDS), np.nan)
    rec = np.full((len(CLASS_NAMES), NUM_THRESHOLDS), np.nan)
    distinct = []
    n_gt = np.bincount(gt.label, minlength=len(CLASS_NAMES))
    label = obj_label[first_pass.obj]
    for c in range(len(CLASS_NAMES)):
        if n_gt[c] > 0:
            conf[c], rec[c] = recall_thresholds(first_pass.score[(label == c) & ~first_pass.switch], int(n_gt[c]))
        distinct.append(np.unique(conf[c][~np.isnan(conf[c])]))
    return Thresholds(conf, rec, distinct)


def lanes_of(label: np.ndarray, score: np.ndarray, thresholds: Thresholds) -> np.ndarray:
    """Per box (or pair): how many of its class's distinct thresholds its score reaches."""
    out = np.zeros(len(label), dtype=np.int64)
    for c, u in enumerate(thresholds.distinct):
        sel = label == c
        out[sel] = np.searchsorted(u, score[sel], side="right")
    return out


def per_threshold(gt: Boxes, pred: Boxes, matches: Matches, thresholds: Thresholds, obj_label: np.ndarray,
                  n_obj: int) -> dict[int, dict[str, np.ndarray]]:
    """Per class with distinct thresholds: metric name -> value at each distinct threshold (ascending)."""
    stats = _object_stats(gt, matches, obj_label, n_obj)
    frames = _frames_per_lane(gt, pred, thresholds)
    out = {}
    for c, u in enumerate(thresholds.distinct):
        if len(u) == 0:
            continue
        n = len(u)
        counts = {k: v[c, :n] for k, v in stats.items()}
        out[c] = _clear_metrics(counts, int(np.sum(gt.label == c)),
                                np.array([np.sum((pred.label == c) & (pred.score >= t)) for t in u]), frames[c][:n])
    return out


def _clear_metrics(s: dict[str, np.ndarray], n_gt: int, n_pred: np.ndarray, n_frames: np.ndarray) -> dict:
    tp, ids = s["tp"].astype(np.float64), s["ids"].astype(np.float64)
    fn = n_gt - tp - ids
    fp = n_pred - tp - ids
    with np.errstate(divide="ignore", invalid="ignore"):
        r = tp / n_gt
        nominator = (fn + ids + fp) - (1 - r) * n_gt
        denominator = r * n_gt
        motar = np.where(denominator == 0, np.nan, np.maximum(0, 1 - 1.0 * nominator / denominator))
        detections = tp + ids
        motp = np.where(detections == 0, np.nan, s["dsum"] / detections)
        tracked = s["tracked_objects"]
        tid = np.where(tracked == 0, np.nan, s["tid"] / tracked)
        lgd = np.where(tracked == 0, np.nan, s["lgd"] / tracked)
    return {"recall": detections / n_gt, "motar": motar, "gt": np.full(len(tp), float(n_gt)),
            "mota": np.maximum(0, 1. - (fn + ids + fp) / n_gt), "motp": motp, "mt": s["mt"], "ml": s["ml"],
            "faf": fp / n_frames * 100, "tp": tp, "fp": fp, "fn": fn, "ids": ids, "frag": s["frag"],
            "tid": tid, "lgd": lgd}


def _object_stats(gt: Boxes, m: Matches, obj_label: np.ndarray, n_obj: int) -> dict[str, np.ndarray]:
    """(classes, lanes) counts: TP, IDS, distance sum, MT, ML, FRAG, TID and LGD sums, tracked objects."""
    n_lanes = int(m.lane.max(initial=-1)) + 1
    shape = (len(CLASS_NAMES), max(n_lanes, 1))
    first_app = np.full(n_obj, np.iinfo(np.int64).max)
    np.minimum.at(first_app, gt.track, gt.frame)
    last_app = np.full(n_obj, -1)
    np.maximum.at(last_app, gt.track, gt.frame)
    freq = np.bincount(gt.track, minlength=n_obj)
    present = freq > 0
    if np.any(freq[present] != last_app[present] - first_app[present] + 1):
        raise RuntimeError("a GT track has a hole after interpolation")   # TID/LGD/FRAG below rely on none
    lane_cls = obj_label[m.obj] * shape[1] + m.lane
    flat = shape[0] * shape[1]

    def per_lane(weights, where=None) -> np.ndarray:
        keys = lane_cls if where is None else lane_cls[where]
        return np.bincount(keys, weights=weights, minlength=flat).reshape(shape)

    out = {"tp": per_lane(None, ~m.switch), "ids": per_lane(None, m.switch), "dsum": per_lane(m.dist)}
    order = np.lexsort((m.frame, m.obj, lane_cls))
    key = (lane_cls * n_obj + m.obj)[order]
    frame = m.frame[order]
    starts = np.r_[0, np.flatnonzero(np.diff(key)) + 1] if len(key) else np.zeros(0, dtype=np.int64)
    ends = np.r_[starts[1:], len(key)][:len(starts)] - 1
    obj = key[starts] % n_obj
    lane_of = key[starts] // n_obj
    step = np.diff(frame)
    inner = np.zeros(len(key), dtype=np.int64)
    inner[:-1] = np.where(key[1:] == key[:-1], step - 1, 0)
    hole_max = np.maximum.reduceat(inner, starts) if len(starts) else np.zeros(0, dtype=np.int64)
    holes = np.add.reduceat((inner > 0).astype(np.int64), starts) if len(starts) else hole_max
    lead = frame[starts] - first_app[obj]
    gap = np.maximum(np.maximum(lead, last_app[obj] - frame[ends]), hole_max)
    ratio = (ends - starts + 1) / freq[obj]

    def sum_by(values) -> np.ndarray:
        return np.bincount(lane_of, weights=values, minlength=flat).reshape(shape)

    out.update(frag=sum_by(holes), tid=sum_by(lead * SAMPLE_PERIOD), lgd=sum_by(gap * SAMPLE_PERIOD),
               tracked_objects=sum_by(None), mt=sum_by(ratio >= _MT))
    n_objects = np.bincount(obj_label[present.nonzero()[0]], minlength=shape[0]).astype(np.float64)
    out["ml"] = n_objects[:, None] - sum_by(ratio >= _ML)
    return out


def _frames_per_lane(gt: Boxes, pred: Boxes, thresholds: Thresholds) -> list[np.ndarray]:
    """Per class and distinct threshold: frames holding a GT box or a prediction that passes the threshold."""
    out = []
    for c, u in enumerate(thresholds.distinct):
        g, p = gt.label == c, pred.label == c
        with_gt = np.unique(gt.scene[g] * (1 << 32) + gt.frame[g])
        key = pred.scene[p] * (1 << 32) + pred.frame[p]
        best = {}
        if p.any():
            uk, inv = np.unique(key, return_inverse=True)
            top = np.full(len(uk), -np.inf)
            np.maximum.at(top, inv, pred.score[p])
            alone = ~np.isin(uk, with_gt)
            best = top[alone]
        extra = np.array([np.sum(best >= t) for t in u]) if len(best) else np.zeros(len(u))
        out.append(len(with_gt) + extra)
    return out


def metric_data(thresholds: Thresholds, values: dict[int, dict[str, np.ndarray]], gt: Boxes) -> dict[str, dict]:
    """metrics_details.json: per class the 40-long arrays of confidence, recall_hypo and every metric."""
    n_gt = np.bincount(gt.label, minlength=len(CLASS_NAMES))
    n_tracks = [len(np.unique(gt.track[gt.label == c])) for c in range(len(CLASS_NAMES))]
    details = {}
    for c, name in enumerate(CLASS_NAMES):
        md = {"confidence": thresholds.confidence[c], "recall_hypo": thresholds.recall_hypo[c]}
        if n_gt[c] == 0:
            md.update({m: np.full(NUM_THRESHOLDS, np.nan) for m in PER_THRESHOLD})
        elif c not in values:
            md.update({m: np.full(NUM_THRESHOLDS, _worst(m, int(n_gt[c]), n_tracks[c])) for m in PER_THRESHOLD})
        else:
            conf = thresholds.confidence[c]
            valid = conf[~np.isnan(conf)]
            reps = np.array([np.sum(valid == t) for t in thresholds.distinct[c]])
            pad = np.full(int(np.isnan(conf).sum()), np.nan)
            md.update({m: np.r_[pad, np.repeat(values[c][m], reps)] for m in PER_THRESHOLD})
        details[name] = md
    return details


def _worst(metric: str, n_gt: int, n_tracks: int) -> float:
    worst = METRIC_WORST[metric]
    if worst != -1:
        return float(worst)
    if metric == "ml":
        return float(n_tracks)
    if metric in ("gt", "fn"):
        return float(n_gt)
    return np.nan      # fp, ids, frag: unknown when no threshold is achieved


def summarise(details: dict[str, dict]) -> dict:
    """metrics_summary.json without eval_time / cfg / meta: label_metrics and the overall value of each metric."""
    label = {m: {c: np.nan for c in CLASS_NAMES} for m in TRACKING_METRICS}
    for c, md in details.items():
        mota = md["mota"]
        if not np.all(np.isnan(mota)):
            best = int(np.nanargmax(mota))
            for m in PER_THRESHOLD:
                label[m][c] = float(md[m][best])
        for avg, source in AVERAGE_OF.items():
            values = np.array(md[source], dtype=np.float64)
            if np.all(np.isnan(values)):
                label[avg][c] = np.nan
            else:
                values[np.isnan(values)] = METRIC_WORST[avg]
                label[avg][c] = float(np.nanmean(values))
    summary: dict = {"label_metrics": label}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for m in TRACKING_METRICS:
            data = list(label[m].values())
            summary[m] = float(np.nansum(data)) if m in SUMMED else float(np.nanmean(data))
    return summary
