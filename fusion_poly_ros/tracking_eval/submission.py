"""The one validator of a nuScenes tracking submission, run before either evaluation engine reads it.

Every error names the file, the field and the sample. Rejected: what the devkit rejects with a bare
assertion or KeyError (missing `meta`, `results`, box fields), what it would score silently anyway (a
missing `tracking_score` becomes -1, non-finite numbers, a tracking_id used twice in one sample, a box whose
sample_token differs from its results key), and what the official format forbids (meta flags that are not
booleans, scores outside [0, 1], more than 500 boxes per sample).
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

META_FIELDS = ("use_camera", "use_lidar", "use_radar", "use_map", "use_external")
_VECTORS = (("translation", 3, False), ("size", 3, False), ("rotation", 4, False), ("velocity", 2, True))
_BOX_FIELDS = ("sample_token", *(v[0] for v in _VECTORS), "tracking_id", "tracking_name", "tracking_score")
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


def load_checked(path: str | Path, sample_tokens: Iterable[str] | None = None) -> dict:
    """`load_submission` followed by `validate_submission`."""
    data = load_submission(path)
    validate_submission(data, path, sample_tokens)
    return data


def validate_submission(data: Any, path: str | Path, sample_tokens: Iterable[str] | None = None) -> None:
    """Raise FormatError on the first problem; with `sample_tokens`, results must cover exactly those samples."""
    if not isinstance(data, Mapping):
        raise FormatError(path, "", f"expected a JSON object with 'meta' and 'results', got {type(data).__name__}")
    for key in ("meta", "results"):
        if not isinstance(data.get(key), Mapping):
            raise FormatError(path, key, "missing, or not a JSON object")
    _check_meta(data["meta"], path)
    results = data["results"]
    if sample_tokens is not None:
        _check_coverage(results, set(sample_tokens), path)
    if _looks_valid(results):
        return
    for token, boxes in results.items():        # find and name the first problem
        _check_sample(token, boxes, path)


def _check_meta(meta: Mapping, path) -> None:
    for field in META_FIELDS:
        if not isinstance(meta.get(field), bool):
            raise FormatError(path, f"meta.{field}", f"expected true or false, got {meta.get(field)!r}")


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
        own_token = all(b["sample_token"] == token for token, boxes in results.items() for b in boxes)
    except (KeyError, TypeError, ValueError):
        return False
    if not (own_token and names <= _CLASSES and all(_is_score(s) for s in scores)):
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
        _check_box(box, token, f"{where}[{i}]", path)
        if box["tracking_id"] in seen:
            raise FormatError(path, f"{where}[{i}].tracking_id", f"{box['tracking_id']!r} used twice in this sample")
        seen.add(box["tracking_id"])


def _check_box(box: Any, token: str, where: str, path) -> None:
    if not isinstance(box, Mapping):
        raise FormatError(path, where, f"expected a box object, got {type(box).__name__}")
    missing = [f for f in _BOX_FIELDS if f not in box]
    if missing:
        raise FormatError(path, f"{where}.{missing[0]}", "missing field")
    if box["sample_token"] != token:
        raise FormatError(path, f"{where}.sample_token", f"{box['sample_token']!r} differs from its results key")
    for name, n, nan_ok in _VECTORS:
        v = box[name]
        if not isinstance(v, (list, tuple)) or len(v) != n or not all(_is_number(x, nan_ok) for x in v):
            raise FormatError(path, f"{where}.{name}", f"expected {n} finite numbers, got {v!r}")
    if box["tracking_name"] not in _CLASSES:
        raise FormatError(path, f"{where}.tracking_name",
                          f"{box['tracking_name']!r} is not one of {', '.join(CLASSES)}")
    if not _is_score(box["tracking_score"]):
        raise FormatError(path, f"{where}.tracking_score", f"expected a number in [0, 1], got {box['tracking_score']!r}")
    if not isinstance(box["tracking_id"], str):
        raise FormatError(path, f"{where}.tracking_id", f"expected a string, got {box['tracking_id']!r}")
    if "num_pts" in box and not (isinstance(box["num_pts"], int) and not isinstance(box["num_pts"], bool)):
        raise FormatError(path, f"{where}.num_pts", f"expected an integer, got {box['num_pts']!r}")


def _is_score(x: Any) -> bool:
    return _is_number(x, False) and 0.0 <= x <= 1.0


def _is_number(x: Any, nan_ok: bool) -> bool:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    return math.isfinite(x) or (nan_ok and math.isnan(x))
