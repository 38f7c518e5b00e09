"""3D and 2D detection tables (PointCloud2, one point per detection) <-> core Detections3D / Detections2D."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fusion_poly_ros.core.types import Detections2D, Detections3D

from .backend import resolve_types
from .classes import ClassMap, get_class_map
from .pointcloud import INT32, decode_table, encode_table, float_column, int_column

CLASS_ID_DATATYPE = INT32
DET3D_COLUMNS = tuple(float_column(n) for n in ("x", "y", "z", "w", "l", "h", "yaw", "vx", "vy", "score")) + (
    int_column("class_id", CLASS_ID_DATATYPE),)
DET2D_COLUMNS = tuple(float_column(n) for n in ("x1", "y1", "x2", "y2", "score")) + (
    int_column("class_id", CLASS_ID_DATATYPE),)


@dataclass(frozen=True)
class Decoded3D:
    """Valid 3D rows in the message frame, with the header and per-reason counts of dropped rows."""

    dets: Detections3D
    stamp: float
    frame_id: str
    dropped: dict[str, int] = field(default_factory=dict)
    rows: int = 0


@dataclass(frozen=True)
class Decoded2D:
    """Valid 2D rows (pixels), with the header (camera frame, capture stamp) and dropped-row counts."""

    dets: Detections2D
    stamp: float
    frame_id: str
    dropped: dict[str, int] = field(default_factory=dict)
    rows: int = 0


def encode_detections3d(dets: Detections3D, stamp: float, frame_id: str, types: Any = None,
                        classes: ClassMap | None = None) -> Any:
    """PointCloud2 detection table (x y z w l h yaw vx vy score: FLOAT32, class_id: INT32)."""
    classes = classes or get_class_map()
    b = dets.boxes
    values = {"x": b[:, 0], "y": b[:, 1], "z": b[:, 2], "w": b[:, 3], "l": b[:, 4], "h": b[:, 5],
              "yaw": b[:, 6], "vx": dets.velocity[:, 0], "vy": dets.velocity[:, 1], "score": dets.score,
              "class_id": classes.to_wire(dets.label)}
    return encode_table(resolve_types(types), DET3D_COLUMNS, values, stamp, frame_id)


def encode_detections2d(dets: Detections2D, stamp: float, frame_id: str, types: Any = None,
                        classes: ClassMap | None = None) -> Any:
    """PointCloud2 2D detection table (x1 y1 x2 y2 score: FLOAT32 pixels, class_id: INT32)."""
    classes = classes or get_class_map()
    b = dets.boxes
    values = {"x1": b[:, 0], "y1": b[:, 1], "x2": b[:, 2], "y2": b[:, 3], "score": dets.score,
              "class_id": classes.to_wire(dets.label)}
    return encode_table(resolve_types(types), DET2D_COLUMNS, values, stamp, frame_id)


def decode_detections3d(msg: Any, classes: ClassMap | None = None) -> Decoded3D:
    """Decode a 3D detection table (or a vision_msgs Detection3DArray); raises DecodeError if malformed."""
    if hasattr(msg, "detections"):
        from .vision import decode_detection3d_array
        return decode_detection3d_array(msg, classes)
    t = decode_table(msg, DET3D_COLUMNS, "3D detection table")
    c = t.columns
    boxes = np.stack([c[k] for k in ("x", "y", "z", "w", "l", "h", "yaw")], axis=1)
    vel = np.stack([c["vx"], c["vy"]], axis=1)
    labels = (classes or get_class_map()).to_core(c["class_id"])
    return finish_3d(boxes, vel, c["score"], labels, t.stamp, t.frame_id)


def decode_detections2d(msg: Any, classes: ClassMap | None = None) -> Decoded2D:
    """Decode a 2D detection table (or a vision_msgs Detection2DArray); raises DecodeError if malformed."""
    if hasattr(msg, "detections"):
        from .vision import decode_detection2d_array
        return decode_detection2d_array(msg, classes)
    t = decode_table(msg, DET2D_COLUMNS, "2D detection table")
    c = t.columns
    boxes = np.stack([c[k] for k in ("x1", "y1", "x2", "y2")], axis=1)
    labels = (classes or get_class_map()).to_core(c["class_id"])
    return finish_2d(boxes, c["score"], labels, t.stamp, t.frame_id)


def finish_3d(boxes: np.ndarray, vel: np.ndarray, score: np.ndarray, labels: np.ndarray, stamp: float,
              frame_id: str, extra_drops: dict[str, np.ndarray] | None = None) -> Decoded3D:
    """Drop invalid 3D rows (core label -1 = unknown class; first failing reason counts) -> Decoded3D."""
    checks = dict(extra_drops or {})
    checks["non_finite"] = ~(np.isfinite(boxes).all(1) & np.isfinite(vel).all(1) & np.isfinite(score))
    checks["non_positive_size"] = ~(boxes[:, 3:6] > 0).all(1)
    checks["unknown_class"] = labels < 0
    checks["score_out_of_range"] = ~((score >= 0) & (score <= 1))
    keep, dropped = drop_rows(len(boxes), checks)
    dets = Detections3D(boxes[keep], vel[keep], score[keep], labels[keep])
    return Decoded3D(dets, stamp, frame_id, dropped, len(boxes))


def finish_2d(boxes: np.ndarray, score: np.ndarray, labels: np.ndarray, stamp: float, frame_id: str,
              extra_drops: dict[str, np.ndarray] | None = None) -> Decoded2D:
    """Drop invalid 2D rows (core label -1 = unknown class; first failing reason counts) -> Decoded2D."""
    checks = dict(extra_drops or {})
    checks["non_finite"] = ~(np.isfinite(boxes).all(1) & np.isfinite(score))
    checks["empty_box"] = ~((boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1]))
    checks["unknown_class"] = labels < 0
    checks["score_out_of_range"] = ~((score >= 0) & (score <= 1))
    keep, dropped = drop_rows(len(boxes), checks)
    return Decoded2D(Detections2D(boxes[keep], score[keep], labels[keep]), stamp, frame_id, dropped, len(boxes))


def drop_rows(n: int, checks: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, int]]:
    """Rows failing no check, and counts of failing rows attributed to the first failing check (dict order)."""
    remaining = np.ones(n, dtype=bool)
    dropped: dict[str, int] = {}
    for reason, bad in checks.items():
        hit = remaining & bad
        count = int(hit.sum())
        if count:
            dropped[reason] = count
            remaining &= ~hit
    return remaining, dropped
