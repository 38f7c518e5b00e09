"""Compiled per-box kernels (numba, compiled once and cached on disk): GAAM's solve, the box projection (cull,
corners, pinhole, hull-image clip), the class-gated image IoU cost of the 2D matchings, `assign`'s eligible
pairs, LAP matrix and solve (one call) and the camera motion update's EKF step.

GAAM evaluates the clipped image bounds of ~60 boxes and their IoU gradient 10 times per sync tick; in numpy
that is ~100 calls per evaluation on arrays of a few dozen rows, i.e. per-call overhead (the matchings and the
projection likewise run a few dozen calls per camera on ~40-300 rows). These kernels loop over the boxes
instead and do the same IEEE operations in the same order as the numpy expressions they replaced (no fast-math,
so no fused multiply-adds; transcendental functions stay in numpy): the results are bit-identical. Matrix
products stay in numpy (BLAS sums in its own order, with fused multiply-adds), but for the box projection, GAAM's
Levenberg-Marquardt solve and the camera motion update's EKF step: their small products and solves are written
out, so their results equal numpy's to rounding (relative 1e-13), not bit for bit.
numba caches the machine code in `__pycache__` beside this file (or, if that is not writable, in its user-wide
cache directory), so only the first run on a machine compiles (tens of seconds of CPU; `make venv` does it once).
A compiled call of a helper costs a reference count update per array argument (and a view, e.g. `b[n]`, one
more): ~50-100 ns each, more than the arithmetic of one box. The per-box paths of the projection and of GAAM's
solve therefore pass helpers only scalars and tuples, or inline them (`inline="always"`: no call, no update).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .geometry import _CORNER_SIGNS

# bound b of an image box [x1, y1, x2, y2]: its coordinate (u or v), the other one, and its sign
_COORD = (0, 1, 0, 1)
_SIGN = (-1.0, -1.0, 1.0, 1.0)


@njit(cache=True, inline="always")
def _arg_extreme(values, keep, c, upper: bool) -> int:
    """numpy's argmin (upper False) or argmax of row c of `values` where `keep`, inf / -inf elsewhere: the first
    extreme, the first NaN if there is one."""
    fill = -np.inf if upper else np.inf
    best, at = fill, 0
    for i in range(values.shape[1]):
        v = values[c, i] if keep[c, i] else fill
        if v != v:
            return i
        if (v > best) if upper else (v < best):
            best, at = v, i
    return at


@njit(cache=True)
def clipped_bounds_kernel(pix, KR, size, exact, edges):
    """`gaam.clipped_bounds` (see there) for homogeneous corner pixels pix (m, 3, 8), KR (m, 3, 3), image sizes
    (m, 2), the rows to clip exactly (m,) and the box edges (S, 2): boxes (m, 4), valid (m,), dbox (m, 4, 3)."""
    m = pix.shape[0]
    box = np.empty((m, 4))
    valid = np.zeros(m, dtype=np.bool_)
    dbox = np.empty((m, 4, 3))
    uv = np.empty((2, 8))
    depth = np.empty(8)
    clip = _clip_scratch(8, len(edges))
    for n in range(m):
        valid[n] = _clipped_bounds_row(pix[n], KR[n], size[n], exact[n], edges, box[n], dbox[n], uv, depth, clip)
    return box, valid, dbox


@njit(cache=True)
def _clipped_bounds_row(pix, KR, size, exact, edges, box, dbox, uv, depth, clip) -> bool:
    """One row of `clipped_bounds_kernel`: writes box (4,) and dbox (4, 3) (scratch uv (2, 8), depth (8,) and
    `_clip_scratch`); returns whether it is valid."""
    front = True
    for p in range(8):
        depth[p] = pix[2, p]
        front &= depth[p] > 0
    for c in range(2):
        for p in range(8):
            uv[c, p] = pix[c, p] / depth[p]
    u_min, u_max = _arg_bounds(uv, 0)
    v_min, v_max = _arg_bounds(uv, 1)
    corner = (u_min, v_min, u_max, v_max)
    for b in range(4):
        c, at = _COORD[b], corner[b]
        box[b] = uv[c, at]
        for k in range(3):
            dbox[b, k] = (KR[c, k] - box[b] * KR[2, k]) / depth[at]
    inside, overlaps = front, True
    for c in range(2):
        inside &= (box[c] >= 0) & (box[2 + c] <= size[c])
        overlaps &= (box[c] <= size[c]) & (box[2 + c] >= 0)
    if front and not inside and exact and overlaps:
        return _cut_bounds(uv, depth, KR, size, edges, box, dbox, clip)
    return inside


@njit(cache=True, inline="always")
def _arg_bounds(uv, c):
    """`_arg_extreme` of row c of uv over every point: (argmin, argmax), both the first NaN if there is one."""
    low, high = 0, 0
    for p in range(uv.shape[1]):
        v = uv[c, p]
        if v != v:
            return p, p
        if v < uv[c, low]:
            low = p
        if v > uv[c, high]:
            high = p
    return low, high


@njit(cache=True, inline="always")
def _candidates(uv, size, edges, values, keep, t, d) -> None:
    """Candidate vertices of hull(points uv (2, P)) ∩ [0, W] x [0, H] per coordinate, as the former numpy
    projection.clip_candidates: the points inside the image; the image edges (x = 0, x = W; y = 0, y = H) where
    the hull's span on that edge line reaches into the image; the crossings of the segments `edges` (S, 2)
    with the other axis' image edges. Writes values and keep (2, P + 2 + 2S), the crossing parameters
    t (axis, edge, S; -1 if parallel) and the segments' directions d (2, S)."""
    npts, s = uv.shape[1], len(edges)
    keep[:] = False
    for p in range(npts):
        inside = (uv[0, p] >= 0) & (uv[0, p] <= size[0]) & (uv[1, p] >= 0) & (uv[1, p] <= size[1])
        for c in range(2):
            values[c, p] = uv[c, p]
            keep[c, p] = inside
    for c in range(2):
        for g in range(s):
            d[c, g] = uv[c, edges[g, 1]] - uv[c, edges[g, 0]]
    for axis in range(2):
        o = 1 - axis                                    # the other coordinate
        limit = size[o]
        for e in range(2):
            edge = 0.0 if e == 0 else size[axis]
            values[axis, npts + e] = edge
            low, high = np.inf, -np.inf
            for g in range(s):
                tt = (edge - uv[axis, edges[g, 0]]) / d[axis, g] if d[axis, g] != 0 else -1.0
                t[axis, e, g] = tt
                other = uv[o, edges[g, 0]] + tt * d[o, g]
                on_segment = (tt >= 0) & (tt <= 1)
                # a candidate of coordinate o: the crossing with this image edge of `axis`
                values[o, npts + 2 + e * s + g] = other
                keep[o, npts + 2 + e * s + g] = on_segment & (other >= 0) & (other <= limit)
                if on_segment:
                    low = _nan_min(low, other)
                    high = _nan_max(high, other)
            keep[axis, npts + e] = (low <= limit) & (high >= 0)


@njit(cache=True)
def clip_bounds_kernel(pts, size, edges):
    """Bounds of hull(pts[n]) ∩ [0, W] x [0, H] for points pts (N, 2, P) given coordinates first, sizes (N, 2)
    and segments `edges` (S, 2) that contain the hull's edges: boxes (N, 4) (-1 where invalid) and valid (N,)
    (the hull meets the image), as projection.clip_hull_bounds."""
    n_rows, npts, s = pts.shape[0], pts.shape[2], len(edges)
    boxes = np.full((n_rows, 4), -1.0)
    valid = np.zeros(n_rows, dtype=np.bool_)
    scratch = _clip_scratch(npts, s)
    for n in range(n_rows):
        valid[n] = _clip_row(pts[n], size[n], edges, boxes[n], scratch)
    return boxes, valid


@njit(cache=True)
def _clip_scratch(npts: int, s: int):
    """`_border_bounds`' scratch (values, keep, t, d as `_candidates` takes them) for hulls of `npts` points and
    `s` box edges."""
    return (np.empty((2, npts + 2 + 2 * s)), np.empty((2, npts + 2 + 2 * s), dtype=np.bool_), np.empty((2, 2, s)),
            np.empty((2, s)))


@njit(cache=True)
def _clip_row(pts, size, edges, out, scratch) -> bool:
    """One row of `clip_bounds_kernel`: the bounds of hull(pts (2, P)) ∩ image written to out (4,) if the hull
    meets the image (out is left alone otherwise), and whether it does (scratch: `_clip_scratch`)."""
    values, keep, t, d = scratch
    u0, v0, u1, v1 = _point_bounds(pts)
    meets, inside = _meets_inside(u0, v0, u1, v1, size[0], size[1])
    if meets and not inside:
        meets, u0, v0, u1, v1 = _border_bounds(pts, size, edges, values, keep, t, d)
    if meets:
        out[0], out[1], out[2], out[3] = u0, v0, u1, v1
    return meets


