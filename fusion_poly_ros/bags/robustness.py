"""Robustness table: the same bags replayed under sensor faults (no 2D, a dead camera, wrong extrinsics),
each evaluated with the devkit, as a markdown table of per-class AMOTA and the loss against nominal."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from fusion_poly_ros.core.config import TrackerConfig
from fusion_poly_ros.core.types import CLASSES
from fusion_poly_ros.faults import SensorFaults
from fusion_poly_ros.nuscenes.formats import write_submission

from .bagio import find_bags
from .evaluate import EvalResult, evaluate
from .replay import ReplayResult, ReplaySettings, replay_job, run_jobs, submission_results

DEG = 3.141592653589793 / 180.0


@dataclass(frozen=True)
class Condition:
    name: str            # directory name
    label: str           # table row
    faults: SensorFaults


def conditions(dead_camera: str = "CAM_FRONT") -> tuple[Condition, ...]:
    """The rows of issue 8's table: nominal, no 2D, one camera dead, extrinsics off by 1 deg / 3 deg / 0.1 rad."""
    return (
        Condition("nominal", "nominal", SensorFaults()),
        Condition("no_2d", "no 2D detections", SensorFaults(no_2d=True)),
        Condition("dead_camera", f"{dead_camera} dead", SensorFaults(drop_cameras=(dead_camera,))),
        Condition("extrinsic_1deg", "extrinsics N(0, 1°), N(0, 5 cm)", SensorFaults(1 * DEG, 0.05)),
        Condition("extrinsic_3deg", "extrinsics N(0, 3°), N(0, 10 cm)", SensorFaults(3 * DEG, 0.10)),
        Condition("extrinsic_0.1rad", "extrinsics N(0, 0.1 rad), N(0, 10 cm)", SensorFaults(0.1, 0.10)),
    )


@dataclass(frozen=True)
class RobustnessRow:
    condition: Condition
    amota: float                     # the mean over the fault seeds of a miscalibrated row
    per_class: dict[str, float]      # class -> AMOTA, the same mean (NaN: class absent)
    seed_amota: dict[int, float] = field(default_factory=dict)   # fault seed -> AMOTA (miscalibrated rows)


def camera_share(dataroot: str | Path, version: str, split: str, camera: str) -> float:
    """Share of the GT boxes (keyframes of the split) that `camera`'s keyframe image covers: all corners in
    front of it and the projection inside the image, with the tables' calibration."""
    from fusion_poly_ros.core.projection import project_boxes
    from fusion_poly_ros.nuscenes.tables import load_tables

    tables = load_tables(dataroot, version, split, with_gt=True)
    seen = total = 0
    for scene in tables.scenes:
        for kf in scene.keyframes:
            gt = tables.ground_truth.get(kf.token)
            if gt is None or not len(gt) or camera not in kf.cameras:
                continue
            f = tables.camera_frame(kf.cameras[camera])
            seen += int(project_boxes(gt.boxes, f.intrinsic, f.world_to_cam(), f.width, f.height)[1].sum())
            total += len(gt)
    return seen / total if total else 0.0


def _eval_job(args: tuple) -> EvalResult:
    return evaluate(*args)


def run_robustness(dataroot: str | Path, version: str, split: str, bags: Sequence[str | Path], out_dir: str | Path,
                   config: TrackerConfig, jobs: int = 1, seeds: Sequence[int] = (0,),
                   rows: Sequence[Condition] | None = None, progress: bool = True) -> list[RobustnessRow]:
    """Replay the bags once per condition (a miscalibrated one once per fault seed), evaluate each, write
    robustness.md and robustness.json. With several seeds a miscalibrated row is the mean over them, and each
    seed's submission is in <row>/seed<S>/."""
    paths = find_bags(bags)
    rows = conditions() if rows is None else tuple(rows)
    seeds = tuple(dict.fromkeys(int(x) for x in seeds)) or (0,)
    out = Path(out_dir)
    runs = [(i, s, _run_dir(out, c, s, seeds)) for i, c in enumerate(rows)
            for s in (seeds if c.faults.miscalibrated else seeds[:1])]      # (row, fault seed, directory)
    args = [(str(b), config, ReplaySettings(faults=rows[i].faults, fault_seed=s)) for i, s, _ in runs for b in paths]
    replays = run_jobs(replay_job, args, jobs, progress, "robustness replay")
    eval_args = []
    for i, (_, _, d) in enumerate(runs):
        chunk = replays[i * len(paths):(i + 1) * len(paths)]
        write_submission(d / "results.json", ReplayResult(chunk, submission_results(chunk)).results)
        eval_args.append((d / "results.json", dataroot, version, split, d / "eval"))
    evals = run_jobs(_eval_job, eval_args, jobs, progress, "robustness eval", "eval")
    dead = [c for c in rows if c.faults.drop_cameras]
    share = {c.name: camera_share(dataroot, version, split, c.faults.drop_cameras[0]) for c in dead}
    table = [_row(c, [(s, ev) for (i, s, _), ev in zip(runs, evals) if i == k]) for k, c in enumerate(rows)]
    (out / "robustness.md").write_text(markdown_table(table) + "\n" + _share_note(table, share))
    (out / "robustness.json").write_text(json.dumps(
        [{"name": r.condition.name, "label": r.condition.label, "amota": r.amota, "per_class": r.per_class,
          "faults": vars(r.condition.faults), "camera_share": share.get(r.condition.name),
          "seed_amota": r.seed_amota or None} for r in table], indent=2))
    return table


