"""How much better between-keyframe motion information could make the tracker (issue 9): prior errors and an
oracle bound.

Replays bags like `fusion-poly replay` and, on synthetic (or any annotated) data, measures at every keyframe
(sync tick) the error of each track's predicted centre (the prior, before the 3D update) against the ground
truth of the object it follows, and the same for the posterior and for the 3D detections. With --oracle, every
tick's prior centre (and, with `position_velocity`, velocity) of a track that follows an object is replaced by
the truth at the tick's stamp (linear between the object's keyframes) before association: more than any
camera-based motion update could do. The async_* oracles do so only at camera-only ticks, async_bearing moves
the centre only across the line of sight (what exact 2D box centres tell; the range stays the track's). A track
follows the object it was matched to (same class, centre within 2 m, assignment) at the previous keyframe, and
only until the next one.

usage: python tools/prior_oracle.py BAGS --dataroot D --out DIR [--config C] [--set section.key=value ...]
                                    [--oracle none|position|position_velocity|async_position_velocity|async_bearing]
DIR gets results.json (a tracking submission for `fusion-poly eval`) and errors.json (prior, posterior and
detection centre errors per class at keyframes: median, p90, share above 1 m, count; the prior's also split
into its parts along and across the line of sight from the camera rig).
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import yaml
from scipy.optimize import linear_sum_assignment

import fusion_poly_ros.pipeline as pipeline
from fusion_poly_ros.bags.replay import replay_bags
from fusion_poly_ros.core import motion
from fusion_poly_ros.core.config import from_dict
from fusion_poly_ros.core.tracker import FusionPolyTracker
from fusion_poly_ros.core.types import CLASSES, UpdateKind
from fusion_poly_ros.nuscenes.tables import load_tables

MATCH_M = 2.0          # centre distance of a track-object (and detection-object) match
# none; the truth's position (and velocity) at every tick; the same at async ticks only; at async ticks only the
# bearing of the truth from the camera rig (the track keeps its range): what perfect 2D box centres would give
ORACLES = ("none", "position", "position_velocity", "async_position_velocity", "async_bearing")


class Truth:
    """Ground truth by sample token and, per object, its centres and velocities over time."""

    def __init__(self, dataroot: str) -> None:
        tables = load_tables(dataroot, with_gt=True)
        self.by_token = tables.ground_truth
        track: dict[str, list] = defaultdict(list)
        for scene in tables.scenes:
            for kf in scene.keyframes:
                gt = self.by_token.get(kf.token)
                for i, inst in enumerate(gt.instance_tokens if gt is not None else ()):
                    track[inst].append((kf.stamp, *gt.boxes[i, :2]))
        self.path = {k: np.array(sorted(v)) for k, v in track.items()}

    def at(self, inst: str, stamp: float) -> np.ndarray | None:
        """(x, y, vx, vy) of the object at `stamp`, None outside its annotated span."""
        p = self.path[inst]
        if not p[0, 0] - 1e-3 <= stamp <= p[-1, 0] + 1e-3 or len(p) < 2:
            return None
        k = int(np.clip(np.searchsorted(p[:, 0], stamp) - 1, 0, len(p) - 2))
        a = (stamp - p[k, 0]) / (p[k + 1, 0] - p[k, 0])
        xy = (1 - a) * p[k, 1:] + a * p[k + 1, 1:]
        return np.r_[xy, (p[k + 1, 1:] - p[k, 1:]) / (p[k + 1, 0] - p[k, 0])]


def match(xy: np.ndarray, label: np.ndarray, gt_xy: np.ndarray, gt_label: np.ndarray) -> tuple[np.ndarray, ...]:
    """Rows and columns of the minimum-distance assignment of same-class pairs within MATCH_M."""
    if not len(xy) or not len(gt_xy):
        return np.zeros(0, int), np.zeros(0, int)
    d = np.linalg.norm(xy[:, None] - gt_xy[None], axis=2)
    d[(label[:, None] != gt_label[None]) | (d > MATCH_M)] = 1e6
    r, c = linear_sum_assignment(d)
    ok = d[r, c] < 1e6
    return r[ok], c[ok]


class Probe(FusionPolyTracker):
    """The tracker, recording keyframe errors and optionally replacing priors by the truth (class attributes set
    by main: TRUTH, ORACLE, ERRORS)."""

    TRUTH: Truth
    ORACLE = "none"
    ERRORS: dict = defaultdict(list)

    def reset(self) -> None:
        super().reset()
        self.follows: dict[int, str] = {}

    def _predict(self, tick, dt, cameras) -> None:
        super()._predict(tick, dt, cameras)
        tr = self.tracks
        if not len(tr):
            return
        truth = [self.TRUTH.at(self.follows[i], tick.stamp) if i in self.follows else None for i in tr.id.tolist()]
        rows = np.array([k for k, t in enumerate(truth) if t is not None], dtype=int)
        if not len(rows):
            return
        true = np.array([truth[k] for k in rows])
        if tick.sync:
            self._error("prior", tr.X[rows, :2], true[:, :2], tr.label[rows])
            self._split_error(tr.X[rows, :2], true[:, :2], tr.label[rows], _rig_centre(cameras))
        else:
            self._async_prior = (tr.id[rows].copy(), np.linalg.norm(tr.X[rows, :2] - true[:, :2], axis=1),
                                 tr.label[rows].copy())
        mode = self.ORACLE
        if mode == "none" or (mode.startswith("async_") and tick.sync):
            return
        if mode == "async_bearing":
            tr.X[rows, :2] = _on_ray(tr.X[rows, :2], true[:, :2], _rig_centre(cameras))
            return
        tr.X[rows, :2] = true[:, :2]
        if mode.endswith("position_velocity"):
            self._set_velocity(rows, true[:, 2:])

    def _set_velocity(self, rows: np.ndarray, vel: np.ndarray) -> None:
        tr = self.tracks
        for model, sel in self._model_groups(rows):
            r = rows[sel]
            if model in ("CV", "CA"):
                tr.X[r, 6:8] = vel[sel]
            else:
                speed = np.hypot(vel[sel, 0], vel[sel, 1])
                moving = speed > 0.2
                tr.X[r, 6] = speed
                yaw = motion.YAW_INDEX[model]
                tr.X[r[moving], yaw] = np.arctan2(vel[sel][moving, 1], vel[sel][moving, 0])

    def step(self, tick):
        self._async_prior = None
        out = super().step(tick)
        if not tick.sync and self._async_prior is not None:
            self._async_matches()
        gt = self.TRUTH.by_token.get(tick.token) if tick.sync else None
        if gt is None or not len(gt):
            return out
        tr = self.tracks
        r, c = match(tr.X[:, :2], tr.label, gt.boxes[:, :2], gt.label)
        self.follows = dict(zip(tr.id[r].tolist(), [gt.instance_tokens[k] for k in c]))
        self._error("posterior", tr.X[r, :2], gt.boxes[c, :2], tr.label[r])
        d = tick.dets3d
        r, c = match(d.boxes[:, :2], d.label, gt.boxes[:, :2], gt.label)
        self._error("detection", d.boxes[r, :2], gt.boxes[c, :2], d.label[r])
        return out

    def _async_matches(self) -> None:
        """Prior errors at an async tick of the object-following tracks that a 2D box matched, and of the rest."""
        ids, err, label = self._async_prior
        matched = set(self.tracks.id[self.tracks.kind == UpdateKind.CAMERA_ASYNC].tolist())
        for i, e, cls in zip(ids.tolist(), err.tolist(), label.tolist()):
            self.ERRORS["async_matched" if i in matched else "async_unmatched", CLASSES[cls]].append(e)

    def _split_error(self, xy: np.ndarray, true: np.ndarray, label: np.ndarray, origin: np.ndarray) -> None:
        """The prior's error along the line of sight from the rig (range) and across it (bearing, in m)."""
        if not np.isfinite(origin).all():
            return
        u = true - origin
        u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
        along = np.einsum("ni,ni->n", xy - true, u)
        across = np.cross(u, xy - true)
        for cls, a, c in zip(label.tolist(), np.abs(along).tolist(), np.abs(across).tolist()):
            self.ERRORS["prior_range", CLASSES[cls]].append(a)
            self.ERRORS["prior_across", CLASSES[cls]].append(c)

    def _error(self, kind: str, xy: np.ndarray, true: np.ndarray, label: np.ndarray) -> None:
        err = np.linalg.norm(xy - true, axis=1)
        for cls, e in zip(label.tolist(), err.tolist()):
            self.ERRORS[kind, CLASSES[cls]].append(e)