@njit(cache=True)
def _meets_inside(u0, v0, u1, v1, w, h):
    """Whether the bounds [u0, u1] x [v0, v1] of a hull's points may meet the image [0, w] x [0, h] (NaN bounds
    may), and whether they lie inside it."""
    meets = not ((u0 > w) | (u1 < 0)) and not ((v0 > h) | (v1 < 0))
    inside = (u0 >= 0) & (u1 <= w) & (v0 >= 0) & (v1 <= h)
    return meets, inside


@njit(cache=True, inline="always")
def _border_bounds(pts, size, edges, values, keep, t, d):
    """The bounds of hull(pts (2, P)) ∩ image for a hull crossing the image border: the extremes of the clip's
    `_candidates` (scratch values, keep, t, d). Returns (meets, u0, v0, u1, v1)."""
    _candidates(pts, size, edges, values, keep, t, d)
    u0, v0, u1, v1 = np.inf, np.inf, -np.inf, -np.inf
    for i in range(values.shape[1]):
        if keep[0, i]:
            u0, u1 = _nan_min(u0, values[0, i]), _nan_max(u1, values[0, i])
        if keep[1, i]:
            v0, v1 = _nan_min(v0, values[1, i]), _nan_max(v1, values[1, i])
    return np.isfinite(u0), u0, v0, u1, v1


@njit(cache=True)
def _point_bounds(pts):
    """np.min and np.max per coordinate of points pts (2, P) (NaN where any is): (u0, v0, u1, v1)."""
    u0, v0, u1, v1 = np.inf, np.inf, -np.inf, -np.inf
    for p in range(pts.shape[1]):
        u0, u1 = _nan_min(u0, pts[0, p]), _nan_max(u1, pts[0, p])
        v0, v1 = _nan_min(v0, pts[1, p]), _nan_max(v1, pts[1, p])
    return u0, v0, u1, v1


@njit(cache=True, inline="always")
def _cut_bounds(uv, depth, KR, size, edges, box, dbox, clip) -> bool:
    """`clipped_bounds` of one box crossing the image border (uv (2, 8), depth (8,)): each bound is the extreme
    of the clip's candidates and moves as the corner it is, as the crossing of a box edge with an image edge
    (sliding along the box edge), or not (an image edge). Writes box (4,) and dbox (4, 3) (scratch: clip, of
    `_clip_scratch`); returns whether the hull meets the image."""
    s = len(edges)
    values, keep, t, d = clip
    _candidates(uv, size, edges, values, keep, t, d)
    met = False
    for i in range(10 + 2 * s):
        met |= keep[0, i]
    for b in range(4):
        c = _COORD[b]
        at = _arg_extreme(values, keep, c, b >= 2)
        box[b] = values[c, at]
        if at < 8:
            for k in range(3):
                dbox[b, k] = (KR[c, k] - uv[c, at] * KR[2, k]) / depth[at]
        elif at < 10:
            for k in range(3):
                dbox[b, k] = 0.0
        else:
            crossing = at - 10
            g, e, axis = crossing % s, crossing // s, 1 - c
            i, j = edges[g, 0], edges[g, 1]
            t_at, d_c, d_a = t[axis, e, g], d[c, g], d[axis, g]
            d_a = d_a if d_a != 0 else 1.0
            for k in range(3):
                dp_c = (KR[c, k] - uv[c, i] * KR[2, k]) / depth[i]
                dp_a = (KR[axis, k] - uv[axis, i] * KR[2, k]) / depth[i]
                dd_c = (KR[c, k] - uv[c, j] * KR[2, k]) / depth[j] - dp_c
                dd_a = (KR[axis, k] - uv[axis, j] * KR[2, k]) / depth[j] - dp_a
                dbox[b, k] = dp_c + t_at * dd_c - d_c * (dp_a + t_at * dd_a) / d_a
    return met


@njit(cache=True)
def iou_gradient_kernel(a, b, area_b, valid):
    """`gaam._iou_and_gradient` of boxes a, b (m, 4) with b's areas, and the image residuals: (1 - IoU where
    valid, else 2) (m,) and d IoU / d a (m, 4), 0 where not valid."""
    m = a.shape[0]
    r = np.empty(m)
    grad = np.zeros((m, 4))
    for n in range(m):
        r[n], g = _iou_gradient((a[n, 0], a[n, 1], a[n, 2], a[n, 3]), (b[n, 0], b[n, 1], b[n, 2], b[n, 3]),
                                area_b[n], valid[n])
        grad[n, 0], grad[n, 1], grad[n, 2], grad[n, 3] = g
    return r, grad


@njit(cache=True)
def _iou_gradient(a, b, area_b, valid):
    """One row of `iou_gradient_kernel`, boxes a and b as tuples: (residual, d IoU / d a (4-tuple, zeros where
    not valid))."""
    raw_u = _nan_min(a[2], b[2]) - _nan_max(a[0], b[0])
    raw_v = _nan_min(a[3], b[3]) - _nan_max(a[1], b[1])
    side_u, side_v = _nan_max(raw_u, 0.0), _nan_max(raw_v, 0.0)
    size_u, size_v = a[2] - a[0], a[3] - a[1]
    inter = side_u * side_v
    union = size_u * size_v + area_b - inter
    safe = union if union > 0 else np.inf
    iou = inter / safe
    overlap = _nan_min(raw_u, raw_v) > 0
    if not valid:
        return 2.0, (0.0, 0.0, 0.0, 0.0)
    terms = (side_u, side_v, size_u, size_v, overlap, iou, safe)
    return 1.0 - iou, (_bound_gradient(0, a, b, terms), _bound_gradient(1, a, b, terms),
                       _bound_gradient(2, a, b, terms), _bound_gradient(3, a, b, terms))


@njit(cache=True)
def _bound_gradient(k, a, b, terms) -> float:
    """d IoU / d a[k] of `_iou_gradient` (terms: its sides, sizes, overlap, IoU and safe union)."""
    side_u, side_v, size_u, size_v, overlap, iou, safe = terms
    sign = _SIGN[k]
    side_other, size_other = (side_v, size_v) if _COORD[k] == 0 else (side_u, size_u)
    bounds = (a[k] * sign < b[k] * sign) & overlap
    d_inter = sign * (side_other if bounds else 0.0)
    d_area = sign * size_other
    return (d_inter - iou * (d_area - d_inter)) / safe


# ---------------------------------------------------------------- GAAM's Levenberg-Marquardt solve, compiled

@njit(cache=True)
def gaam_lm_kernel(base, KR, corner_pix, size, targets, target_area, w2, iterations, edges):
    """`gaam._lm_iterations` for centre-only states with exact bounds (`gaam._Problem.analytic`), one box at a
    time (`_lm_box`): corner pixels base (k, 3) + KR (k, 3, 3) x + corner_pix (k, 3, 8), image sizes (k, 2),
    target boxes (k, 4) and their areas (k,), prior weights w2 (k, 3), the iteration budget and the box edges.
    Returns x (k, 3) and the image residuals at the start and at x (k,)."""
    k = base.shape[0]
    x_out, r0, r_out = np.zeros((k, 3)), np.empty(k), np.empty(k)
    work = (np.empty((3, 8)), np.empty((2, 8)), np.empty(8), np.empty(4), np.empty((4, 3)), np.empty((3, 3)),
            np.empty((3, 1)))
    clip = _clip_scratch(8, len(edges))
    for n in range(k):
        x, r0[n], r_out[n] = _lm_box(n, base, KR, corner_pix, size, targets, target_area, w2, iterations, edges,
                                     work, clip)
        x_out[n, 0], x_out[n, 1], x_out[n, 2] = x
    return x_out, r0, r_out