def _run_dir(out: Path, c: Condition, seed: int, seeds: tuple[int, ...]) -> Path:
    """Where a run's submission and evaluation go: <row>/, or <row>/seed<S>/ for several fault seeds."""
    return out / c.name / f"seed{seed}" if c.faults.miscalibrated and len(seeds) > 1 else out / c.name


def _row(c: Condition, evals: Sequence[tuple[int, EvalResult]]) -> RobustnessRow:
    """The row of a condition from its evaluations, one per fault seed: AMOTA and per-class AMOTA averaged."""
    per_seed = [{k: ev.per_class.get(k, {}).get("amota", float("nan")) for k in CLASSES} for _, ev in evals]
    per_class = {k: _mean([p[k] for p in per_seed]) for k in CLASSES}
    seed_amota = {s: ev.overall["amota"] for s, ev in evals} if c.faults.miscalibrated else {}
    return RobustnessRow(c, _mean([ev.overall["amota"] for _, ev in evals]), per_class, seed_amota)


def _mean(values: Sequence[float]) -> float:
    """Mean of the finite values (NaN if none: a class absent from every run)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else float("nan")


def _share_note(rows: Sequence[RobustnessRow], share: dict[str, float]) -> str:
    """The dead-camera bound of issue 8: that camera's GT share times the no-2D loss."""
    by = {r.condition.name: r for r in rows}
    if "nominal" not in by or "no_2d" not in by:
        return ""
    ref, no2d = by["nominal"].amota, by["no_2d"].amota
    lines = []
    for name, sh in share.items():
        bound = sh * (ref - no2d)
        lines.append(f"\n{by[name].condition.label}: {100 * sh:.1f} % of the GT boxes lie in its image; "
                     f"loss {100 * (ref - by[name].amota):.2f} AMOTA points against the bound share x no-2D loss "
                     f"= {100 * bound:.2f}\n")
    return "".join(lines)


def markdown_table(rows: Sequence[RobustnessRow]) -> str:
    """AMOTA, loss in % against the first row, and per-class AMOTA (all x 100 except the loss). With several
    fault seeds a last column gives the loss of each seed's run."""
    several = any(len(r.seed_amota) > 1 for r in rows)
    head = ["input", "AMOTA", "loss"] + list(CLASSES) + (["loss per fault seed"] if several else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    ref = rows[0].amota if rows else 0.0
    for r in rows:
        loss = "" if r is rows[0] else f"{100 * (ref - r.amota) / ref:+.1f} %" if ref else "–"
        cells = [r.condition.label, f"{100 * r.amota:.1f}", loss or "–"]
        cells += ["–" if v != v else f"{100 * v:.1f}" for v in (r.per_class[k] for k in CLASSES)]
        if several:
            cells.append(", ".join(f"{s}: {100 * (ref - a) / ref:+.1f} %" for s, a in r.seed_amota.items())
                         if r.seed_amota and ref and r is not rows[0] else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_extrinsic_curves(runs: Sequence[tuple[str, str | Path]], out_png: str | Path) -> None:
    """AMOTA against the rotation error (std per axis, degrees) of each robustness.json given as (label, path):
    the nominal row at 0 and the extrinsic rows, with the range over the fault seeds of a run with several."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for label, path in runs:
        rows = sorted((r for r in json.loads(Path(path).read_text())
                       if r["name"] == "nominal" or r["name"].startswith("extrinsic")),
                      key=lambda r: r["faults"]["rot_std"])
        x = [r["faults"]["rot_std"] / DEG for r in rows]
        y = [100 * r["amota"] for r in rows]
        spread = [[100 * v for v in (r.get("seed_amota") or {}).values()] or [100 * r["amota"]] for r in rows]
        line, = ax.plot(x, y, marker="o", label=label)
        if any(len(v) > 1 for v in spread):
            ax.errorbar(x, y, yerr=[[m - min(v) for m, v in zip(y, spread)], [max(v) - m for m, v in zip(y, spread)]],
                        fmt="none", ecolor=line.get_color(), capsize=3, alpha=0.7)
    ax.set_xlabel("extrinsic rotation error, std per camera axis (deg)")
    ax.set_ylabel("AMOTA (%): mean and range over fault seeds")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", loc="lower left")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
