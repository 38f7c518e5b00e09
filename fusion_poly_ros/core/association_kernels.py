"""Compiled association kernels (numba, cached on disk): FACM's gated 3D cost, the scale-NMS and the exact
rotated BEV intersection of box footprints.

Each tick stage calls one kernel that loops over the boxes, in place of a few dozen numpy calls on arrays of
~40-300 rows. The A-gIoU terms are the IEEE operations of geometry.py's numpy expressions in their order (no
fast-math), so they equal `geometry.agiou_3d_pairs` / `agiou_bev_pairs` bit for bit; the centre distance
(numpy: einsum) and the exact intersection (shapely before) equal them to rounding. geometry.py's numpy
functions are these kernels' reference in the tests.
"""
from __future__ import annotations

import numpy as np
from numba import njit

# footprint corners in the box frame, counter-clockwise: (l/2, -w/2), (l/2, w/2), (-l/2, w/2), (-l/2, -w/2)
_FOOT_L = np.array([1.0, 1.0, -1.0, -1.0])
_FOOT_W = np.array([-1.0, 1.0, 1.0, -1.0])
_MAX_VERTICES = 64                                  # 4 corners, doubled by at most each of 4 cuts


@njit(cache=True)
def _aabbs(boxes):
    """(N, 4) [xmin, ymin, xmax, ymax] of the yawed footprints, as geometry.footprint_aabb."""
    out = np.empty((boxes.shape[0], 4))
    for k in range(boxes.shape[0]):
        c, s = np.abs(np.cos(boxes[k, 6])), np.abs(np.sin(boxes[k, 6]))
        ex = 0.5 * (c * boxes[k, 4] + s * boxes[k, 3])
        ey = 0.5 * (s * boxes[k, 4] + c * boxes[k, 3])
        out[k, 0], out[k, 1] = boxes[k, 0] - ex, boxes[k, 1] - ey
        out[k, 2], out[k, 3] = boxes[k, 0] + ex, boxes[k, 1] + ey
    return out


@njit(cache=True)
def _agiou(ra, rb, a, b, bev: bool) -> float:
    """A-gIoU of boxes a, b (7,) with footprint AABBs ra, rb (4,): BEV or 3D (geometry._agiou_bev / _agiou_3d)."""
    iw = max(min(ra[2], rb[2]) - max(ra[0], rb[0]), 0.0)
    ih = max(min(ra[3], rb[3]) - max(ra[1], rb[1]), 0.0)
    inter = iw * ih
    area_a = (ra[2] - ra[0]) * (ra[3] - ra[1])
    area_b = (rb[2] - rb[0]) * (rb[3] - rb[1])
    enc = (max(ra[2], rb[2]) - min(ra[0], rb[0])) * (max(ra[3], rb[3]) - min(ra[1], rb[1]))
    if bev:
        union = area_a + area_b - inter
        return inter / union - (enc - union) / enc
    top = min(a[2] + a[5] / 2, b[2] + b[5] / 2)
    bottom = max(a[2] - a[5] / 2, b[2] - b[5] / 2)
    span = max(a[2] + a[5] / 2, b[2] + b[5] / 2) - min(a[2] - a[5] / 2, b[2] - b[5] / 2)
    inter_v = inter * max(top - bottom, 0.0)
    union_v = area_a * a[5] + area_b * b[5] - inter_v
    enc_v = enc * span
    return inter_v / union_v - (enc_v - union_v) / enc_v


@njit(cache=True)
def _distance(a, b) -> float:
    dx, dy, dz = a[0] - b[0], a[1] - b[1], a[2] - b[2]
    return np.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True)
def gated_cost_kernel(dets, det_label, tracks, track_label, bev, gate):
    """(N, M) cost 1 - A-gIoU of detections (N, 7) against tracks (M, 7) for same-class pairs whose centres are
    closer than `gate`, +inf elsewhere; bev (classes,): the class's metric is A-gIoU in BEV, else in 3D."""
    n, m = dets.shape[0], tracks.shape[0]
    cost = np.full((n, m), np.inf)
    ra, rb = _aabbs(dets), _aabbs(tracks)
    for i in range(n):
        for j in range(m):
            if det_label[i] == track_label[j] and _distance(dets[i], tracks[j]) < gate:
                cost[i, j] = 1.0 - _agiou(ra[i], rb[j], dets[i], tracks[j], bev[det_label[i]])
    return cost