@njit(cache=True, inline="always")
def _lm_box(n, base, KR, corner_pix, size, targets, target_area, w2, iterations, edges, work, clip):
    """Box n of `gaam_lm_kernel`: evaluation 0 linearises at x = 0, each further one at a damped step from the
    best state (the damped 3 x 3 system solved by elimination, `_solve_in_place`); a box stops on a step below
    1e-4 or a damping above 1e6. The linearisation is `_clipped_bounds_row` and `_iou_gradient` written out on
    scratch arrays, the products written out: the results equal the numpy loop's to rounding, not bit for bit.
    Inlined (see the module docstring). Returns (x, residual at 0, residual at x)."""
    pix, uv, depth, cut, dbox, A, Z = work
    b = (targets[n, 0], targets[n, 1], targets[n, 2], targets[n, 3])
    x = x_try = J = (0.0, 0.0, 0.0)
    r = r_start = cost = step = 0.0
    lam = 1e-3
    for it in range(iterations + 1):
        for i in range(3):                                   # the corner pixels at x_try
            q = base[n, i] + (KR[n, i, 0] * x_try[0] + KR[n, i, 1] * x_try[1] + KR[n, i, 2] * x_try[2])
            for p in range(8):
                pix[i, p] = q + corner_pix[n, i, p]
        front = True
        for p in range(8):
            depth[p] = pix[2, p]
            front &= depth[p] > 0
            uv[0, p] = pix[0, p] / depth[p]
            uv[1, p] = pix[1, p] / depth[p]
        u_min, u_max = _arg_bounds(uv, 0)
        v_min, v_max = _arg_bounds(uv, 1)
        box = (uv[0, u_min], uv[1, v_min], uv[0, u_max], uv[1, v_max])
        corner = (u_min, v_min, u_max, v_max)
        for e in range(4):
            c, at = _COORD[e], corner[e]
            for k in range(3):
                dbox[e, k] = (KR[n, c, k] - box[e] * KR[n, 2, k]) / depth[at]
        inside = front & (box[0] >= 0) & (box[2] <= size[n, 0]) & (box[1] >= 0) & (box[3] <= size[n, 1])
        overlaps = (box[0] <= size[n, 0]) & (box[2] >= 0) & (box[1] <= size[n, 1]) & (box[3] >= 0)
        valid = inside
        if front and not inside and overlaps:
            valid = _cut_bounds(uv, depth, KR[n], size[n], edges, cut, dbox, clip)
            box = (cut[0], cut[1], cut[2], cut[3])
        r_try, g = _iou_gradient(box, b, target_area[n], valid)
        J_try = (-(g[0] * dbox[0, 0] + g[1] * dbox[1, 0] + g[2] * dbox[2, 0] + g[3] * dbox[3, 0]),
                 -(g[0] * dbox[0, 1] + g[1] * dbox[1, 1] + g[2] * dbox[2, 1] + g[3] * dbox[3, 1]),
                 -(g[0] * dbox[0, 2] + g[1] * dbox[1, 2] + g[2] * dbox[2, 2] + g[3] * dbox[3, 2]))
        if it == 0:
            x, J, r, r_start, cost = x_try, J_try, r_try, r_try, r_try * r_try
        else:
            cost_try = r_try * r_try + (x_try[0] * x_try[0] * w2[n, 0] + x_try[1] * x_try[1] * w2[n, 1]
                                        + x_try[2] * x_try[2] * w2[n, 2])
            if cost_try < cost:
                x, J, r, cost, lam = x_try, J_try, r_try, cost_try, lam / 3.0
            else:
                lam *= 4.0
            if not (step >= 1e-4 and lam <= 1e6):
                break
        if it == iterations:
            break
        for i in range(3):
            for j in range(3):
                A[i, j] = J[i] * J[j]
            A[i, i] += w2[n, i] + lam * (J[i] * J[i] + w2[n, i])     # A + lam diag(A), A = J'J + W
            Z[i, 0] = J[i] * r + x[i] * w2[n, i]
        _solve_in_place(A, Z)
        x_try = (x[0] - Z[0, 0], x[1] - Z[1, 0], x[2] - Z[2, 0])
        step = _nan_max(_nan_max(_nan_max(0.0, abs(Z[0, 0])), abs(Z[1, 0])), abs(Z[2, 0]))
    return x, r_start, r


@njit(cache=True)
def _nan_max(x, y):
    """np.maximum of two floats (NaN if either is)."""
    if x != x or y != y:
        return np.nan
    return x if x >= y else y


@njit(cache=True)
def _nan_min(x, y):
    """np.minimum of two floats (NaN if either is)."""
    if x != x or y != y:
        return np.nan
    return x if x <= y else y


_warm = False


def warm_up() -> None:
    """Load (or, on a machine's first run, compile) every kernel a tick uses now, on tiny inputs, so that no tick
    pays for it: loading the cached machine code takes a few hundred ms once per process. Not loaded:
    `iou_gradient_kernel` and `clip_bounds_kernel`, which only the numpy references (`gaam._lm_iterations` of
    analytic problems, `projection.clip_hull_bounds`) call, and `image_cost_kernel` alone, which only image
    matchings beyond the dense solver's size call (`image_match_kernel` holds its own copy)."""
    global _warm
    if _warm:
        return
    from .projection import BOX_EDGES
    pix = np.ones((1, 3, 8))
    size = np.ones((1, 2))
    clipped_bounds_kernel(pix, np.ones((1, 3, 3)), size, np.ones(1, dtype=np.bool_), BOX_EDGES)
    gaam_lm_kernel(np.ones((1, 3)), np.ones((1, 3, 3)), pix, size, np.ones((1, 4)), np.ones(1), np.ones((1, 3)), 1,
                   BOX_EDGES)
    project_kernel(np.ones((1, 1, 7)), np.ones((1, 1)), np.zeros((1, 1)), np.eye(3)[None], np.eye(4)[None], size,
                   BOX_EDGES)
    lap_kernel(np.zeros((1, 1)), np.ones(1), np.ones(1), 1, 2, True)
    image_match_kernel(np.ones((1, 1, 4)), np.ones((1, 1), dtype=np.bool_), np.zeros(1, dtype=np.int64), np.ones(1),
                       np.ones((1, 4)), np.zeros(1, dtype=np.int64), np.ones(1), np.array([0, 1]), 1, 2)
    _warm_association()
    image_ekf_kernel(np.zeros((1, 1)), np.ones((1, 1, 1)), np.ones((1, 4, 1)), np.zeros((1, 4)), np.ones((1, 4)),
                     np.ones(1, dtype=np.int64), np.ones(5), np.ones((1, 1), dtype=np.bool_))
    offset_votes_kernel(np.ones((1, 1, 4)), np.ones((1, 1), dtype=np.bool_), np.zeros(1, dtype=np.int64),
                        np.ones((1, 1, 4)), np.zeros((1, 1), dtype=np.int64), np.ones((1, 1), dtype=np.bool_), 1.0)
    coarse_offsets_kernel(np.zeros((1, 2)), np.zeros(1, dtype=np.int64), 1, 1, 1.0)
    fit_rotations_kernel(np.ones((1, 3)), np.ones((1, 3)), np.ones(1), np.array([0, 1]), np.eye(3)[None], 1)
    matched_rays_kernel(np.ones((1, 7)), np.ones(1), np.zeros(1), np.ones((1, 4)), np.zeros(1, dtype=np.int64),
                        np.eye(3)[None], np.eye(4)[None], np.eye(3)[None], 1.0, 0.1)
    _warm_motion()
    _warm_frames()
    covered_kernel(np.ones((1, 7)), np.ones(1), np.zeros(1), np.eye(3)[None], np.eye(4)[None], size, BOX_EDGES)
    _warm = True


def _warm_association() -> None:
    """FACM's gated 3D cost and the scale-NMS (association_kernels.py), on one box."""
    from .association_kernels import gated_cost_kernel, nms_keep_kernel
    box, label, flag = np.ones((1, 7)), np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.bool_)
    gated_cost_kernel(box, label, box, label, flag, 1.0)
    nms_keep_kernel(box, label, 1.0, flag, np.ones(1))


def _warm_frames() -> None:
    """The ego pose interpolation (frontend.PoseBuffer), on two samples, and the input rows' validity check."""
    pose_at_kernel(np.array([0.0, 1.0]), np.zeros((2, 3)), np.stack([np.eye(3)] * 2), np.array([0.5]), 0.1,
                   np.empty((1, 4, 4)), np.zeros(1, dtype=np.bool_), np.zeros(3, dtype=np.int64))
    rows_valid_kernel(np.ones((1, 7)), np.zeros((1, 2)), np.ones(1), np.zeros(1, dtype=np.int64), 1, False)


def _warm_motion() -> None:
    """The tracker's Kalman and output kernels (motion_kernels.py), on one CV track."""
    from .motion_kernels import output_kernel, predict_kernel, update_kernel
    X, P, label = np.zeros((1, 13)), np.ones((1, 13, 13)), np.zeros(1, dtype=np.int64)
    model = label
    predict_kernel(X, P, label, model, np.ones((1, 13)), 0.1, 1.0, True)
    update_kernel(X, P, np.zeros(1, dtype=np.int64), np.zeros((1, 9)), label, model, np.ones((1, 9)))
    output_kernel(X, label, model, np.zeros(1))


