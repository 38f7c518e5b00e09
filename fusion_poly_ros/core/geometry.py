"""Box geometry: corners, footprints, A-gIoU, rotated BEV IoU and 2D IoU, vectorised over N x M pairs.

Boxes are (N, 7) arrays [x, y, z, w, l, h, yaw]: l runs along the heading (box x axis), w along box y.
"""
from __future__ import annotations

import numpy as np

from .association_kernels import bev_intersection_kernel

# Box-frame corner signs (x along l, y along w, z along h); the bottom footprint is corners (2, 3, 7, 6).
_CORNER_SIGNS = np.array([
    [1, 1, 1], [1, -1, 1], [1, -1, -1], [1, 1, -1],
    [-1, 1, 1], [-1, -1, 1], [-1, -1, -1], [-1, 1, -1],
], dtype=np.float64)
_FOOTPRINT = np.array([2, 3, 7, 6])


def corners(boxes: np.ndarray) -> np.ndarray:
    """(N, 8, 3) corners in the boxes' frame of reference (see _CORNER_SIGNS for the order)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    half = np.stack([b[:, 4], b[:, 3], b[:, 5]], axis=1) * 0.5          # (l, w, h) / 2
    local = _CORNER_SIGNS[None] * half[:, None, :]                       # (N, 8, 3)
    c, s = np.cos(b[:, 6:7]), np.sin(b[:, 6:7])                          # rotation about +z, written out
    out = np.empty(local.shape)
    out[..., 0] = c * local[..., 0] - s * local[..., 1] + b[:, 0:1]
    out[..., 1] = s * local[..., 0] + c * local[..., 1] + b[:, 1:2]
    out[..., 2] = local[..., 2] + b[:, 2:3]
    return out


def footprint(boxes: np.ndarray) -> np.ndarray:
    """(N, 4, 2) bottom footprint polygon (front-right, front-left, rear-left, rear-right)."""
    return corners(boxes)[:, _FOOTPRINT, :2]


def footprint_aabb(boxes: np.ndarray) -> np.ndarray:
    """(N, 4) [xmin, ymin, xmax, ymax] of the yawed footprint."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    c, s = np.abs(np.cos(b[:, 6])), np.abs(np.sin(b[:, 6]))
    ex = 0.5 * (c * b[:, 4] + s * b[:, 3])
    ey = 0.5 * (s * b[:, 4] + c * b[:, 3])
    return np.stack([b[:, 0] - ex, b[:, 1] - ey, b[:, 0] + ex, b[:, 1] + ey], axis=1)


def _aabb_terms(ra: np.ndarray, rb: np.ndarray):
    """Intersection, each area and enclosing area of broadcastable AABB arrays (..., 4)."""
    iw = np.clip(np.minimum(ra[..., 2], rb[..., 2]) - np.maximum(ra[..., 0], rb[..., 0]), 0, None)
    ih = np.clip(np.minimum(ra[..., 3], rb[..., 3]) - np.maximum(ra[..., 1], rb[..., 1]), 0, None)
    area_a = (ra[..., 2] - ra[..., 0]) * (ra[..., 3] - ra[..., 1])
    area_b = (rb[..., 2] - rb[..., 0]) * (rb[..., 3] - rb[..., 1])
    cw = np.maximum(ra[..., 2], rb[..., 2]) - np.minimum(ra[..., 0], rb[..., 0])
    ch = np.maximum(ra[..., 3], rb[..., 3]) - np.minimum(ra[..., 1], rb[..., 1])
    return iw * ih, area_a, area_b, cw * ch


def _agiou_bev(ra: np.ndarray, rb: np.ndarray) -> np.ndarray:
    inter, area_a, area_b, enc = _aabb_terms(ra, rb)
    union = area_a + area_b - inter
    return inter / union - (enc - union) / enc


