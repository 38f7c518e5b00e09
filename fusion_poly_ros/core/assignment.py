"""Linear assignment with lapjv-style cost limits, class gating and a centre-distance gate."""
from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .kernels import image_cost_kernel, image_match_kernel, lap_kernel
from .types import Detections2D

MAX_PAIRS = 5000      # eligible pairs per solve (nuScenes density: <= 100, 3x density: <= 330)
DENSE_MAX = 600       # rows + columns up to which the dense solver is used (3x nuScenes density: <= 430)


def assign(cost: np.ndarray, row_limit, col_limit=None, max_pairs: int = MAX_PAIRS,
           stats: Counter | None = None, components: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Maximum-weight matching with weights (limit - cost): lapjv's `cost_limit` semantics.

    Every row and column has a dummy partner at limit/2, so a pair is worth matching only while its cost is
    below the limit (per row and column limits allow one solve over several class slices). Bounded work: of
    more than `max_pairs` eligible pairs only the `max_pairs` cheapest stay (the rest are counted in
    stats["assign_pairs_over_cap"]), and problems larger than DENSE_MAX rows + columns are solved on the
    sparse graph of eligible pairs. Up to DENSE_MAX, one compiled call (`kernels.lap_kernel`: the (R+C)-square
    matrix of real pairs, real-to-dummy pairs at limit/2 and dummy-to-dummy zeros, solved with the matching of
    scipy's linear_sum_assignment without importing scipy.optimize, ~0.5 s of the node's start). With
    `components`, each connected component of the eligible pairs is solved on its own: the same optimum in far
    less work on sparse problems, but where optima tie exactly (costs at a limit of 1 from IoU-0 rows) it may
    pick another than the single solve; FACM's 3D stages use it (their A-gIoU costs do not tie). Returns
    matched (rows, cols).
    """
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    r, m = cost.shape
    if col_limit is None:
        if np.ndim(row_limit) != 0:
            raise ValueError("assign: col_limit is required when row_limit is per row")
        col_limit = row_limit
    row_limit, col_limit = _limits(row_limit, r), _limits(col_limit, m)
    ri, ci, over, status, eligible = lap_kernel(cost, row_limit, col_limit, max_pairs, DENSE_MAX, components)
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
                      dets: CameraDetections, col_limit: np.ndarray,
                      stats: Counter | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`assign` on cost 1 - IoU2D, class-gated, per camera: the projected boxes (C, N, 4) (invalid ones have IoU
    0; labels and limits (N,) are the same in every camera) against each camera's 2D detections, `dets` of all
    cameras concatenated (`concat_dets`), col_limit (M,). One compiled call (`kernels.image_match_kernel`); a
    camera beyond the dense solver's size is solved by `assign` itself.
    Returns matched (rows, cols, cameras), cols into the camera's own detections, by camera, then row."""
    start = dets.start
    shape = (len(start) - 1, len(row_label))
    a = np.ascontiguousarray(box2d, dtype=np.float64).reshape(shape + (4,))
    ok = np.ascontiguousarray(valid, dtype=bool).reshape(shape)
    label = np.ascontiguousarray(row_label, dtype=np.int64)
    row_limit = np.ascontiguousarray(row_limit, dtype=np.float64)
    col_limit = np.ascontiguousarray(col_limit, dtype=np.float64)
    rows, cols, cam, left = image_match_kernel(a, ok, label, row_limit, dets.boxes, dets.label, col_limit, start,
                                               MAX_PAIRS, DENSE_MAX)
    if left.any():
        rows, cols, cam = _with_assign(rows, cols, cam, np.flatnonzero(left), a, ok, label, row_limit, dets, start,
                                       col_limit, stats)
    return rows, cols - start[cam], cam


def _with_assign(rows, cols, cam, left, a, valid, label, row_limit, dets, start, col_limit, stats):
    """The kernel's matches with those of the cameras it `left`, solved by `assign` on the same cost."""
    parts = [(rows, cols, cam)]
    for c in left:
        s, e = start[c], start[c + 1]
        cost = image_cost_kernel(a[c], dets.boxes[s:e], valid[c], label, dets.label[s:e])
        r, k = assign(cost, row_limit, col_limit[s:e], MAX_PAIRS, stats)
        parts.append((r, s + k, np.full(len(r), c)))
    rows, cols, cam = (np.concatenate(p) for p in zip(*parts))
    order = np.argsort(cam, kind="stable")
    return rows[order], cols[order], cam[order]


class CameraDetections(NamedTuple):
    """The 2D detections of C cameras concatenated (M rows), camera c's at start[c]:start[c + 1]."""

    boxes: np.ndarray      # (M, 4)
    score: np.ndarray      # (M,)
    label: np.ndarray      # (M,) int64
    start: np.ndarray      # (C + 1,) int64


def concat_dets(dets2d: Sequence[Detections2D]) -> CameraDetections:
    """The cameras' detections concatenated."""
    start = np.zeros(len(dets2d) + 1, np.int64)
    start[1:] = np.cumsum([len(d) for d in dets2d])
    if not len(dets2d):
        return CameraDetections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64), start)
    return CameraDetections(np.concatenate([d.boxes for d in dets2d]), np.concatenate([d.score for d in dets2d]),
                            np.concatenate([d.label for d in dets2d]), start)