@njit(cache=True, inline="always")
def _box_iou(a, i, area_a, b, j):
    """IoU of image boxes a[i] (area `area_a`) and b[j]; 0 for a zero-area union (as geometry.iou_2d)."""
    iw = _nan_max(_nan_min(a[i, 2], b[j, 2]) - _nan_max(a[i, 0], b[j, 0]), 0.0)
    ih = _nan_max(_nan_min(a[i, 3], b[j, 3]) - _nan_max(a[i, 1], b[j, 1]), 0.0)
    inter = iw * ih
    union = area_a + (b[j, 2] - b[j, 0]) * (b[j, 3] - b[j, 1]) - inter
    return inter / union if union > 0 else 0.0


@njit(cache=True)
def image_cost_kernel(a, b, valid_a, label_a, label_b):
    """Class-gated 1 - IoU (N, M) of image boxes a (N, 4) against b (M, 4), as assignment.gated_cost of
    geometry.iou_2d: IoU 0 for zero-area unions and for rows that are not `valid_a`, +inf across classes."""
    n, m = a.shape[0], b.shape[0]
    cost = np.empty((n, m))
    for i in range(n):
        area_a = (a[i, 2] - a[i, 0]) * (a[i, 3] - a[i, 1])
        for j in range(m):
            if label_a[i] != label_b[j]:
                cost[i, j] = np.inf
                continue
            cost[i, j] = 1.0 - (_box_iou(a, i, area_a, b, j) if valid_a[i] else 0.0)
    return cost


@njit(cache=True)
def eligible_pairs(cost, row_limit, col_limit):
    """`assignment.assign`'s eligible pairs (N, M): finite cost at most min(row limit, column limit) (a NaN limit
    or cost is never eligible), and their count."""
    n, m = cost.shape
    eligible = np.zeros((n, m), dtype=np.bool_)
    count = 0
    for i in range(n):
        for j in range(m):
            c = cost[i, j]
            if c != c or c == np.inf or c == -np.inf:
                continue
            if c <= _nan_min(row_limit[i], col_limit[j]):
                eligible[i, j] = True
                count += 1
    return eligible, count


@njit(cache=True)
def dense_square(cost, eligible, rows, cols, row_limit, col_limit):
    """The (R+C)-square LAP matrix of the eligible rows and columns: cost[rows][:, cols] where eligible (+inf
    elsewhere) top-left, row r's dummy at row_limit / 2 on (r, C + r), column c's at col_limit / 2 on (R + c, c),
    +inf on the other real-to-dummy pairs, zeros between dummies."""
    nr, nc = len(rows), len(cols)
    big = np.zeros((nr + nc, nr + nc))
    for a in range(nr):
        for b in range(nc):
            big[a, b] = cost[rows[a], cols[b]] if eligible[rows[a], cols[b]] else np.inf
        for b in range(nr):
            big[a, nc + b] = row_limit[rows[a]] / 2 if a == b else np.inf
    for a in range(nc):
        for b in range(nc):
            big[nr + a, b] = col_limit[cols[a]] / 2 if a == b else np.inf
    return big


@njit(cache=True)
def square_lap_kernel(cost):
    """Minimum-cost perfect matching of a square matrix (+inf: forbidden) by shortest augmenting paths with
    potentials (Jonker-Volgenant, as in Crouse 2016); returns (column of each row, feasible). Rows are augmented
    in order; Dijkstra scans the free columns from the last one down and, among columns at the same distance,
    takes the first unmatched one, so ties resolve as in scipy's linear_sum_assignment."""
    n = cost.shape[0]
    u, v = np.zeros(n), np.zeros(n)
    col_of, row_of = np.full(n, -1), np.full(n, -1)
    dist, parent = np.empty(n), np.empty(n, dtype=np.int64)
    todo = np.empty(n, dtype=np.int64)
    row_seen, col_seen = np.empty(n, dtype=np.bool_), np.empty(n, dtype=np.bool_)
    for start in range(n):
        dist[:] = np.inf
        parent[:] = -1
        row_seen[:] = False
        col_seen[:] = False
        for k in range(n):
            todo[k] = n - 1 - k
        left, reach, i, end = n, 0.0, start, -1
        while end < 0:
            row_seen[i] = True
            best, at = np.inf, -1
            for k in range(left):
                j = todo[k]
                d = reach + cost[i, j] - u[i] - v[j]
                if d < dist[j]:
                    parent[j], dist[j] = i, d
                if dist[j] < best or (dist[j] == best and row_of[j] < 0):
                    best, at = dist[j], k
            if best == np.inf:
                return col_of, False
            reach = best
            j = todo[at]
            col_seen[j] = True
            left -= 1
            todo[at] = todo[left]
            if row_of[j] < 0:
                end = j
            else:
                i = row_of[j]
        u[start] += reach
        for r in range(n):
            if row_seen[r] and r != start:
                u[r] += reach - dist[col_of[r]]
        for c in range(n):
            if col_seen[c]:
                v[c] -= reach - dist[c]
        j = end
        while True:
            i = parent[j]
            row_of[j] = i
            col_of[i], j = j, col_of[i]
            if i == start:
                break
    return col_of, True


@njit(cache=True)
def lap_kernel(cost, row_limit, col_limit, max_pairs, dense_max, components):
    """`assignment.assign` up to the sparse solve: the eligible pairs (`eligible_pairs`), of more than
    `max_pairs` only the `max_pairs` cheapest (stable order: row-major among equal costs), the rows and columns
    with an eligible pair, and for at most `dense_max` of them together the solve of `dense_square` by
    `square_lap_kernel`; with `components`, one connected component of the eligible pairs at a time (the same
    optimum, ~5-50x less work at FACM's ~35 + 35 rows and columns of ~40 pairs, but among exactly tied optima
    it may pick another than the single solve). Returns (matched rows, matched cols, pairs over the cap, status:
    0 solved, 1 no full matching, 2 too large for the dense solve), eligible (N, M)."""
    eligible, count = eligible_pairs(cost, row_limit, col_limit)
    over = max(count - max_pairs, 0)
    if over:
        pi, pj = np.nonzero(eligible)
        costs = np.empty(count)
        for k in range(count):
            costs[k] = cost[pi[k], pj[k]]
        cut = np.argsort(costs, kind="mergesort")[max_pairs:]
        for k in cut:
            eligible[pi[k], pj[k]] = False
    row_any, col_any = np.zeros(cost.shape[0], np.bool_), np.zeros(cost.shape[1], np.bool_)
    for i in range(cost.shape[0]):
        for j in range(cost.shape[1]):
            if eligible[i, j]:
                row_any[i] = col_any[j] = True
    rows, cols = np.flatnonzero(row_any), np.flatnonzero(col_any)
    none = np.zeros(0, np.int64)
    if len(rows) == 0:
        return none, none, over, 0, eligible
    if len(rows) + len(cols) > dense_max:
        return rows, cols, over, 2, eligible
    partner = np.full(len(rows), -1)                  # per eligible row: its matched column (-1: its dummy)
    comp = _components(eligible, rows, cols) if components else np.zeros(len(rows) + len(cols), np.int64)
    size = np.bincount(comp)
    for c in range(len(size)):
        if size[c] == 2:                              # one pair: the solve's own decision, written out
            a, b = np.flatnonzero(comp == c)
            if _pair_matched(cost[rows[a], cols[b - len(rows)]], row_limit[rows[a]] / 2,
                             col_limit[cols[b - len(rows)]] / 2):
                partner[a] = cols[b - len(rows)]
            continue
        sub_r, sub_c = rows[comp[:len(rows)] == c], cols[comp[len(rows):] == c]
        col_of, feasible = square_lap_kernel(dense_square(cost, eligible, sub_r, sub_c, row_limit, col_limit))
        if not feasible:
            return none, none, over, 1, eligible
        at = np.flatnonzero(comp[:len(rows)] == c)
        for a in range(len(sub_r)):
            if col_of[a] < len(sub_c):
                partner[at[a]] = sub_c[col_of[a]]
    matched = np.flatnonzero(partner >= 0)
    return rows[matched], partner[matched], over, 0, eligible


@njit(cache=True)
def _pair_matched(c: float, row_dummy: float, col_dummy: float) -> bool:
    """What `square_lap_kernel` does with [[c, row_dummy], [col_dummy, 0]]: row 0 takes column 0 at once if c is
    at most its dummy's cost (on a tie the unmatched column wins), else it goes to its dummy and row 1's
    search takes column 0 from it only if the reduced cost c - row_dummy is strictly below col_dummy."""
    return c <= row_dummy or c - row_dummy < col_dummy


