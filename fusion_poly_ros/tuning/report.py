"""What `fusion-poly tune` writes: the best config as a full YAML, the trials as CSV and markdown, and a plot."""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Sequence

import yaml

from fusion_poly_ros.core.config import load_config
from fusion_poly_ros.core.types import CLASSES

from .search import TrialRecord
from .space import Dimension, apply

BEST_YAML, TRIALS_CSV, TRIALS_MD, PLOT_PNG = "best.yaml", "trials.csv", "trials.md", "amota_vs_params.png"


def best_trial(records: Sequence[TrialRecord]) -> TrialRecord | None:
    """The successful trial with the highest objective (the earliest on ties), None if every trial failed."""
    ok = [r for r in records if r.ok]
    return max(ok, key=lambda r: (r.metrics["objective"], -r.number)) if ok else None


def write_best_yaml(path: Path, base: dict, dims: Sequence[Dimension], best: TrialRecord, header: str) -> Path:
    """The base config with the best trial's values, as a YAML file the strict loader accepts (checked)."""
    raw = apply(base, dims, best.values)
    path.write_text("".join(f"# {line}\n" for line in header.splitlines()) + yaml.safe_dump(raw, sort_keys=False))
    load_config(path)
    return path


def _columns(dims: Sequence[Dimension]) -> list[str]:
    return (["trial", "status"] + [d.key for d in dims] + ["objective", "amota"]
            + [f"amota.{c}" for c in CLASSES] + ["seconds", "error"])


def _row(r: TrialRecord, dims: Sequence[Dimension]) -> dict[str, str]:
    row = {"trial": str(r.number), "status": "ok" if r.ok else "failed", "error": r.error}
    row.update({d.key: f"{d.value(r.values[d.key]):g}" if d.key in r.values else "" for d in dims})
    for key in ("objective", "amota", *(f"amota.{c}" for c in CLASSES)):
        row[key] = f"{r.metrics[key]:.4f}" if key in r.metrics else ""
    row["seconds"] = f"{r.metrics['seconds']:.1f}" if "seconds" in r.metrics else ""
    return row


def write_trials(out: Path, records: Sequence[TrialRecord], dims: Sequence[Dimension]) -> tuple[Path, Path]:
    """trials.csv and trials.md: one row per trial in suggestion order, failed ones with their error."""
    cols = _columns(dims)
    rows = [_row(r, dims) for r in records]
    with open(out / TRIALS_CSV, "w", newline="") as f:
        writer = csv.DictWriter(f, cols)
        writer.writeheader()
        writer.writerows(rows)
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join(["---"] * len(cols)) + "|"]
    lines += ["| " + " | ".join(row[c].replace("|", "/") for c in cols) + " |" for row in rows]
    (out / TRIALS_MD).write_text("\n".join(lines) + "\n")
    return out / TRIALS_CSV, out / TRIALS_MD


def plot_trials(path: Path, records: Sequence[TrialRecord], dims: Sequence[Dimension]) -> Path:
    """AMOTA (the dimension's class, overall for a non-class parameter) against each tuned value."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    cols = min(3, len(dims))
    rows = math.ceil(len(dims) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    best = best_trial(records)
    for ax, d in zip(axes.flat, dims):
        metric = f"amota.{d.cls}" if d.cls else "amota"
        ok = [r for r in records if r.ok]
        ax.scatter([r.values[d.key] for r in ok], [r.metrics[metric] for r in ok], s=16, label="trials")
        ax.axvline(d.base, color="grey", linestyle="--", linewidth=1, label="base")
        if best is not None:
            ax.scatter([best.values[d.key]], [best.metrics[metric]], marker="*", s=140, color="tab:red",
                       label="best")
        ax.set_xlabel(d.key)
        ax.set_ylabel(f"AMOTA ({d.cls or 'overall'})")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(dims):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
