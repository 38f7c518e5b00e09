"""CLEAR-MOT frame-by-frame matching, run for every scene, class and score threshold at once.

The rule (Bernardin & Stiefelhagen 2008, as py-motmetrics implements it and the devkit uses it): in each frame,
a GT object keeps the hypothesis it was last matched to if that pair is still within the distance gate
(objects in frame order claim first); the rest are matched by a minimum-cost assignment that first maximises
the number of gated pairs and then minimises their total distance; a match whose object was last matched to
another hypothesis is an identity switch. Unmatched objects are misses, unmatched hypotheses false positives.

Every (threshold lane, scene) is an independent sequence, so all of them advance one frame index per step:
the only state is, per lane and object, the hypothesis it was last matched to. The assignment decomposes into
connected components of the gated pairs; single pairs are matched directly, small components by enumerating
assignments (vectorised over components), larger ones with scipy's Hungarian solver.
"""
from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .data import Boxes
from .settings import DIST_TH_TP

_ENUMERATE_UP_TO = 5            # components up to 5 x 5 are solved by enumerating all assignments
_UNGATED = 16.0                 # cost of a non-edge in the enumeration: more than any 5 gated pairs together


@dataclass(frozen=True)
class Pairs:
    """Every gated (GT, prediction) pair of the same scene, frame and class, sorted by frame index.

    The devkit's distances come from sklearn's expansion |a|^2 - 2 a.b + |b|^2 whose a.b is a BLAS product,
    rounded differently for a matrix-matrix product (`dist`), a matrix-vector one (`dist_gemv`: exactly one GT
    box or one prediction in the frame) and a single product (`dist_dot`: one of each), and differently again on
    another CPU (`blas_roundings`). Near zero distance that rounding is the whole value.
    """

    frame: np.ndarray
    obj: np.ndarray          # GT track id
    hyp: np.ndarray          # predicted track id
    dist: np.ndarray
    gt_order: np.ndarray     # position of the GT box in its frame (earlier objects keep their match first)
    label: np.ndarray
    score: np.ndarray        # the prediction's (track-averaged) score
    dist_gemv: np.ndarray = None
    group: np.ndarray = None  # (scene, frame, class) group of the pair
    n_gt: np.ndarray = None   # GT boxes in that group
    dist_dot: np.ndarray = None

    def __len__(self) -> int:
        return len(self.frame)


@dataclass(frozen=True)
class Matches:
    """One row per match: lane, GT track, hypothesis, frame index, distance, the matched box's score, switch."""

    lane: np.ndarray
    obj: np.ndarray
    hyp: np.ndarray
    frame: np.ndarray
    dist: np.ndarray
    score: np.ndarray
    switch: np.ndarray


def _group_key(b: Boxes, n_frames: int, n_labels: int) -> np.ndarray:
    return (b.scene * n_frames + b.frame) * n_labels + b.label


def gated_pairs(gt: Boxes, pred: Boxes, n_labels: int) -> Pairs:
    """All pairs closer than the gate; distances as sklearn's euclidean_distances computes them."""
    n_frames = int(max(gt.frame.max(initial=0), pred.frame.max(initial=0))) + 1
    gk, pk = _group_key(gt, n_frames, n_labels), _group_key(pred, n_frames, n_labels)
    p_sorted = np.argsort(pk, kind="stable")
    lo = np.searchsorted(pk[p_sorted], gk, side="left")
    per_gt = np.searchsorted(pk[p_sorted], gk, side="right") - lo
    gi = np.repeat(np.arange(len(gk)), per_gt)
    offset = np.arange(len(gi)) - np.repeat(np.cumsum(per_gt) - per_gt, per_gt)
    pj = p_sorted[lo[gi] + offset]
    a, b = gt.xy[gi], pred.xy[pj]
    rounding = blas_roundings()
    by_rounding = {r: _sklearn_distance(a, b, _dot(a, b, r)) for r in set(rounding.values())}   # once each
    d, d_gemv, d_dot = (by_rounding[rounding[shape]] for shape in ("gemm", "gemv", "dot"))
    keep = np.flatnonzero(np.minimum.reduce(list(by_rounding.values())) < DIST_TH_TP)
    keep = keep[np.argsort(gt.frame[gi[keep]], kind="stable")]
    gi, pj = gi[keep], pj[keep]
    group, n_gt = np.unique(gk, return_inverse=True, return_counts=True)[1:]
    return Pairs(gt.frame[gi], gt.track[gi], pred.track[pj], d[keep], gt.order[gi], gt.label[gi], pred.score[pj],
                 d_gemv[keep], group[gi], n_gt[group[gi]], d_dot[keep])