@njit(cache=True)
def _components(eligible, rows, cols):
    """Connected components of the bipartite graph of eligible pairs among `rows` and `cols`: a label
    0..K-1 per row, then per column (R + C,), numbered by their first row. The LAP of `dense_square` splits
    into them: a row or column outside a component is matched to its own dummy at no cost to the others."""
    nr, nc = len(rows), len(cols)
    root = np.arange(nr + nc)
    for a in range(nr):
        for b in range(nc):
            if eligible[rows[a], cols[b]]:
                x, y = _find(root, a), _find(root, nr + b)
                if x != y:
                    root[max(x, y)] = min(x, y)
    label = np.full(nr + nc, -1)
    count = 0
    for k in range(nr + nc):
        r = _find(root, k)
        if label[r] < 0:
            label[r] = count
            count += 1
        label[k] = label[r]
    return label


@njit(cache=True)
def _find(root, k: int) -> int:
    while root[k] != k:
        root[k] = root[root[k]]
        k = root[k]
    return k


# ---------------------------------------------------------------- the cameras' image matchings, one call

@njit(cache=True)
def image_match_kernel(a, valid, label_a, row_limit, b, label_b, col_limit, start, max_pairs, dense_max):
    """`assignment.match_image_boxes` of C cameras in one call: projected boxes a (C, N, 4), valid (C, N), with
    labels and limits (N,) shared by the cameras, against their detections concatenated, b (M, 4), label_b and
    col_limit (M,), camera c's at start[c]:start[c + 1]. Each camera is solved as `assign` solves it (the
    eligible pairs of `image_cost_kernel`'s cost, the matrix of `dense_square`, the same solver); a camera with
    more than `max_pairs` eligible pairs, more than `dense_max` eligible rows + columns or no full matching is
    left to `assign` (`left`, (C,)). Returns matched rows, columns into b and cameras (K,), by camera, then row,
    and `left`."""
    C, N, M = a.shape[0], a.shape[1], b.shape[0]
    rows_out, cols_out = np.empty(M, dtype=np.int64), np.empty(M, dtype=np.int64)
    cam_out = np.empty(M, dtype=np.int64)
    left = np.zeros(C, dtype=np.bool_)
    k = 0
    for c in range(C):
        s, e = start[c], start[c + 1]
        if e == s or N == 0:
            continue
        pi, pj, pcost = _eligible_image_pairs(a[c], valid[c], label_a, row_limit, b[s:e], label_b[s:e],
                                              col_limit[s:e])
        rows, row_at = _ranks(pi, N)
        cols, col_at = _ranks(pj, e - s)
        if len(rows) == 0:
            continue
        if len(pi) > max_pairs or len(rows) + len(cols) > dense_max:
            left[c] = True
            continue
        big = _dense_from_pairs(row_at[pi], col_at[pj], pcost, row_limit[rows], col_limit[s:e][cols])
        col_of, feasible = square_lap_kernel(big)
        if not feasible:
            left[c] = True
            continue
        for r in range(len(rows)):
            if col_of[r] < len(cols):
                rows_out[k], cols_out[k], cam_out[k] = rows[r], s + cols[col_of[r]], c
                k += 1
    return rows_out[:k].copy(), cols_out[:k].copy(), cam_out[:k].copy(), left


@njit(cache=True)
def _eligible_image_pairs(a, valid_a, label_a, row_limit, b, label_b, col_limit):
    """The pairs (i, j) of `eligible_pairs` on `image_cost_kernel`'s cost, in row-major order, with their cost,
    computed for the same-class pairs only (an invalid row costs 1, IoU 0: eligible only at limits of 1)."""
    n, m = a.shape[0], b.shape[0]
    pi, pj, pcost = np.empty(n * m, dtype=np.int64), np.empty(n * m, dtype=np.int64), np.empty(n * m)
    k = 0
    for i in range(n):
        if not valid_a[i] and not row_limit[i] >= 1.0:
            continue
        area_a = (a[i, 2] - a[i, 0]) * (a[i, 3] - a[i, 1])
        for j in range(m):
            if label_a[i] != label_b[j]:
                continue
            cost = 1.0 - (_box_iou(a, i, area_a, b, j) if valid_a[i] else 0.0)
            if cost != cost or cost == np.inf or cost == -np.inf:
                continue
            if cost <= _nan_min(row_limit[i], col_limit[j]):
                pi[k], pj[k], pcost[k] = i, j, cost
                k += 1
    return pi[:k], pj[:k], pcost[:k]


@njit(cache=True)
def _ranks(idx, n):
    """The distinct values of idx (< n) ascending, and each value's rank among them (n,)."""
    seen = np.zeros(n, dtype=np.bool_)
    for v in idx:
        seen[v] = True
    values = np.flatnonzero(seen)
    at = np.full(n, -1, dtype=np.int64)
    for r in range(len(values)):
        at[values[r]] = r
    return values, at


@njit(cache=True)
def _dense_from_pairs(r, c, cost, row_limit, col_limit):
    """`dense_square`'s (R+C)-square matrix from the eligible pairs (r, c ranks, cost) and the R rows' and C
    columns' limits."""
    nr, nc = len(row_limit), len(col_limit)
    big = np.zeros((nr + nc, nr + nc))
    big[:nr, :] = np.inf
    big[nr:, :nc] = np.inf
    for k in range(len(r)):
        big[r[k], c[k]] = cost[k]
    for a in range(nr):
        big[a, nc + a] = row_limit[a] / 2
    for a in range(nc):
        big[nr + a, a] = col_limit[a] / 2
    return big


# ---------------------------------------------------------------- box projection, compiled

@njit(cache=True)
def project_kernel(b, cos, sin, K, T, size, edges):
    """`projection.project_boxes_multi` without the integer truncation: boxes b (G, N, 7), G = 1 (seen by every
    camera) or C, the cosines and sines of their yaws (G, N), K (C, 3, 3), world -> camera T (C, 4, 4), image
    sizes (C, 2) and the box edges. Per camera, box pairs that certainly miss the image (`_may_meet`) are skipped;
    the others have their corners (as geometry.corners) moved into the camera frame and, when all are in front,
    projected; boxes inside the image keep their corners' bounds, those crossing its border are clipped
    (`_border_bounds`). Products are written out: equal to the numpy expressions to rounding. The per-pair path
    passes only scalars and tuples to helpers (an array argument costs a reference count update).
    Returns boxes (C, N, 4) (-1 where invalid) and valid (C, N)."""
    C, N = K.shape[0], b.shape[1]
    out = np.full((C, N, 4), -1.0)
    valid = np.zeros((C, N), dtype=np.bool_)
    values, keep, t, d = _clip_scratch(8, len(edges))
    planes, normals, offsets = np.zeros((3, 3)), np.empty((3, 3)), np.empty(3)
    uv = np.empty((2, 8))
    for c in range(C):
        _cull_planes(K[c], T[c], size[c, 0], planes, normals, offsets)
        cull = _plane_rows(normals, offsets)
        g = c if b.shape[0] > 1 else 0
        w, h = size[c, 0], size[c, 1]
        for n in range(N):
            box = (b[g, n, 0], b[g, n, 1], b[g, n, 2], b[g, n, 3], b[g, n, 4], b[g, n, 5])
            co, si = cos[g, n], sin[g, n]
            if not _may_meet(cull, box, co, si):
                continue
            front = True
            u0, v0, u1, v1 = np.inf, np.inf, -np.inf, -np.inf
            for p in range(8):
                wx, wy, wz = _world_corner(box, co, si, p)
                x = T[c, 0, 0] * wx + T[c, 0, 1] * wy + T[c, 0, 2] * wz + T[c, 0, 3]
                y = T[c, 1, 0] * wx + T[c, 1, 1] * wy + T[c, 1, 2] * wz + T[c, 1, 3]
                z = T[c, 2, 0] * wx + T[c, 2, 1] * wy + T[c, 2, 2] * wz + T[c, 2, 3]
                front &= z > 0
                depth = K[c, 2, 0] * x + K[c, 2, 1] * y + K[c, 2, 2] * z
                uv[0, p] = (K[c, 0, 0] * x + K[c, 0, 1] * y + K[c, 0, 2] * z) / depth
                uv[1, p] = (K[c, 1, 0] * x + K[c, 1, 1] * y + K[c, 1, 2] * z) / depth
                u0, u1 = _nan_min(u0, uv[0, p]), _nan_max(u1, uv[0, p])
                v0, v1 = _nan_min(v0, uv[1, p]), _nan_max(v1, uv[1, p])
            if not front:
                continue
            meets, inside = _meets_inside(u0, v0, u1, v1, w, h)
            if meets and not inside:
                meets, u0, v0, u1, v1 = _border_bounds(uv, size[c], edges, values, keep, t, d)
            if meets:
                out[c, n, 0], out[c, n, 1], out[c, n, 2], out[c, n, 3] = u0, v0, u1, v1
                valid[c, n] = True
    return out, valid


