"""Linear assignment with lapjv-style cost limits, class gating and a centre-distance gate."""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from .geometry import iou_2d


def assign(cost: np.ndarray, row_limit, col_limit=None) -> tuple[np.ndarray, np.ndarray]:
    """Maximum-weight matching with weights (limit - cost): lapjv's `cost_limit` semantics.

    The (R+M)-square matrix holds `cost` top-left, real-to-dummy entries at limit/2 and dummy-to-dummy
    zeros, so a pair is worth matching only while its cost is below the limit (per row and column limits
    allow one solve over several class slices). Returns matched (rows, cols).
    """
    cost = np.asarray(cost, dtype=np.float64)
    r, m = cost.shape
    if col_limit is None:
        if np.ndim(row_limit) != 0:
            raise ValueError("assign: col_limit is required when row_limit is per row")
        col_limit = row_limit
    row_limit = np.broadcast_to(np.asarray(row_limit, dtype=np.float64), (r,))
    col_limit = np.broadcast_to(np.asarray(col_limit, dtype=np.float64), (m,))
    limit_pair = np.minimum(row_limit[:, None], col_limit[None, :])
    eligible = np.isfinite(cost) & (cost <= limit_pair)
    rows = np.flatnonzero(eligible.any(axis=1))
    cols = np.flatnonzero(eligible.any(axis=0))
    if len(rows) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    nr, nc = len(rows), len(cols)
    big = np.zeros((nr + nc, nr + nc))
    big[:nr, :nc] = np.where(eligible[rows][:, cols], cost[rows][:, cols], np.inf)
    big[:nr, nc:] = np.inf
    big[nr:, :nc] = np.inf
    big[np.arange(nr), nc + np.arange(nr)] = row_limit[rows] / 2               # real-to-dummy pairs
    big[nr + np.arange(nc), np.arange(nc)] = col_limit[cols] / 2
    ri, ci = linear_sum_assignment(big)
    real = (ri < nr) & (ci < nc)
    return rows[ri[real]], cols[ci[real]]


def gated_cost(similarity: np.ndarray, row_label: np.ndarray, col_label: np.ndarray,
               distance: np.ndarray | None = None, max_distance: float | None = None) -> np.ndarray:
    """cost = 1 - similarity, +inf across classes and (optionally) beyond the centre-distance gate."""
    cost = 1.0 - np.asarray(similarity, dtype=np.float64)
    mask = np.asarray(row_label)[:, None] != np.asarray(col_label)[None, :]
    if distance is not None and max_distance is not None:
        mask |= ~(distance < max_distance)
    cost[mask] = np.inf
    return cost


def match_image_boxes(box2d: np.ndarray, valid: np.ndarray, row_label: np.ndarray, row_limit: np.ndarray,
                      det_boxes: np.ndarray, det_label: np.ndarray, col_limit: np.ndarray):
    """`assign` on cost 1 - IoU2D, class-gated, of projected boxes (rows; invalid ones have IoU 0) to 2D
    detections. The IoU matrix is built for the valid rows only when no limit pair reaches 1, where an
    invalid row's cost could not be eligible. Returns matched (rows, cols)."""
    row_limit = np.asarray(row_limit, dtype=np.float64)
    col_limit = np.asarray(col_limit, dtype=np.float64)
    if len(row_limit) and len(col_limit) and min(row_limit.max(), col_limit.max()) < 1.0:
        rows = np.flatnonzero(valid)
        cost = gated_cost(iou_2d(box2d[rows], det_boxes), row_label[rows], det_label)
    else:
        rows = np.arange(len(box2d))
        cost = gated_cost(iou_2d(box2d, det_boxes, valid), row_label, det_label)
    r, c = assign(cost, row_limit[rows], col_limit)
    return rows[r], c