def predictions_per_lane(gt: Boxes, pred: Boxes, pred_lanes: np.ndarray, n_labels: int) -> np.ndarray:
    """[group, lane]: predictions of each GT (scene, frame, class) group that take part in each lane."""
    n_frames = int(max(gt.frame.max(initial=0), pred.frame.max(initial=0))) + 1
    groups = np.unique(_group_key(gt, n_frames, n_labels))
    pk = _group_key(pred, n_frames, n_labels)
    g = np.minimum(np.searchsorted(groups, pk), max(len(groups) - 1, 0))
    inside = (g < len(groups)) & (groups[g] == pk) if len(groups) else np.zeros(len(pk), dtype=bool)
    width = int(pred_lanes.max(initial=0)) + 1
    counts = np.bincount(g[inside] * width + pred_lanes[inside], minlength=len(groups) * width)
    at_least = np.cumsum(counts.reshape(len(groups), width)[:, ::-1], axis=1)[:, ::-1]
    return np.ascontiguousarray(at_least[:, 1:]) if width > 1 else np.zeros((len(groups), 1), dtype=np.int64)


def _sklearn_distance(a: np.ndarray, b: np.ndarray, dot: np.ndarray) -> np.ndarray:
    """sqrt(max(-2 a.b + |a|^2 + |b|^2, 0)), summed in sklearn's order."""
    d2 = -2.0 * dot
    d2 += a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1]
    d2 += b[:, 0] * b[:, 0] + b[:, 1] * b[:, 1]
    return np.sqrt(np.maximum(d2, 0.0))


ROUNDINGS = ("fma_last", "fma_first", "plain")


def _dot(a: np.ndarray, b: np.ndarray, rounding: str) -> np.ndarray:
    """Row-wise a.b of (N, 2) arrays as a BLAS kernel rounds it: `fma_last` fma(a1, b1, a0 b0), `fma_first`
    fma(a0, b0, a1 b1), `plain` a0 b0 + a1 b1 (two roundings)."""
    if rounding == "fma_last":
        return _fma(a[:, 1], b[:, 1], a[:, 0] * b[:, 0])
    if rounding == "fma_first":
        return _fma(a[:, 0], b[:, 0], a[:, 1] * b[:, 1])
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]


