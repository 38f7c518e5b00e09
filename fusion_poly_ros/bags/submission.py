"""Validation of a nuScenes tracking submission before any evaluation engine reads it.

The devkit fills a missing `tracking_score` with -1 and scores the file anyway, and fails with a bare
KeyError on a missing `meta` or `tracking_id`; `check_submission` turns each such problem into a UserError
that names the field and the sample.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

from fusion_poly_ros.core.types import CLASSES
from fusion_poly_ros.errors import UserError

from ..nuscenes.formats import MAX_BOXES_PER_SAMPLE

META_FIELDS = ("use_camera", "use_lidar", "use_radar", "use_map", "use_external")
VECTOR_FIELDS = {"translation": 3, "size": 3, "rotation": 4, "velocity": 2}


def load_submission(path: str | Path) -> dict:
    """The parsed and checked submission at `path` (UserError naming the file, field and sample)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: results file not found")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{path}: not a JSON tracking submission ({exc})") from exc
    check_submission(data, str(path))
    return data


def check_submission(data: Any, name: str = "submission") -> None:
    """Raise a UserError for the first problem: missing meta/results, a malformed box field."""
    if not isinstance(data, Mapping):
        raise UserError(f"{name}: expected an object with 'meta' and 'results', got {type(data).__name__}")
    meta = data.get("meta")
    if not isinstance(meta, Mapping):
        raise UserError(f"{name}: 'meta' is missing or not an object (needs {', '.join(META_FIELDS)})")
    for field in META_FIELDS:
        if not isinstance(meta.get(field), bool):
            raise UserError(f"{name}: meta.{field} must be true or false, got {meta.get(field)!r}")
    results = data.get("results")
    if not isinstance(results, Mapping):
        raise UserError(f"{name}: 'results' is missing or not an object (sample token -> list of boxes)")
    for token, boxes in results.items():
        if not isinstance(boxes, list):
            raise UserError(f"{name}: results[{token!r}] must be a list of boxes, got {type(boxes).__name__}")
        if len(boxes) > MAX_BOXES_PER_SAMPLE:
            raise UserError(f"{name}: sample {token}: {len(boxes)} boxes, nuScenes allows {MAX_BOXES_PER_SAMPLE}")
        for k, box in enumerate(boxes):
            _check_box(box, f"{name}: sample {token} box {k}", token)


def _check_box(box: Any, where: str, token: str) -> None:
    if not isinstance(box, Mapping):
        raise UserError(f"{where}: expected an object, got {type(box).__name__}")
    missing = [f for f in ("sample_token", *VECTOR_FIELDS, "tracking_id", "tracking_name", "tracking_score")
               if f not in box]
    if missing:
        raise UserError(f"{where}: missing field {missing[0]!r}")
    if box["sample_token"] != token:
        raise UserError(f"{where}: sample_token {box['sample_token']!r} differs from its results key")
    for field, width in VECTOR_FIELDS.items():
        value = box[field]
        if not (isinstance(value, list) and len(value) == width and all(_finite(v) for v in value)):
            raise UserError(f"{where}: {field} must be {width} finite numbers, got {value!r}")
    if not isinstance(box["tracking_id"], (str, int)) or isinstance(box["tracking_id"], bool):
        raise UserError(f"{where}: tracking_id must be a string, got {box['tracking_id']!r}")
    if box["tracking_name"] not in CLASSES:
        raise UserError(f"{where}: tracking_name {box['tracking_name']!r} is not one of {', '.join(CLASSES)}")
    if not (_finite(box["tracking_score"]) and 0.0 <= box["tracking_score"] <= 1.0):
        raise UserError(f"{where}: tracking_score must be a number in [0, 1], got {box['tracking_score']!r}")


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