def _rig_centre(cameras) -> np.ndarray:
    """Mean xy of the tick's camera centres in the world (the ego's roof)."""
    if not cameras:
        return np.full(2, np.nan)
    T = np.array([c.world_to_cam for c in cameras])
    centres = -np.einsum("nji,nj->ni", T[:, :3, :3], T[:, :3, 3])
    return centres[:, :2].mean(axis=0)


def _on_ray(xy: np.ndarray, true: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Points `xy` moved onto the rays from `origin` through `true`, keeping their range along the ray."""
    if not np.isfinite(origin).all():
        return xy
    u = true - origin
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
    return origin + np.einsum("ni,ni->n", xy - origin, u)[:, None] * u


def summary(errors: dict) -> dict:
    out: dict = defaultdict(dict)
    for (kind, cls), values in sorted(errors.items()):
        v = np.asarray(values)
        out[kind][cls] = {"median_m": round(float(np.median(v)), 3), "p90_m": round(float(np.quantile(v, 0.9)), 3),
                          "above_1m": round(float(np.mean(v > 1.0)), 4), "n": len(v)}
    for kind in list(out):
        v = np.concatenate([np.asarray(errors[k]) for k in errors if k[0] == kind])
        out[kind]["all"] = {"median_m": round(float(np.median(v)), 3), "p90_m": round(float(np.quantile(v, 0.9)), 3),
                            "above_1m": round(float(np.mean(v > 1.0)), 4), "n": len(v)}
    return out


def config_with(name: str | None, changes: list[str]):
    raw = pipeline.load_tracker_config(name).raw
    for change in changes:
        key, value = change.split("=", 1)
        section, field = key.split(".", 1)
        raw[section][field] = yaml.safe_load(value)
    return from_dict(raw, f"{name or 'nuscenes.yaml'} {' '.join(changes)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bags")
    ap.add_argument("--dataroot", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--config")
    ap.add_argument("--set", action="append", default=[], help="section.key=value (YAML value)")
    ap.add_argument("--oracle", choices=ORACLES, default="none")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    Probe.TRUTH, Probe.ORACLE = Truth(a.dataroot), a.oracle
    pipeline.FusionPolyTracker = Probe
    replay = replay_bags([a.bags], config_with(a.config, a.set), out=out / "results.json", jobs=1)
    report = summary(Probe.ERRORS)
    report["counts"] = {k: v for k, v in sorted(replay.counts.items()) if "camera_motion" in k or "ticks" in k}
    (out / "errors.json").write_text(json.dumps(report, indent=1))
    print(json.dumps({k: v.get("all", v) for k, v in report.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