@functools.lru_cache(maxsize=None)
def blas_roundings() -> dict[str, str]:
    """How numpy's `X @ Y.T` (sklearn's product) rounds on this machine, per shape of (n, 2) @ (2, m): `dot`
    (n = m = 1), `gemv` (exactly one of them 1), `gemm`. The BLAS library picks its kernel by CPU (FMA or not,
    which product first), so it is probed once on near-equal points, where the roundings differ most."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-2000.0, 2000.0, (96, 2))
    y = x + rng.normal(0.0, 1e-3, x.shape) * (rng.random((96, 1)) < 0.5)
    shapes = {"dot": (1, 1), "gemv": (1, 3), "gemm": (3, 3)}
    out = {}
    for shape, (n, m) in shapes.items():
        got, pairs = [], []
        for i in range(0, 96 - 3, 3):
            xa, yb = x[i:i + n], y[i:i + m]
            got.append((xa @ yb.T).ravel())
            pairs.append((np.repeat(xa, m, axis=0), np.tile(yb, (n, 1))))
        got = np.concatenate(got)
        a, b = (np.concatenate(p) for p in zip(*pairs))
        exact = [r for r in ROUNDINGS if np.array_equal(_dot(a, b, r), got)]
        out[shape] = exact[0] if exact else min(ROUNDINGS, key=lambda r: np.abs(_dot(a, b, r) - got).sum())
    return out


def _fma(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """a * b + c with a single rounding (as BLAS kernels compute it), by error-free transformations."""
    split = 134217729.0 * a                       # Veltkamp split, 2^27 + 1
    a_hi = split - (split - a)
    a_lo = a - a_hi
    split = 134217729.0 * b
    b_hi = split - (split - b)
    b_lo = b - b_hi
    p = a * b
    e = ((a_hi * b_hi - p) + a_hi * b_lo + a_lo * b_hi) + a_lo * b_lo      # a * b = p + e exactly
    s = p + c
    v = s - p
    t = (p - (s - v)) + (c - v)                                           # p + c = s + t exactly
    return s + (t + e)


class _Scratch:
    """Reusable per-key flags and counters (cleared after each use)."""

    def __init__(self, size: int) -> None:
        self.flag = np.zeros(size, dtype=bool)

    def mark(self, keys: np.ndarray) -> None:
        self.flag[keys] = True

    def clear(self, keys: np.ndarray) -> None:
        self.flag[keys] = False


def match_lanes(pairs: Pairs, lanes: np.ndarray, n_obj: int, n_hyp: int, n_pred: np.ndarray) -> Matches:
    """Run the matching for every lane: pair p takes part in lanes 0 .. lanes[p] - 1 (its score passes them).

    n_pred[group, lane]: predictions of the pair's group taking part in that lane (it picks the BLAS rounding).
    """
    n_lanes = int(lanes.max(initial=0))
    state = np.full(max(n_lanes, 1) * n_obj, -1, dtype=np.int64)   # per (lane, object): last matched hypothesis
    obj_taken, hyp_taken = _Scratch(state.size), _Scratch(max(n_lanes, 1) * n_hyp)
    bounds = np.r_[0, np.flatnonzero(np.diff(pairs.frame)) + 1, len(pairs)]
    out = []
    for s, e in zip(bounds[:-1], bounds[1:]):
        k = lanes[s:e]
        p = np.repeat(np.arange(s, e), k)
        if len(p) == 0:
            continue
        lane = np.arange(len(p)) - np.repeat(np.cumsum(k) - k, k)
        one_gt, one_pred = pairs.n_gt[p] == 1, n_pred[pairs.group[p], lane] == 1
        dist = np.select([one_gt & one_pred, one_gt | one_pred], [pairs.dist_dot[p], pairs.dist_gemv[p]], pairs.dist[p])
        gated = dist < DIST_TH_TP
        p, lane, dist = p[gated], lane[gated], dist[gated]
        ko, kh = lane * n_obj + pairs.obj[p], lane * n_hyp + pairs.hyp[p]
        picked, switch = _match_step(ko, kh, pairs.hyp[p], pairs.gt_order[p], dist, state, obj_taken, hyp_taken)
        state[ko[picked]] = pairs.hyp[p[picked]]
        rows = p[picked]
        out.append((lane[picked], pairs.obj[rows], pairs.hyp[rows], pairs.frame[rows], dist[picked],
                    pairs.score[rows], switch))
    if not out:
        empty = np.zeros(0, dtype=np.int64)
        return Matches(empty, empty, empty, empty, np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool))
    return Matches(*(np.concatenate(c) for c in zip(*out)))


def _match_step(ko, kh, hyp, gt_order, dist, state, obj_taken: _Scratch, hyp_taken: _Scratch):
    """Matched row indices of one frame step and, per match, whether it is an identity switch."""
    carry = np.flatnonzero(state[ko] == hyp)
    if len(carry):
        first = np.lexsort((gt_order[carry], kh[carry]))
        carry = carry[first]
        carry = carry[np.r_[True, kh[carry][1:] != kh[carry][:-1]]]
    obj_taken.mark(ko[carry])
    hyp_taken.mark(kh[carry])
    rest = np.flatnonzero(~obj_taken.flag[ko] & ~hyp_taken.flag[kh])
    obj_taken.clear(ko[carry])
    hyp_taken.clear(kh[carry])
    new = _assign(ko[rest], kh[rest], dist[rest])
    new = rest[new]
    prev = state[ko[new]]
    switch = (prev >= 0) & (prev != hyp[new])
    return np.r_[carry, new], np.r_[np.zeros(len(carry), dtype=bool), switch]


def _assign(ko: np.ndarray, kh: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Rows chosen by max-cardinality, min-distance assignment of the (object, hypothesis) pairs given."""
    if len(ko) == 0:
        return np.zeros(0, dtype=np.int64)
    uo, io, no = np.unique(ko, return_inverse=True, return_counts=True)
    uh, ih, nh = np.unique(kh, return_inverse=True, return_counts=True)
    single = (no[io] == 1) & (nh[ih] == 1)
    chosen = [np.flatnonzero(single)]
    multi = np.flatnonzero(~single)
    if len(multi):
        chosen.append(_assign_components(io[multi], ih[multi], dist[multi], len(uo), multi))
    return np.sort(np.concatenate(chosen))


