"""Where a dead camera's AMOTA loss comes from (issue 8): per-class AMOTA by area of the ego's surroundings.

Every GT box and every submitted box at a keyframe falls in one of three areas, from the keyframe images'
calibration: `exclusive` (its projection is valid in the dead camera and in no other camera), `overlap` (valid
in the dead camera and in a live one) or `elsewhere` (not valid in the dead camera). Each area is evaluated on
its own (fast engine: the GT and the submitted boxes of that area only; a track that crosses areas is split, so
the areas' AMOTAs do not add up to the whole). Given the nominal, no-2D and dead-camera submissions of one
`fusion-poly robustness` run, it shows whether the dead row is "nominal where a live camera sees, no 2D where
none does", and how much of the no-2D loss lies in the dead camera's area.

usage: python tools/dead_camera_areas.py --dataroot D --dead CAM NOMINAL.json NO2D.json DEAD.json [...]
"""
from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from fusion_poly_ros.core.projection import project_boxes
from fusion_poly_ros.core.types import CLASSES
from fusion_poly_ros.nuscenes.geometry import record_boxes
from fusion_poly_ros.nuscenes.tables import load_tables as load_nuscenes
from fusion_poly_ros.tracking_eval.data import RawBoxes, load_tables
from fusion_poly_ros.tracking_eval.engine import evaluate_arrays

AREAS = ("exclusive", "overlap", "elsewhere")


def areas(valid: np.ndarray, dead: int) -> np.ndarray:
    """(N,) area index (0 exclusive, 1 overlap, 2 elsewhere) of N boxes from their (C, N) projection validity
    in the C cameras, of which camera `dead` is the dead one."""
    valid = np.asarray(valid, dtype=bool)
    in_dead = valid[dead]
    in_live = np.delete(valid, dead, axis=0).any(axis=0)
    return np.where(in_dead, np.where(in_live, 1, 0), 2)


class Keyframes:
    """The split's keyframe images and GT, to place boxes in the areas of one dead camera."""

    def __init__(self, dataroot: str, dead: str) -> None:
        self.tables = load_nuscenes(dataroot, with_gt=True)
        self.keyframe = {kf.token: kf for scene in self.tables.scenes for kf in scene.keyframes}
        self.dead = dead

    def area_of(self, token: str, boxes: np.ndarray) -> np.ndarray:
        kf = self.keyframe[token]
        names = sorted(kf.cameras)
        if self.dead not in names:
            raise SystemExit(f"{self.dead}: not a camera of keyframe {token}")
        valid = np.zeros((len(names), len(boxes)), dtype=bool)
        for c, name in enumerate(names):
            f = self.tables.camera_frame(kf.cameras[name])
            if len(boxes):
                valid[c] = project_boxes(boxes, f.intrinsic, f.world_to_cam(), f.width, f.height)[1]
        return areas(valid, names.index(self.dead))

    def gt_areas(self) -> dict[tuple[str, str], int]:
        out = {}
        for token in self.keyframe:
            gt = self.tables.ground_truth.get(token)
            if gt is not None and len(gt):
                out.update(zip(((token, i) for i in gt.instance_tokens), self.area_of(token, gt.boxes).tolist()))
        return out


def area_amota(eval_tables, gt_area: np.ndarray, results: dict, pred_area: dict, area: int) -> dict:
    """Fast-engine summary of the boxes of one area: GT rows where gt_area == area, submitted ones likewise."""
    g = eval_tables.gt
    keep = gt_area == area
    gt = RawBoxes([s for s, k in zip(g.sample, keep) if k], g.label[keep],
                  [t for t, k in zip(g.track_key, keep) if k], g.xyz[keep], g.num_pts[keep], g.score[keep])
    sub = {t: [r for r, a in zip(rows, pred_area.get(t, ())) if a == area] for t, rows in results.items()}
    return evaluate_arrays(replace(eval_tables, gt=gt), sub)[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataroot", required=True)
    ap.add_argument("--dead", required=True, help="the dead camera, e.g. CAM_BACK")
    ap.add_argument("results", nargs="+", help="submissions (e.g. a robustness run's nominal, no_2d, dead_camera)")
    args = ap.parse_args(argv)
    kfs = Keyframes(args.dataroot, args.dead)
    eval_tables = load_tables(args.dataroot, kfs.tables.version, kfs.tables.split)
    by_instance = kfs.gt_areas()
    g = eval_tables.gt
    gt_area = np.array([by_instance.get((s, t), 2) for s, t in zip(g.sample, g.track_key)], dtype=np.int64)
    shares = " ".join(f"{c}: {np.mean(gt_area[g.label == i] == 0):.2f}" for i, c in enumerate(CLASSES)
                      if np.any(g.label == i))
    print(f"{args.dead}: GT boxes per area {np.bincount(gt_area, minlength=3).tolist()} ({', '.join(AREAS)}); "
          f"exclusive share per class: {shares}")
    runs = []
    for path in args.results:
        results = json.loads(Path(path).read_text())["results"]
        pred_area = {t: kfs.area_of(t, record_boxes(rows)).tolist() for t, rows in results.items()
                     if rows and t in kfs.keyframe}
        runs.append((path, results, pred_area))
    print("| area | submission | AMOTA | " + " | ".join(CLASSES) + " |")
    print("|---|---|---|" + "---|" * len(CLASSES))
    for a, name in enumerate(AREAS):
        for path, results, pred_area in runs:
            s = area_amota(eval_tables, gt_area, results, pred_area, a)
            cells = [f"{100 * s['label_metrics']['amota'][c]:.1f}" for c in CLASSES]
            print(f"| {name} | {path} | {100 * s['amota']:.2f} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
