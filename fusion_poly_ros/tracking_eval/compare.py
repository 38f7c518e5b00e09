"""Metric-by-metric comparison of two evaluations (metrics_summary / metrics_details contents)."""
from __future__ import annotations

import math


def _close(a, b, rel: float) -> bool:
    a, b = float(a), float(b)
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= rel * max(abs(a), abs(b))


def summary_differences(devkit: dict, fast: dict, rel: float = 1e-6) -> list[str]:
    """Every metric of metrics_summary.json (per class and overall) that differs by more than `rel`."""
    bad = []
    for metric, per_class in devkit["label_metrics"].items():
        for cls, value in per_class.items():
            if not _close(value, fast["label_metrics"][metric][cls], rel):
                bad.append(f"{metric}[{cls}]: devkit {value} fast {fast['label_metrics'][metric][cls]}")
        if not _close(devkit[metric], fast[metric], rel):
            bad.append(f"{metric}: devkit {devkit[metric]} fast {fast[metric]}")
    return bad


def details_differences(devkit: dict, fast: dict, rel: float = 1e-6) -> list[str]:
    """Every per-threshold array of metrics_details.json that differs."""
    bad = []
    for cls, md in devkit.items():
        for key, values in md.items():
            mine = fast[cls][key]
            if len(mine) != len(values) or not all(_close(a, b, rel) for a, b in zip(values, mine)):
                bad.append(f"{cls}.{key}: devkit {values} fast {mine}")
    return bad