def _agiou_3d(ra: np.ndarray, rb: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """ra, rb: footprint AABBs; a, b: the boxes (..., 7), all broadcastable against each other."""
    inter, area_a, area_b, enc = _aabb_terms(ra, rb)
    top = np.minimum(a[..., 2] + a[..., 5] / 2, b[..., 2] + b[..., 5] / 2)
    bottom = np.maximum(a[..., 2] - a[..., 5] / 2, b[..., 2] - b[..., 5] / 2)
    span = (np.maximum(a[..., 2] + a[..., 5] / 2, b[..., 2] + b[..., 5] / 2)
            - np.minimum(a[..., 2] - a[..., 5] / 2, b[..., 2] - b[..., 5] / 2))
    inter_v = inter * np.clip(top - bottom, 0, None)
    union_v = area_a * a[..., 5] + area_b * b[..., 5] - inter_v
    enc_v = enc * span
    return inter_v / union_v - (enc_v - union_v) / enc_v


def agiou_bev(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) A-gIoU in BEV on the footprints' axis-aligned rectangles: I/U - (C - U)/C."""
    return _agiou_bev(footprint_aabb(a)[:, None, :], footprint_aabb(b)[None, :, :])


def agiou_bev_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K,) `agiou_bev` of paired boxes a[k], b[k]."""
    return _agiou_bev(footprint_aabb(a), footprint_aabb(b))


def agiou_3d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) A-gIoU in 3D: the BEV rectangles times the height overlap / union."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 7)
    return _agiou_3d(footprint_aabb(a)[:, None, :], footprint_aabb(b)[None, :, :], a[:, None, :], b[None, :, :])


def agiou_3d_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K,) `agiou_3d` of paired boxes a[k], b[k]."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 7)
    return _agiou_3d(footprint_aabb(a), footprint_aabb(b), a, b)


def _bev_intersection(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Paired boxes as (K, 7) arrays and their exact footprint intersection areas (K,) (compiled:
    `association_kernels.bev_intersection_kernel`)."""
    a = np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(-1, 7))
    b = np.ascontiguousarray(np.asarray(b, dtype=np.float64).reshape(-1, 7))
    return a, b, bev_intersection_kernel(a, b)


def iou_bev_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K,) exact rotated BEV IoU of paired boxes a[k], b[k] (areas taken as w * l)."""
    a, b, inter = _bev_intersection(a, b)
    return inter / (a[:, 3] * a[:, 4] + b[:, 3] * b[:, 4] - inter)


def iou_bev(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) exact rotated BEV IoU."""
    n, m = len(a), len(b)
    ia, ib = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    return iou_bev_pairs(np.asarray(a)[ia.ravel()], np.asarray(b)[ib.ravel()]).reshape(n, m)


def iou_3d_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K,) exact rotated 3D IoU of paired boxes."""
    a, b, inter = _bev_intersection(a, b)
    top = np.minimum(a[:, 2] + a[:, 5] / 2, b[:, 2] + b[:, 5] / 2)
    bottom = np.maximum(a[:, 2] - a[:, 5] / 2, b[:, 2] - b[:, 5] / 2)
    inter_v = inter * np.clip(top - bottom, 0, None)
    return inter_v / (np.prod(a[:, 3:6], axis=1) + np.prod(b[:, 3:6], axis=1) - inter_v)


def _iou_2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of broadcastable [..., 4] image-box arrays; zero-area unions give 0."""
    iw = np.maximum(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0.0)
    ih = np.maximum(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0.0)
    inter = iw * ih
    union = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1]) + (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1]) - inter
    return np.divide(inter, union, out=np.zeros(union.shape), where=union > 0)


def iou_2d(a: np.ndarray, b: np.ndarray, valid_a: np.ndarray | None = None) -> np.ndarray:
    """(N, M) IoU of image boxes [x1, y1, x2, y2]; rows with valid_a False get 0."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    iou = _iou_2d(a[:, None, :], b[None, :, :])
    if valid_a is not None:
        iou[~np.asarray(valid_a, dtype=bool)] = 0.0
    return iou


def iou_2d_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K,) IoU of paired image boxes."""
    return _iou_2d(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))


def center_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) Euclidean 3D centre distance."""
    d = np.asarray(a)[:, None, :3] - np.asarray(b)[None, :, :3]
    return np.sqrt(np.einsum("nmk,nmk->nm", d, d))