def _assign_components(io: np.ndarray, ih: np.ndarray, dist: np.ndarray, n_o: int, rows: np.ndarray) -> np.ndarray:
    """Solve each connected component of the bipartite pair graph; returns chosen entries of `rows`."""
    n_nodes = n_o + int(ih.max()) + 1
    graph = coo_matrix((np.ones(len(io)), (io, n_o + ih)), shape=(n_nodes, n_nodes))
    _, label = connected_components(graph, directed=True, connection="weak")
    comp = label[io]
    o_local, n_obj = _local_index(comp, io)
    h_local, n_hyp = _local_index(comp, ih)
    size = np.maximum(n_obj, n_hyp)
    picked = []
    for n in np.unique(size[comp]):
        members = np.flatnonzero(size[comp] == n)
        if n <= _ENUMERATE_UP_TO:
            picked.append(members[_enumerate(comp[members], o_local[members], h_local[members], dist[members],
                                             int(n))])
        else:
            picked.append(_hungarian(comp[members], o_local[members], h_local[members], dist[members], members))
    return rows[np.concatenate(picked)]


def _local_index(comp: np.ndarray, node: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row: the node's index among its component's nodes of that side; per component: that side's size."""
    pairs = np.unique(np.stack([comp, node], 1), axis=0)
    starts = np.r_[0, np.flatnonzero(np.diff(pairs[:, 0])) + 1]
    counts = np.diff(np.r_[starts, len(pairs)])
    local_of_pair = np.arange(len(pairs)) - np.repeat(starts, counts)
    where = np.searchsorted(pairs[:, 0] * (node.max() + 1) + pairs[:, 1], comp * (node.max() + 1) + node)
    n_comp = int(comp.max()) + 1
    per_comp = np.zeros(n_comp, dtype=np.int64)
    per_comp[pairs[starts, 0]] = counts
    return local_of_pair[where], per_comp


_PERMUTATIONS = {n: np.array(list(itertools.permutations(range(n))), dtype=np.int64)
                 for n in range(2, _ENUMERATE_UP_TO + 1)}


def _enumerate(comp, o_local, h_local, dist, n: int) -> np.ndarray:
    """Best assignment of each n x n (padded) component by trying all n! permutations at once."""
    ids, c = np.unique(comp, return_inverse=True)
    cost = np.full((len(ids), n, n), _UNGATED)
    row_of = np.full((len(ids), n, n), -1, dtype=np.int64)
    cost[c, o_local, h_local] = dist
    row_of[c, o_local, h_local] = np.arange(len(comp))
    perms = _PERMUTATIONS[n]
    totals = cost[:, np.arange(n)[None, :], perms].sum(axis=2)          # (components, n!)
    best = perms[np.argmin(totals, axis=1)]                               # (components, n)
    rows = row_of[np.arange(len(ids))[:, None], np.arange(n)[None, :], best]
    return rows[rows >= 0]


def _hungarian(comp, o_local, h_local, dist, members) -> np.ndarray:
    """Large components, one scipy assignment each (non-edges priced out of every optimal solution)."""
    chosen = []
    order = np.argsort(comp, kind="stable")
    bounds = np.r_[0, np.flatnonzero(np.diff(comp[order])) + 1, len(order)]
    for s, e in zip(bounds[:-1], bounds[1:]):
        idx = order[s:e]
        shape = (int(o_local[idx].max()) + 1, int(h_local[idx].max()) + 1)
        cost = np.full(shape, 2.0 * min(shape) * (DIST_TH_TP + 1.0) + 1.0)
        row_of = np.full(shape, -1, dtype=np.int64)
        cost[o_local[idx], h_local[idx]] = dist[idx]
        row_of[o_local[idx], h_local[idx]] = idx
        r, c = linear_sum_assignment(cost)
        got = row_of[r, c]
        chosen.append(got[got >= 0])
    return members[np.concatenate(chosen)] if chosen else np.zeros(0, dtype=np.int64)
