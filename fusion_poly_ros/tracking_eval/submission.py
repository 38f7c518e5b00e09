"""Tracking-submission checks shared by both evaluation engines: each error names the field and the sample.

Everything the devkit would reject (with a bare assertion) is rejected here with a clear message, plus two
things the devkit silently mis-evaluates: non-finite numbers and a tracking_id used twice in one sample.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from fusion_poly_ros.core.types import CLASSES
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.nuscenes.formats import FormatError

from .settings import MAX_BOXES_PER_SAMPLE

_VECTORS = (("translation", 3, False), ("size", 3, False), ("rotation", 4, False), ("velocity", 2, True))
_CLASSES = frozenset(CLASSES)


def load_submission(path: str | Path) -> dict:
    """The parsed JSON of a tracking submission (not yet validated)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: results file not found")
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: not valid JSON ({exc})") from exc


def validate_submission(data: Any, path: str | Path, sample_tokens: Iterable[str] | None = None) -> None:
    """Raise FormatError on the first problem; with `sample_tokens`, results must cover exactly those samples."""
    if not isinstance(data, Mapping):
        raise FormatError(path, "", f"expected a JSON object, got {type(data).__name__}")
    for key in ("meta", "results"):
        if not isinstance(data.get(key), Mapping):
            raise FormatError(path, key, "missing, or not a JSON object")
    results = data["results"]
    if sample_tokens is not None:
        _check_coverage(results, set(sample_tokens), path)
    if _looks_valid(results):
        return
    for token, boxes in results.items():        # find and name the first problem
        _check_sample(token, boxes, path)


def _looks_valid(results: Mapping) -> bool:
    """Whole-submission checks on arrays (fast); False means: look box by box for the problem."""
    if not all(isinstance(b, list) and len(b) <= MAX_BOXES_PER_SAMPLE for b in results.values()):
        return False
    flat = [box for boxes in results.values() for box in boxes]
    if not all(type(b) is dict for b in flat):
        return False
    try:
        for name, n, nan_ok in _VECTORS:
            values = np.array([b[name] for b in flat])
            if len(flat) and (values.dtype.kind not in "fi" or values.shape != (len(flat), n)):
                return False
            if not np.all(np.isfinite(values) | (nan_ok & np.isnan(values))):
                return False
        scores = [b["tracking_score"] for b in flat]
        ids = [[b["tracking_id"] for b in boxes] for boxes in results.values()]
        names = {b["tracking_name"] for b in flat}
    except (KeyError, TypeError, ValueError):
        return False
    if not (names <= _CLASSES and all(type(s) in (int, float) and math.isfinite(s) for s in scores)):
        return False
    if not all(type(t) is str for row in ids for t in row) or any(len(set(row)) != len(row) for row in ids):
        return False
    return all(type(b["num_pts"]) is int for b in flat if "num_pts" in b)


def _check_coverage(results: Mapping, expected: set[str], path) -> None:
    missing = expected.difference(results)
    if missing:
        raise FormatError(path, f"results[{sorted(missing)[0]!r}]",
                          f"sample of the split missing ({len(missing)} missing; every sample needs an entry, "
                          f"an empty list if nothing is tracked)")
    extra = set(results).difference(expected)
    if extra:
        raise FormatError(path, f"results[{sorted(extra)[0]!r}]",
                          f"sample not in the evaluated split ({len(extra)} such samples)")


def _check_sample(token: str, boxes: Any, path) -> None:
    where = f"results[{token!r}]"
    if not isinstance(boxes, list):
        raise FormatError(path, where, f"expected a list of boxes, got {type(boxes).__name__}")
    if len(boxes) > MAX_BOXES_PER_SAMPLE:
        raise FormatError(path, where, f"{len(boxes)} boxes; at most {MAX_BOXES_PER_SAMPLE} per sample")
    seen: set = set()
    for i, box in enumerate(boxes):
        _check_box(box, f"{where}[{i}]", path)
        if box["tracking_id"] in seen:
            raise FormatError(path, f"{where}[{i}].tracking_id", f"{box['tracking_id']!r} used twice in this sample")
        seen.add(box["tracking_id"])


def _check_box(box: Any, where: str, path) -> None:
    if not isinstance(box, Mapping):
        raise FormatError(path, where, f"expected a box object, got {type(box).__name__}")
    for name, n, nan_ok in _VECTORS:
        v = box.get(name)
        if not isinstance(v, (list, tuple)) or len(v) != n or not all(_is_number(x, nan_ok) for x in v):
            raise FormatError(path, f"{where}.{name}", f"expected {n} finite numbers, got {v!r}")
    if box.get("tracking_name") not in _CLASSES:
        raise FormatError(path, f"{where}.tracking_name",
                          f"{box.get('tracking_name')!r} is not one of {', '.join(CLASSES)}")
    if not _is_number(box.get("tracking_score"), False):
        raise FormatError(path, f"{where}.tracking_score", f"expected a finite number, got {box.get('tracking_score')!r}")
    if not isinstance(box.get("tracking_id"), str):
        raise FormatError(path, f"{where}.tracking_id", f"expected a string, got {box.get('tracking_id')!r}")
    if "num_pts" in box and not (isinstance(box["num_pts"], int) and not isinstance(box["num_pts"], bool)):
        raise FormatError(path, f"{where}.num_pts", f"expected an integer, got {box['num_pts']!r}")


def _is_number(x: Any, nan_ok: bool) -> bool:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    return math.isfinite(x) or (nan_ok and math.isnan(x))