@njit(cache=True)
def _plane_rows(normals, offsets):
    """The cull's planes as a tuple of rows (nx, ny, nz, offset)."""
    return ((normals[0, 0], normals[0, 1], normals[0, 2], offsets[0]),
            (normals[1, 0], normals[1, 1], normals[1, 2], offsets[1]),
            (normals[2, 0], normals[2, 1], normals[2, 2], offsets[2]))


@njit(cache=True)
def _world_corner(box, co, si, p):
    """Corner p of box (7,) (yaw cosine co, sine si) in world coordinates, as geometry.corners computes it."""
    lx = _CORNER_SIGNS[p, 0] * (box[4] * 0.5)
    ly = _CORNER_SIGNS[p, 1] * (box[3] * 0.5)
    return (co * lx - si * ly + box[0], si * lx + co * ly + box[1], _CORNER_SIGNS[p, 2] * (box[5] * 0.5) + box[2])


@njit(cache=True)
def _cull_planes(K, T, width, planes, normals, offsets) -> None:
    """The cull's planes in world coordinates, normals (3, 3) and offsets (3,): depth, and the image's sides
    u >= 0, u <= W where K's last row is [0, 0, 1] (elsewhere planes that never cull)."""
    planes[:] = 0.0
    planes[0, 2] = 1.0
    standard = K[2, 0] == 0.0 and K[2, 1] == 0.0 and K[2, 2] == 1.0
    if standard:
        for j in range(3):
            planes[1, j] = K[0, j]
            planes[2, j] = width * K[2, j] - K[0, j]
    for k in range(3):
        offsets[k] = planes[k, 0] * T[0, 3] + planes[k, 1] * T[1, 3] + planes[k, 2] * T[2, 3]
        for j in range(3):
            normals[k, j] = planes[k, 0] * T[0, j] + planes[k, 1] * T[1, j] + planes[k, 2] * T[2, j]
    if not standard:
        offsets[1] = offsets[2] = 1.0


@njit(cache=True)
def _may_meet(cull, box, co, si) -> bool:
    """False only where box (x, y, z, w, l, h) certainly misses the image: a corner certainly behind the camera,
    or every corner certainly past one side (`cull`: the rows of `_plane_rows`). A box's extent along normal k is
    half |n . l-axis| l + |n . w-axis| w + |n_z| h; the test is centre -/+ extent against a margin of
    1e-9 (|centre| + extent) + 1e-9, so that the exact test decides every borderline box."""
    for k in range(3):
        nx, ny, nz, offset = cull[k]
        extent = 0.5 * (abs(nx * co + ny * si) * box[4] + abs(ny * co - nx * si) * box[3] + abs(nz) * box[5])
        ctr = nx * box[0] + ny * box[1] + nz * box[2] + offset
        margin = 1e-9 * (abs(ctr) + extent) + 1e-9
        if (ctr - extent < -margin) if k == 0 else (ctr + extent < -margin):
            return False
    return True


@njit(cache=True)
def image_ekf_kernel(X, P, H, y, R, count, gate, free):
    """`camera_update.image_update_rows`' gated EKF step, one row at a time: states X (n, d), covariances P
    (n, d, d), bound Jacobians H (n, 4, d) and residuals y (n, 4) (0 where a bound is not measured), variances
    R (n, 4) (1 there), the measured bounds' count (n,), the gate's quantile per count (5,) and the columns that
    take gain (n, d). S = H P H' + R; rows with count > 0 and y' S^-1 y <= gate[count] take K = P H' S^-1 (0 on
    the other columns), X + K y and the symmetrised Joseph form (I - K H) P (I - K H)' + K R K'; the others
    keep X and P. Returns (X_post, P_post, ok (n,))."""
    n, d = X.shape
    X_post, P_post = X.copy(), P.copy()
    ok = np.zeros(n, dtype=np.bool_)
    PHt, S, Z, K = np.empty((d, 4)), np.empty((4, 4)), np.empty((4, d + 1)), np.empty((d, 4))
    IKH, A, M = np.empty((d, d)), np.empty((d, d)), np.empty((d, d))
    for r in range(n):
        if count[r] == 0:
            continue
        _matmul_t(P[r], H[r], PHt)                                   # P H'
        for a in range(4):
            for b in range(4):
                acc = 0.0
                for j in range(d):
                    acc += H[r, a, j] * PHt[j, b]
                S[a, b] = acc
            S[a, a] += R[r, a]
            Z[a, 0] = y[r, a]
            for i in range(d):
                Z[a, 1 + i] = PHt[i, a]
        _solve_in_place(S, Z)                                        # S^-1 [y, H P]
        dist2 = 0.0
        for a in range(4):
            dist2 += y[r, a] * Z[a, 0]
        if not dist2 <= gate[count[r]]:
            continue
        ok[r] = True
        for i in range(d):
            acc = 0.0
            for b in range(4):
                K[i, b] = Z[b, 1 + i] if free[r, i] else 0.0
                acc += K[i, b] * y[r, b]
            X_post[r, i] = X[r, i] + acc
        for i in range(d):
            for j in range(d):
                acc = 0.0
                for b in range(4):
                    acc += K[i, b] * H[r, b, j]
                IKH[i, j] = (1.0 if i == j else 0.0) - acc
        _joseph_products(IKH, P[r], free[r], A, M)
        for i in range(d):
            for j in range(d):
                acc = 0.0
                for b in range(4):
                    acc += K[i, b] * R[r, b] * K[j, b]
                M[i, j] += acc
        for i in range(d):
            for j in range(d):
                P_post[r, i, j] = 0.5 * (M[i, j] + M[j, i])
    return X_post, P_post, ok


@njit(cache=True)
def _joseph_products(IKH, P, free, A, M) -> None:
    """M = IKH P IKH', as A = IKH P and M' = IKH A', where IKH's rows off the `free` columns are unit rows."""
    _unit_rows_product(IKH, P, free, A)
    _unit_rows_product(IKH, A.T, free, M.T)