@njit(cache=True)
def nms_keep_kernel(boxes, label, gate, exact, thre):
    """Greedy scale-NMS of rows ranked by class, then falling score (boxes (n, 7), already scaled): a kept row
    drops each later row of its class whose centre is within `gate` and whose similarity to it is above
    thre[class] (exact[class]: exact rotated BEV IoU, else A-gIoU in BEV). Returns the kept rows, ascending."""
    n = len(label)
    alive = np.ones(n, dtype=np.bool_)
    aabb = _aabbs(boxes)
    for i in range(n):
        if not alive[i]:
            continue
        for j in range(i + 1, n):
            if label[j] != label[i]:
                break
            if not alive[j] or not _distance(boxes[i], boxes[j]) < gate:
                continue
            if exact[label[i]]:
                inter = _footprint_intersection(boxes[i], boxes[j])
                sim = inter / (boxes[i, 3] * boxes[i, 4] + boxes[j, 3] * boxes[j, 4] - inter)
            else:
                sim = _agiou(aabb[i], aabb[j], boxes[i], boxes[j], True)
            if sim > thre[label[i]]:
                alive[j] = False
    return np.flatnonzero(alive)


@njit(cache=True)
def bev_intersection_kernel(a, b):
    """(K,) exact intersection areas of the footprints of paired boxes a[k], b[k] (K, 7)."""
    out = np.empty(a.shape[0])
    for k in range(a.shape[0]):
        out[k] = _footprint_intersection(a[k], b[k])
    return out


@njit(cache=True)
def _footprint_intersection(a, b) -> float:
    """Area of the intersection of two yawed rectangles: b's footprint clipped by a's four edges
    (Sutherland-Hodgman), in a frame centred on a (for precision far from the origin)."""
    poly = np.empty((_MAX_VERTICES, 2))             # each cut at most doubles the vertices (rounding on
    nxt = np.empty((_MAX_VERTICES, 2))              # an edge may flip signs); a convex cut adds at most one
    ca, sa = np.cos(a[6]), np.sin(a[6])
    cb, sb = np.cos(b[6]), np.sin(b[6])
    ox, oy = b[0] - a[0], b[1] - a[1]
    for k in range(4):                              # b's corners, counter-clockwise
        lx, ly = _FOOT_L[k] * b[4] / 2, _FOOT_W[k] * b[3] / 2
        poly[k, 0], poly[k, 1] = cb * lx - sb * ly + ox, sb * lx + cb * ly + oy
    count = 4
    for e in range(4):                              # a's edge e: from corner e to corner e + 1
        px, py = _FOOT_L[e] * a[4] / 2, _FOOT_W[e] * a[3] / 2
        qx, qy = _FOOT_L[(e + 1) % 4] * a[4] / 2, _FOOT_W[(e + 1) % 4] * a[3] / 2
        x0, y0 = ca * px - sa * py, sa * px + ca * py
        dx, dy = ca * qx - sa * qy - x0, sa * qx + ca * qy - y0
        count = _clip(poly, count, x0, y0, dx, dy, nxt)
        if count == 0:
            return 0.0
        poly, nxt = nxt, poly
    area = 0.0
    for k in range(count):
        m = (k + 1) % count
        area += poly[k, 0] * poly[m, 1] - poly[m, 0] * poly[k, 1]
    return max(0.5 * area, 0.0)


@njit(cache=True)
def _clip(poly, count: int, x0: float, y0: float, dx: float, dy: float, out) -> int:
    """The convex polygon poly[:count] cut to the left of the line (x0, y0) + t (dx, dy), into `out`; returns
    its vertex count (points on the line count as inside)."""
    k_out = 0
    for k in range(count):
        m = (k + 1) % count
        sp = dx * (poly[k, 1] - y0) - dy * (poly[k, 0] - x0)
        sq = dx * (poly[m, 1] - y0) - dy * (poly[m, 0] - x0)
        if sp >= 0.0:
            out[k_out] = poly[k]
            k_out += 1
        if (sp >= 0.0) != (sq >= 0.0):
            t = sp / (sp - sq)
            out[k_out, 0] = poly[k, 0] + t * (poly[m, 0] - poly[k, 0])
            out[k_out, 1] = poly[k, 1] + t * (poly[m, 1] - poly[k, 1])
            k_out += 1
    return k_out
