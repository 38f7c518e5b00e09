"""The LiDAR-only reference of issue 8: a grid over the LiDAR-only lifecycle (sf_thre_3d_uncovered,
sigma_sync_uncovered, theta_del_uncovered) on bags replayed without any 2D detection, coverage on.

    python tools/lidar_only_grid.py run --dataroot D0 --bags BAGS0 --out s0.json     # the search on one seed
    python tools/lidar_only_grid.py choose s0.json s1.json --dataroot D1 --bags BAGS1  # s0's best, checked on s1
    python tools/lidar_only_grid.py joint s0.json s1.json                            # best sum over both seeds

Without 2D no camera covers anything, so these three keys (and alpha = 1) are the whole lifecycle of every box.
Classes do not interact in the tracker, so one replay scores a point per class, for every class at once: `run`
is a coordinate descent per class over VALUES (each key in turn), and the best
point tried per class on a seed is the best LiDAR-only configuration found for that seed's data (its mean over
the classes is the reference AMOTA). Each bag is read once; the JSON is written after every replay and a rerun
skips the points already tried.
"""
from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

from fusion_poly_ros.bags.bagio import find_bags, read_messages
from fusion_poly_ros.bags.evaluate import evaluate
from fusion_poly_ros.bags.faults import apply_faults
from fusion_poly_ros.bags.replay import replay_messages, submission_results, tracker_config
from fusion_poly_ros.core.config import TrackerConfig, from_dict
from fusion_poly_ros.core.types import CLASSES
from fusion_poly_ros.faults import SensorFaults
from fusion_poly_ros.nuscenes.formats import write_submission
from fusion_poly_ros.threads import single_blas

VALUES = {                                          # the values tried per key
    "sf_thre_3d_uncovered": (0.0, 0.05, 0.1, 0.2, 0.3, 0.45),
    "sigma_sync_uncovered": (0.1, 0.3, 0.5, 0.8),
    "theta_del_uncovered": (0.01, 0.02, 0.04, 0.08),
}
KEYS = tuple(VALUES)
START = (0.15, 0.5, 0.04)                          # every class starts here


def config_for(points: dict[str, tuple[float, ...]], base: TrackerConfig) -> TrackerConfig:
    """`base` with coverage on, camera health off and each class's (sf, sigma, theta) from `points`."""
    raw = base.raw
    raw["switches"]["coverage"] = True
    raw["camera_health"]["enabled"] = False
    for cls, point in points.items():
        raw["classes"][cls].update(zip(KEYS, point))
    return from_dict(raw, "lidar-only grid")


def score(bags: list[tuple[str, list]], cfg: TrackerConfig, dataroot: str) -> dict[str, float]:
    """Replay the (no-2D) messages of every bag with `cfg`; per-class AMOTA (fast engine) and 'overall'."""
    with single_blas():
        results = [replay_messages(name, msgs, cfg) for name, msgs in bags]
    with tempfile.TemporaryDirectory() as tmp:
        write_submission(Path(tmp) / "results.json", submission_results(results))
        ev = evaluate(Path(tmp) / "results.json", dataroot, "v1.0-trainval", "val", Path(tmp) / "eval")
    out = {k: ev.per_class.get(k, {}).get("amota", float("nan")) for k in CLASSES}
    out["overall"] = ev.overall["amota"]
    return out


class Runs:
    """Every replay of one seed: per class, the AMOTA of each point tried, kept in a JSON file."""

    def __init__(self, path: Path, bags: list[tuple[str, list]], base: TrackerConfig, dataroot: str):
        self.path, self.bags, self.base, self.dataroot = path, bags, base, dataroot
        self.rows: list[dict] = json.loads(path.read_text()) if path.exists() else []

    def known(self, cls: str, point: tuple[float, ...]) -> float | None:
        for r in self.rows:
            if tuple(r["points"][cls]) == point:
                return r["amota"][cls]
        return None

    def evaluate(self, points: dict[str, tuple[float, ...]]) -> dict[str, float]:
        """Per-class AMOTA of `points` (one replay unless every class's point was tried before)."""
        cached = {c: self.known(c, p) for c, p in points.items()}
        if all(v is not None for v in cached.values()):
            return cached
        amota = score(self.bags, config_for(points, self.base), self.dataroot)
        self.rows.append({"points": {c: list(p) for c, p in points.items()}, "amota": amota})
        self.path.write_text(json.dumps(self.rows, indent=1))
        print(" ".join(f"{c[:5]} {p} {amota[c]:.3f}" for c, p in points.items()), flush=True)
        return amota