@njit(cache=True)
def _unit_rows_product(U, B, free, out) -> None:
    """out = U B for U whose rows off `free` are unit rows: those rows of out are B's (the same sums, without
    their zero terms)."""
    d = B.shape[0]
    for i in range(d):
        for j in range(B.shape[1]):
            if not free[i]:
                out[i, j] = B[i, j]
                continue
            acc = 0.0
            for k in range(d):
                acc += U[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def _matmul_t(a, b, out) -> None:
    """out = a b'."""
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            acc = 0.0
            for k in range(a.shape[1]):
                acc += a[i, k] * b[j, k]
            out[i, j] = acc


@njit(cache=True, inline="always")
def _solve_in_place(S, Z) -> None:
    """Z = S^-1 Z by Gaussian elimination with partial pivoting (S is overwritten)."""
    n, m = S.shape[0], Z.shape[1]
    for c in range(n):
        p = c
        for i in range(c + 1, n):
            if abs(S[i, c]) > abs(S[p, c]):
                p = i
        if p != c:
            for k in range(n):
                S[c, k], S[p, k] = S[p, k], S[c, k]
            for k in range(m):
                Z[c, k], Z[p, k] = Z[p, k], Z[c, k]
        for i in range(c + 1, n):
            f = S[i, c] / S[c, c]
            for k in range(c, n):
                S[i, k] -= f * S[c, k]
            for k in range(m):
                Z[i, k] -= f * Z[c, k]
    for c in range(n - 1, -1, -1):
        for k in range(m):
            acc = Z[c, k]
            for j in range(c + 1, n):
                acc -= S[c, j] * Z[j, k]
            Z[c, k] = acc / S[c, c]


@njit(cache=True)
def offset_votes_kernel(proj, valid, labels, boxes, label, keep, search_px):
    """`camera_health.offset_votes`: centre differences (K, 2) of the same-class pairs of similar height within
    `search_px` of valid projections proj (C, N, 4) (track labels (N,)) and kept detections boxes (C, D, 4)
    (label, keep (C, D)), ordered by camera, projection, detection; and the camera of each (K,)."""
    C, N, D = proj.shape[0], proj.shape[1], boxes.shape[1]
    out = np.empty((max(C * N, 16), 2))         # grown when full: a few votes per projection, not one per pair
    cam = np.empty(len(out), dtype=np.int64)
    k = 0
    for c in range(C):
        for n in range(N):
            if not valid[c, n]:
                continue
            px, py = (proj[c, n, 0] + proj[c, n, 2]) / 2, (proj[c, n, 1] + proj[c, n, 3]) / 2
            hp = _nan_max(proj[c, n, 3] - proj[c, n, 1], 1e-6)
            for d in range(D):
                if not keep[c, d] or label[c, d] != labels[n]:
                    continue
                ratio = (boxes[c, d, 3] - boxes[c, d, 1]) / hp
                dx = (boxes[c, d, 0] + boxes[c, d, 2]) / 2 - px
                dy = (boxes[c, d, 1] + boxes[c, d, 3]) / 2 - py
                if ratio > 0.6 and ratio < 1.6 and abs(dx) < search_px and abs(dy) < search_px:
                    if k == len(out):
                        out, cam = _grown(out), _grown(cam)
                    out[k, 0], out[k, 1], cam[k] = dx, dy, c
                    k += 1
    return out[:k].copy(), cam[:k].copy()


@njit(cache=True)
def _grown(a):
    """`a` copied into an array twice as long (along axis 0)."""
    out = np.empty((2 * a.shape[0],) + a.shape[1:], dtype=a.dtype)
    out[:a.shape[0]] = a
    return out


@njit(cache=True)
def coarse_offsets_kernel(d, cam, C, n, bin_px):
    """`camera_health.coarse_offsets` of votes d (K, 2) of cameras cam (K,): per camera, bins of `bin_px`
    (2 n per axis, the outer ones open-ended), the first best cyclic 3 x 3 block, the mean of its votes (summed
    in vote order) where the camera has 3 votes and 3 in the block, else 0. Returns (C, 2)."""
    side = 2 * n + 2
    K = len(cam)
    idx = np.empty((K, 2), dtype=np.int64)
    grid = np.zeros((C, side, side), dtype=np.int64)
    votes = np.zeros(C, dtype=np.int64)
    for k in range(K):
        for a in range(2):
            idx[k, a] = min(max(int(np.floor(d[k, a] / bin_px)) + n, 0), 2 * n - 1) + 1
        grid[cam[k], idx[k, 0], idx[k, 1]] += 1
        votes[cam[k]] += 1
    best = np.zeros((C, 2), dtype=np.int64)
    for c in range(C):
        top = -1
        for i in range(side):
            for j in range(side):
                total = 0
                for di in range(-1, 2):
                    for dj in range(-1, 2):
                        total += grid[c, (i + di) % side, (j + dj) % side]
                if total > top:
                    top, best[c, 0], best[c, 1] = total, i, j
    count = np.zeros(C, dtype=np.int64)
    total = np.zeros((C, 2))
    for k in range(K):
        c = cam[k]
        if abs(idx[k, 0] - best[c, 0]) <= 1 and abs(idx[k, 1] - best[c, 1]) <= 1:
            count[c] += 1
            total[c, 0] += d[k, 0]
            total[c, 1] += d[k, 1]
    out = np.zeros((C, 2))
    for c in range(C):
        if votes[c] >= 3 and count[c] >= 3:
            out[c, 0], out[c, 1] = total[c, 0] / count[c], total[c, 1] / count[c]
    return out


@njit(cache=True)
def fit_rotations_kernel(u, v, scale, start, R0, iterations):
    """`camera_health.fit_rotations`: per pair set c (rows start[c]:start[c + 1] of the rays u, v (P, 3) and
    their scales (P,)), `iterations` IRLS steps from R0[c] (C, 3, 3), each the weighted Wahba problem (Cauchy
    weights 1 / (scale^2 (1 + r^2)) of the normalised residual r = |R u - v| / scale) solved by an SVD. A set
    whose weighted sum is not finite gets NaN. Returns (C, 3, 3)."""
    C = len(start) - 1
    out = R0.copy()
    A = np.empty((3, 3))
    for c in range(C):
        R = R0[c].copy()
        for _ in range(iterations):
            a00 = a01 = a02 = a10 = a11 = a12 = a20 = a21 = a22 = 0.0
            for i in range(start[c], start[c + 1]):
                u0, u1, u2, v0, v1, v2 = u[i, 0], u[i, 1], u[i, 2], v[i, 0], v[i, 1], v[i, 2]
                d0 = R[0, 0] * u0 + R[0, 1] * u1 + R[0, 2] * u2 - v0
                d1 = R[1, 0] * u0 + R[1, 1] * u1 + R[1, 2] * u2 - v1
                d2 = R[2, 0] * u0 + R[2, 1] * u1 + R[2, 2] * u2 - v2
                r = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) / scale[i]
                w = 1.0 / (scale[i] * scale[i] * (1.0 + r * r))
                w0, w1, w2 = v0 * w, v1 * w, v2 * w
                a00 += w0 * u0
                a01 += w0 * u1
                a02 += w0 * u2
                a10 += w1 * u0
                a11 += w1 * u1
                a12 += w1 * u2
                a20 += w2 * u0
                a21 += w2 * u1
                a22 += w2 * u2
            A[0, 0], A[0, 1], A[0, 2] = a00, a01, a02
            A[1, 0], A[1, 1], A[1, 2] = a10, a11, a12
            A[2, 0], A[2, 1], A[2, 2] = a20, a21, a22
            if not np.isfinite(A).all():
                R[:] = np.nan
                break
            U, _, Vt = np.linalg.svd(A)
            U = np.ascontiguousarray(U)
            U[:, 2] *= np.linalg.det(U) * np.linalg.det(np.ascontiguousarray(Vt))
            for a in range(3):
                for b in range(3):
                    R[a, b] = U[a, 0] * Vt[0, b] + U[a, 1] * Vt[1, b] + U[a, 2] * Vt[2, b]
        out[c] = R
    return out


@njit(cache=True)
def matched_rays_kernel(b, cos, sin, det, cam, K, T, Kinv, noise_px, noise_rel):
    """`camera_health._matched_pairs`' rays of M (box, detection) pairs: boxes b (M, 7) with their yaws' cosines
    and sines (M,), detections det (M, 4), camera cam (M,) of K, world -> camera T and K's inverse Kinv (C, ...).
    u: the unit ray through the centre of the box's unclipped projection (its corners as geometry.corners, depth
    floored at 1e-6); v: through the detection's centre; noise (noise_px + noise_rel sqrt(area)) / fx; ok where
    every corner is 0.1 m in front. Products written out: numpy's to rounding. Returns u, v (M, 3), noise, ok."""
    M = b.shape[0]
    u, v, noise = np.empty((M, 3)), np.empty((M, 3)), np.empty(M)
    ok = np.ones(M, dtype=np.bool_)
    low, high = np.empty(2), np.empty(2)
    for m in range(M):
        c = cam[m]
        low[:], high[:] = np.inf, -np.inf
        for p in range(8):
            wx, wy, wz = _world_corner(b[m], cos[m], sin[m], p)
            x = T[c, 0, 0] * wx + T[c, 0, 1] * wy + T[c, 0, 2] * wz + T[c, 0, 3]
            y = T[c, 1, 0] * wx + T[c, 1, 1] * wy + T[c, 1, 2] * wz + T[c, 1, 3]
            z = T[c, 2, 0] * wx + T[c, 2, 1] * wy + T[c, 2, 2] * wz + T[c, 2, 3]
            ok[m] &= z > 0.1
            depth = _nan_max(K[c, 2, 0] * x + K[c, 2, 1] * y + K[c, 2, 2] * z, 1e-6)
            for i in range(2):
                q = (K[c, i, 0] * x + K[c, i, 1] * y + K[c, i, 2] * z) / depth
                low[i], high[i] = _nan_min(low[i], q), _nan_max(high[i], q)
        _unit_ray(Kinv[c], (low[0] + high[0]) / 2, (low[1] + high[1]) / 2, u[m])
        _unit_ray(Kinv[c], (det[m, 0] + det[m, 2]) / 2, (det[m, 1] + det[m, 3]) / 2, v[m])
        noise[m] = (noise_px + noise_rel * np.sqrt((det[m, 2] - det[m, 0]) * (det[m, 3] - det[m, 1]))) / K[c, 0, 0]
    return u, v, noise, ok


@njit(cache=True)
def _unit_ray(Kinv, px, py, out) -> None:
    """out = Kinv [px, py, 1], normalised."""
    for i in range(3):
        out[i] = Kinv[i, 0] * px + Kinv[i, 1] * py + Kinv[i, 2]
    norm = np.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    for i in range(3):
        out[i] /= norm


