"""Decoded detection messages: the valid rows, the header, and the dropped rows by reason (core validator)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusion_poly_ros.core.preprocess import drop_rows, invalid_rows_2d, invalid_rows_3d, rows_valid_2d, rows_valid_3d
from fusion_poly_ros.core.types import Detections2D, Detections3D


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


def finish_3d(boxes: np.ndarray, vel: np.ndarray, score: np.ndarray, labels: np.ndarray, stamp: float,
              frame_id: str, extra_drops: dict[str, np.ndarray] | None = None) -> Decoded3D:
    """Drop invalid 3D rows (`extra_drops` first, then the core's reasons; core label -1 = unknown class)."""
    if not extra_drops and rows_valid_3d(boxes, vel, score, labels):
        return Decoded3D(Detections3D(boxes, vel, score, labels), stamp, frame_id, {}, len(boxes))
    checks = {**(extra_drops or {}), **invalid_rows_3d(boxes, vel, score, labels)}
    keep, dropped = drop_rows(len(boxes), checks)
    dets = Detections3D(boxes, vel, score, labels)
    return Decoded3D(dets.subset(keep) if dropped else dets, stamp, frame_id, dropped, len(boxes))


def finish_2d(boxes: np.ndarray, score: np.ndarray, labels: np.ndarray, stamp: float, frame_id: str,
              extra_drops: dict[str, np.ndarray] | None = None) -> Decoded2D:
    """Drop invalid 2D rows (`extra_drops` first, then the core's reasons; core label -1 = unknown class)."""
    if not extra_drops and rows_valid_2d(boxes, score, labels):
        return Decoded2D(Detections2D(boxes, score, labels), stamp, frame_id, {}, len(boxes))
    checks = {**(extra_drops or {}), **invalid_rows_2d(boxes, score, labels)}
    keep, dropped = drop_rows(len(boxes), checks)
    dets = Detections2D(boxes, score, labels)
    return Decoded2D(dets.subset(keep) if dropped else dets, stamp, frame_id, dropped, len(boxes))