def run(args: argparse.Namespace) -> None:
    """Coordinate descent per class (classes do not interact, so one replay moves every class's key at once)."""
    no_2d = SensorFaults(no_2d=True)
    bags = [(str(b), apply_faults(list(read_messages(b)), no_2d, 0, str(b))) for b in find_bags([args.bags])]
    runs = Runs(Path(args.out), bags, tracker_config(args.config), args.dataroot)
    best = {c: START for c in CLASSES}
    value = dict(runs.evaluate(best))
    for key in KEYS:
        k = KEYS.index(key)
        for v in VALUES[key]:
            trial = {c: best[c][:k] + (v,) + best[c][k + 1:] for c in CLASSES}
            amota = runs.evaluate(trial)
            for c in CLASSES:
                if amota[c] > value[c]:           # NaN (class absent) never wins
                    best[c], value[c] = trial[c], amota[c]
    print("best:", json.dumps({c: [best[c], round(value[c], 4)] for c in CLASSES}))


def best_per_class(rows: list[dict]) -> dict[str, tuple[tuple[float, ...], float]]:
    """class -> (point, AMOTA) of the best point tried for that class (classes absent everywhere left out)."""
    best = {}
    for cls in CLASSES:
        scored = [(r["amota"][cls], tuple(r["points"][cls])) for r in rows if not math.isnan(r["amota"][cls])]
        if scored:
            value, point = max(scored)
            best[cls] = (point, value)
    return best


def choose(args: argparse.Namespace) -> None:
    """Per class: the best point on the first seed, its AMOTA on the second (replayed there if not tried yet),
    and the second seed's own best (the reference)."""
    train = json.loads(Path(args.train).read_text())
    best_train = best_per_class(train)
    no_2d = SensorFaults(no_2d=True)
    bags = [(str(b), apply_faults(list(read_messages(b)), no_2d, 0, str(b))) for b in find_bags([args.bags])]
    runs = Runs(Path(args.check), bags, tracker_config(args.config), args.dataroot)
    held = runs.evaluate({c: p for c, (p, _) in best_train.items()})
    best_check = best_per_class(runs.rows)
    print("| class | chosen (sf, sigma, theta) | AMOTA train | AMOTA check | reference on check | its point |")
    print("|---|---|---|---|---|---|")
    for cls, (point, value) in best_train.items():
        print(f"| {cls} | {point} | {value:.3f} | {held[cls]:.3f} | {best_check[cls][1]:.3f} | "
              f"{best_check[cls][0]} |")
    n = len(best_train)
    print(f"\nmean over classes, train: chosen {sum(v for _, v in best_train.values()) / n:.4f}; check: chosen "
          f"{sum(held[c] for c in best_train) / n:.4f}, reference {sum(best_check[c][1] for c in best_train) / n:.4f}")


def joint(args: argparse.Namespace) -> None:
    """Per class: the point with the best AMOTA summed over the seeds, among the points tried on all of them."""
    seeds = [json.loads(Path(p).read_text()) for p in args.runs]
    print("| class | point (sf, sigma, theta) | " + " | ".join(f"AMOTA {Path(p).stem}" for p in args.runs) + " |")
    print("|---|---|" + "---|" * len(seeds))
    for cls in CLASSES:
        tried = [{tuple(r["points"][cls]): r["amota"][cls] for r in rows} for rows in seeds]
        common = [p for p in tried[0] if all(p in t and not math.isnan(t[p]) for t in tried)]
        if common:
            point = max(common, key=lambda p: (sum(t[p] for t in tried), p))
            print(f"| {cls} | {point} | " + " | ".join(f"{t[point]:.3f}" for t in tried) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="every grid point on one seed's bags, replayed without 2D")
    r.add_argument("--dataroot", required=True)
    r.add_argument("--bags", required=True)
    r.add_argument("--out", required=True, help="JSON: per grid point the per-class AMOTA")
    r.add_argument("--config", default=None, help="base tracker YAML (default: config/nuscenes.yaml)")
    c = sub.add_parser("choose", help="best point per class of TRAIN (a run's JSON), checked on another seed")
    c.add_argument("train")
    c.add_argument("check", help="the other seed's run JSON (its replays are added to it)")
    c.add_argument("--dataroot", required=True, help="the other seed's data")
    c.add_argument("--bags", required=True, help="the other seed's bags")
    c.add_argument("--config", default=None)
    j = sub.add_parser("joint", help="best point per class by the sum over several seeds' run JSONs")
    j.add_argument("runs", nargs="+")
    args = ap.parse_args()
    {"run": run, "choose": choose, "joint": joint}[args.cmd](args)


if __name__ == "__main__":
    main()