# ---------------------------------------------------------------- ego pose interpolation (frontend.PoseBuffer)

@njit(cache=True)
def pose_at_kernel(t, trans, rot, s, max_extrapolation, out, ok, counts) -> None:
    """PoseBuffer.at_many over samples at stamps t (m,) ascending, m >= 1, with translations trans (m, 3) and
    rotation matrices rot (m, 3, 3): out[k] (4, 4) = the pose at s[k] (NaN where s[k] is more than
    `max_extrapolation` outside the samples, ok[k] False), counts += (interpolated, extrapolated, no pose).
    Each query uses its segment (the end segments extrapolate; one sample is held): translation linear, rotation
    the slerp of the two samples' quaternions, with msg_adapters.transforms' formulas (matrix_to_quat, slerp,
    quat_to_matrix) in their order; their sin / cos / arctan2 round as libm does, not numpy's SIMD loops."""
    m = t.shape[0]
    q0, q1, qs = np.empty(4), np.empty(4), np.empty(4)
    for k in range(s.shape[0]):
        outside = max(t[0] - s[k], s[k] - t[m - 1])
        ok[k] = outside <= max_extrapolation
        if not ok[k]:
            out[k] = np.nan
            counts[2] += 1
            continue
        counts[0 if outside <= 0 else 1] += 1
        if m == 1:
            _rotation_quat(rot[0], qs)
            for a in range(3):
                out[k, a, 3] = trans[0, a]
        else:
            i = min(max(np.searchsorted(t, s[k], side="right") - 1, 0), m - 2)
            u = (s[k] - t[i]) / (t[i + 1] - t[i])
            for a in range(3):
                out[k, a, 3] = trans[i, a] + u * (trans[i + 1, a] - trans[i, a])
            _rotation_quat(rot[i], q0)
            _rotation_quat(rot[i + 1], q1)
            _slerp(q0, q1, u, qs)
        _quat_rotation(qs, out[k])
        out[k, 3, 0], out[k, 3, 1], out[k, 3, 2], out[k, 3, 3] = 0.0, 0.0, 0.0, 1.0


@njit(cache=True)
def _rotation_quat(r, q) -> None:
    """transforms.matrix_to_quat of one matrix into q (x, y, z, w), w >= 0 (Shepperd's method)."""
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    pick, best = 0, r[0, 0]
    for j, value in ((1, r[1, 1]), (2, r[2, 2]), (3, trace)):
        if value > best:
            pick, best = j, value
    if pick == 0:
        q[0], q[1], q[2], q[3] = 1 + r[0, 0] - r[1, 1] - r[2, 2], r[0, 1] + r[1, 0], r[0, 2] + r[2, 0], r[2, 1] - r[1, 2]
    elif pick == 1:
        q[0], q[1], q[2], q[3] = r[0, 1] + r[1, 0], 1 - r[0, 0] + r[1, 1] - r[2, 2], r[1, 2] + r[2, 1], r[0, 2] - r[2, 0]
    elif pick == 2:
        q[0], q[1], q[2], q[3] = r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], 1 - r[0, 0] - r[1, 1] + r[2, 2], r[1, 0] - r[0, 1]
    else:
        q[0], q[1], q[2], q[3] = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1], 1 + trace
    _normalise(q, -1.0 if q[3] < 0 else 1.0)


@njit(cache=True)
def _normalise(q, sign: float) -> None:
    """q <- sign q / |q| (the norm as numpy's: the squares summed in order)."""
    norm = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for a in range(4):
        q[a] = sign * (q[a] / norm)


@njit(cache=True)
def _quat_product(ax, ay, az, aw, bx, by, bz, bw, out) -> None:
    """transforms.quat_multiply: out = a * b (x, y, z, w)."""
    out[0] = aw * bx + ax * bw + ay * bz - az * by
    out[1] = aw * by - ax * bz + ay * bw + az * bx
    out[2] = aw * bz + ax * by - ay * bx + az * bw
    out[3] = aw * bw - ax * bx - ay * by - az * bz


@njit(cache=True)
def _slerp(q0, q1, u: float, out) -> None:
    """transforms.slerp of one pair: out a fraction u of the way from q0 to q1 along the shorter arc."""
    d = np.empty(4)
    _quat_product(-q0[0], -q0[1], -q0[2], q0[3], q1[0], q1[1], q1[2], q1[3], d)
    _normalise(d, -1.0 if d[3] < 0 else 1.0)
    half_sin = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    half = np.arctan2(half_sin, d[3])
    scale = u if half_sin < 1e-12 else np.sin(u * half) / half_sin
    _quat_product(q0[0], q0[1], q0[2], q0[3], d[0] * scale, d[1] * scale, d[2] * scale, np.cos(u * half), out)
    _normalise(out, 1.0)


@njit(cache=True)
def _quat_rotation(q, out) -> None:
    """transforms.quat_to_matrix of one unit quaternion into out[:3, :3]."""
    x, y, z, w = q[0], q[1], q[2], q[3]
    out[0, 0], out[0, 1], out[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    out[1, 0], out[1, 1], out[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    out[2, 0], out[2, 1], out[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)


# ---------------------------------------------------------------- input validation, the common case (preprocess)

@njit(cache=True)
def rows_valid_kernel(boxes, velocity, score, label, n_classes, image) -> bool:
    """Whether every row passes preprocess.invalid_rows_3d's checks (image False: boxes (n, 7), velocity (n, 2))
    or invalid_rows_2d's (image True: boxes (n, 4) [x1, y1, x2, y2], velocity (n, 0)): finite values, positive
    sizes or a non-empty box, a class in [0, n_classes), a score in [0, 1]."""
    for r in range(boxes.shape[0]):
        if not (0 <= label[r] < n_classes and 0.0 <= score[r] <= 1.0):
            return False
        for j in range(boxes.shape[1]):
            if not np.isfinite(boxes[r, j]):
                return False
        for j in range(velocity.shape[1]):
            if not np.isfinite(velocity[r, j]):
                return False
        if image:
            if not (boxes[r, 2] > boxes[r, 0] and boxes[r, 3] > boxes[r, 1]):
                return False
        elif not (boxes[r, 3] > 0 and boxes[r, 4] > 0 and boxes[r, 5] > 0):
            return False
    return True


# ---------------------------------------------------------------- camera coverage of boxes (coverage.covered)

@njit(cache=True)
def covered_kernel(b, cos, sin, K, T, size, edges):
    """`coverage.covered`: whether box n of b (N, 7) (yaw cosines and sines (N,)) projects validly into at least
    one camera (K (C, 3, 3), world -> camera T (C, 4, 4), image sizes (C, 2)): `project_kernel`'s validity (not
    culled, every corner in front, the hull of the corners' images meets the image), camera by camera, for the
    boxes no earlier camera holds. A corner inside the image settles the last (the clip keeps it); only
    otherwise does the clip (`_clip_row`) decide. Returns (N,) bool."""
    C, N = K.shape[0], b.shape[0]
    out = np.zeros(N, dtype=np.bool_)
    planes, normals, offsets = np.zeros((3, 3)), np.empty((3, 3)), np.empty(3)
    scratch = _clip_scratch(8, len(edges))
    pc, uv, box = np.empty((3, 8)), np.empty((2, 8)), np.empty(4)
    for c in range(C):
        _cull_planes(K[c], T[c], size[c, 0], planes, normals, offsets)
        cull = _plane_rows(normals, offsets)
        for n in range(N):
            if out[n]:
                continue
            box6 = (b[n, 0], b[n, 1], b[n, 2], b[n, 3], b[n, 4], b[n, 5])
            if not _may_meet(cull, box6, cos[n], sin[n]):
                continue
            front = True
            for p in range(8):
                wx, wy, wz = _world_corner(box6, cos[n], sin[n], p)
                for i in range(3):
                    pc[i, p] = T[c, i, 0] * wx + T[c, i, 1] * wy + T[c, i, 2] * wz + T[c, i, 3]
                front &= pc[2, p] > 0
            if not front:
                continue
            inside = False
            for p in range(8):
                depth = K[c, 2, 0] * pc[0, p] + K[c, 2, 1] * pc[1, p] + K[c, 2, 2] * pc[2, p]
                for i in range(2):
                    uv[i, p] = (K[c, i, 0] * pc[0, p] + K[c, i, 1] * pc[1, p] + K[c, i, 2] * pc[2, p]) / depth
                inside |= (uv[0, p] >= 0) & (uv[0, p] <= size[c, 0]) & (uv[1, p] >= 0) & (uv[1, p] <= size[c, 1])
            out[n] = inside or _clip_row(uv, size[c], edges, box, scratch)
    return out
