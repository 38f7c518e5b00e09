"""Linear assignment with lapjv-style cost limits, class gating and a centre-distance gate."""
from __future__ import annotations

from collections import Counter

import numpy as np

from .kernels import image_cost_kernel, lap_kernel

MAX_PAIRS = 5000      # eligible pairs per solve (nuScenes density: <= 100, 3x density: <= 330)
DENSE_MAX = 600       # rows + columns up to which the dense solver is used (3x nuScenes density: <= 430)


def assign(cost: np.ndarray, row_limit, col_limit=None, max_pairs: int = MAX_PAIRS,
           stats: Counter | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Maximum-weight matching with weights (limit - cost): lapjv's `cost_limit` semantics.

    Every row and column has a dummy partner at limit/2, so a pair is worth matching only while its cost is
    below the limit (per row and column limits allow one solve over several class slices). Bounded work: of
    more than `max_pairs` eligible pairs only the `max_pairs` cheapest stay (the rest are counted in
    stats["assign_pairs_over_cap"]), and problems larger than DENSE_MAX rows + columns are solved on the
    sparse graph of eligible pairs. Up to DENSE_MAX, one compiled call (`kernels.lap_kernel`: the (R+C)-square
    matrix of real pairs, real-to-dummy pairs at limit/2 and dummy-to-dummy zeros, solved with the matching of
    scipy's linear_sum_assignment without importing scipy.optimize, ~0.5 s of the node's start). Returns
    matched (rows, cols).
    """
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    r, m = cost.shape
    if col_limit is None:
        if np.ndim(row_limit) != 0:
            raise ValueError("assign: col_limit is required when row_limit is per row")
        col_limit = row_limit
    row_limit, col_limit = _limits(row_limit, r), _limits(col_limit, m)
    ri, ci, over, status, eligible = lap_kernel(cost, row_limit, col_limit, max_pairs, DENSE_MAX)
    if over and stats is not None:
        stats["assign_pairs_over_cap"] += over
    if status == 1:
        raise ValueError("assign: no full matching (a row or column without a finite dummy limit)")
    if status == 2:
        rows, cols = ri, ci
        ri, ci = _solve_sparse(cost[rows][:, cols], eligible[rows][:, cols], row_limit[rows] / 2,
                               col_limit[cols] / 2)
        return rows[ri], cols[ci]
    return ri, ci


def _limits(limit, n: int) -> np.ndarray:
    """A scalar or per-line limit as a contiguous (n,) float array."""
    a = np.asarray(limit, dtype=np.float64)
    return a if a.shape == (n,) and a.flags.c_contiguous else np.ascontiguousarray(np.broadcast_to(a, (n,)))


def _solve_sparse(cost: np.ndarray, eligible: np.ndarray, row_dummy: np.ndarray, col_dummy: np.ndarray):
    """The same problem on its sparse graph: eligible pairs, each row's and column's dummy, and a dummy-to-dummy
    edge per eligible pair (all a full matching needs). Weights are shifted by 1 (every full matching has
    R + C edges, so the optimum is unchanged; no edge weighs 0). Only problems beyond 3x nuScenes density come
    here, so scipy.sparse is imported on first use (a few hundred ms once), not at the node's start."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import min_weight_full_bipartite_matching
    nr, nc = cost.shape
    i, j = np.nonzero(eligible)
    ar_r, ar_c = np.arange(nr), np.arange(nc)
    left = np.concatenate([i, ar_r, nr + ar_c, nr + j])
    right = np.concatenate([j, nc + ar_r, ar_c, nc + i])
    weight = np.concatenate([cost[i, j], row_dummy, col_dummy, np.zeros(len(i))]) + 1.0
    graph = csr_matrix((weight, (left, right)), shape=(nr + nc, nr + nc))
    ri, ci = min_weight_full_bipartite_matching(graph)
    real = (ri < nr) & (ci < nc)
    return ri[real], ci[real]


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
                      det_boxes: np.ndarray, det_label: np.ndarray, col_limit: np.ndarray,
                      stats: Counter | None = None):
    """`assign` on cost 1 - IoU2D, class-gated, of projected boxes (rows; invalid ones have IoU 0) to 2D
    detections (compiled: `kernels.image_cost_kernel`). The cost matrix is built for the valid rows only when
    no limit pair reaches 1, where an invalid row's cost could not be eligible. Returns matched (rows, cols)."""
    row_limit = np.asarray(row_limit, dtype=np.float64)
    col_limit = np.asarray(col_limit, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if len(row_limit) and len(col_limit) and min(row_limit.max(), col_limit.max()) < 1.0:
        rows = np.flatnonzero(valid)
    else:
        rows = np.arange(len(box2d))
    a = np.ascontiguousarray(np.asarray(box2d, dtype=np.float64).reshape(-1, 4)[rows])
    b = np.ascontiguousarray(np.asarray(det_boxes, dtype=np.float64).reshape(-1, 4))
    labels = np.ascontiguousarray(np.asarray(row_label, dtype=np.int64)[rows])
    cost = image_cost_kernel(a, b, np.ascontiguousarray(valid[rows]), labels,
                             np.ascontiguousarray(det_label, dtype=np.int64))
    r, c = assign(cost, row_limit[rows], col_limit, stats=stats)
    return rows[r], c
