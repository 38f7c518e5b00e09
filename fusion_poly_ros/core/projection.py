"""Projection of 3D boxes into a pinhole camera, giving the enclosing 2D box of hull(corners) ∩ image."""
from __future__ import annotations

import numpy as np

from .geometry import corners

_PAIRS = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)])            # 28 segments
_TRIANGLES = np.array([(i, j, k) for i in range(8) for j in range(i + 1, 8) for k in range(j + 1, 8)])


def camera_points(points: np.ndarray, world_to_cam: np.ndarray) -> np.ndarray:
    """Transform (..., 3) world points into the camera frame."""
    return points @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]


def _in_hull(uv: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(N, Q) whether each query point q (Q, 2) lies in the convex hull of uv[n] (N, 8, 2)."""
    tri = uv[:, _TRIANGLES]                                                   # (N, T, 3, 2)
    a, b, c = tri[:, :, 0, None], tri[:, :, 1, None], tri[:, :, 2, None]      # (N, T, 1, 2)
    p = q[None, None]                                                          # (1, 1, Q, 2)

    def cross(o, s, t):
        return (s[..., 0] - o[..., 0]) * (t[..., 1] - o[..., 1]) - (s[..., 1] - o[..., 1]) * (t[..., 0] - o[..., 0])

    d1, d2, d3 = cross(a, b, p), cross(b, c, p), cross(c, a, p)
    inside = ((d1 >= 0) & (d2 >= 0) & (d3 >= 0)) | ((d1 <= 0) & (d2 <= 0) & (d3 <= 0))
    inside &= cross(a, b, c) != 0            # a degenerate triangle would contain its whole line
    return inside.any(axis=1)


def clip_hull_bounds(uv: np.ndarray, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of hull(uv[n]) ∩ [0, W] x [0, H] for (N, 8, 2) points; returns (boxes (N, 4), valid (N,))."""
    boxes = np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)
    inside = (boxes[:, 0] >= 0) & (boxes[:, 1] >= 0) & (boxes[:, 2] <= width) & (boxes[:, 3] <= height)
    apart = (boxes[:, 0] > width) | (boxes[:, 1] > height) | (boxes[:, 2] < 0) | (boxes[:, 3] < 0)
    valid = ~apart
    cut = np.flatnonzero(valid & ~inside)
    if len(cut):
        boxes[cut], valid[cut] = _clip_exact(uv[cut], width, height)
    boxes[~valid] = -1.0
    return boxes, valid


def _clip_exact(uv: np.ndarray, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of hull ∩ canvas from its candidate vertices: points inside, edge crossings, canvas corners."""
    n = len(uv)
    lo, hi = np.array([0.0, 0.0]), np.array([width, height])
    cand = [uv]
    keep = [np.all((uv >= lo) & (uv <= hi), axis=2)]
    p, q = uv[:, _PAIRS[:, 0]], uv[:, _PAIRS[:, 1]]                            # (N, 28, 2)
    d = q - p
    for axis in (0, 1):                                                        # crossings of the 4 canvas edges
        other = 1 - axis
        for edge in (lo[axis], hi[axis]):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (edge - p[..., axis]) / d[..., axis]
                coord = p[..., other] + t * d[..., other]                     # NaN for repeated points
            ok = (t >= 0) & (t <= 1) & (coord >= lo[other]) & (coord <= hi[other])
            pt = np.empty(p.shape)
            pt[..., axis], pt[..., other] = edge, coord
            cand.append(pt)
            keep.append(ok)
    canvas = np.array([[0.0, 0.0], [width, 0.0], [width, height], [0.0, height]])
    cand.append(np.broadcast_to(canvas, (n, 4, 2)))
    keep.append(_in_hull(uv, canvas))
    pts = np.concatenate(cand, axis=1)
    ok = np.concatenate(keep, axis=1)
    big = np.where(ok[..., None], pts, np.inf)
    small = np.where(ok[..., None], pts, -np.inf)
    return np.concatenate([big.min(axis=1), small.max(axis=1)], axis=1), ok.any(axis=1)


def project_boxes(boxes: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray, width: int, height: int,
                  integer: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 7) world boxes into one camera.

    A box is valid only if all 8 corners have positive depth and its hull meets the image. Returns
    (N, 4) [x1, y1, x2, y2] (invalid rows are -1) and the (N,) valid mask. `integer` truncates like the
    official code.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    if len(b) == 0:
        return np.zeros((0, 4)), np.zeros(0, dtype=bool)
    pc = camera_points(corners(b), world_to_cam)                               # (N, 8, 3)
    front = np.all(pc[..., 2] > 0, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        pix = pc @ K.T
        uv = pix[..., :2] / pix[..., 2:3]
    uv[~front] = 0.0
    out, valid = clip_hull_bounds(uv, float(width), float(height))
    valid &= front
    out[~valid] = -1.0
    if integer:
        out = np.where(valid[:, None], np.floor(out), -1.0)
    return out, valid


def project_points(points: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) world points; returns pixels (N, 2) and depth (N,)."""
    pc = camera_points(np.asarray(points, dtype=np.float64).reshape(-1, 3), world_to_cam)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc @ K.T)[:, :2] / pc[:, 2:3]
    return uv, pc[:, 2]
