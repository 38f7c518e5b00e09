"""Projection of 3D boxes into a pinhole camera, giving the enclosing 2D box of hull(corners) ∩ image."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .geometry import corners
from .types import CameraView

_PAIRS = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)])            # 28 segments


def _box_edges() -> np.ndarray:
    """The 12 edges of a box, as pairs of `corners` indices: the outline of a box seen from the front (every
    corner at positive depth) is made of images of its edges, so they suffice for the exact clip."""
    signs = np.sign(corners(np.array([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]]))[0])      # (8, 3) of +-1
    return np.array([(i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(signs[i] != signs[j]) == 1])


BOX_EDGES = _box_edges()

def camera_points(points: np.ndarray, world_to_cam: np.ndarray) -> np.ndarray:
    """Transform (..., 3) world points into the camera frame."""
    return points @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]


def clip_hull_bounds(uv: np.ndarray, width, height, segments: np.ndarray = _PAIRS) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of hull(uv[n]) ∩ [0, W] x [0, H] for (N, P, 2) points; returns (boxes (N, 4), valid (N,)).

    width, height: scalars or (N,) per row. `segments` must contain the hull's edges: all point pairs by
    default; projected boxes may pass BOX_EDGES (see `_box_edges`).
    """
    n = len(uv)
    width = np.broadcast_to(np.asarray(width, dtype=np.float64), (n,))
    height = np.broadcast_to(np.asarray(height, dtype=np.float64), (n,))
    boxes = np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)
    inside = (boxes[:, 0] >= 0) & (boxes[:, 1] >= 0) & (boxes[:, 2] <= width) & (boxes[:, 3] <= height)
    apart = (boxes[:, 0] > width) | (boxes[:, 1] > height) | (boxes[:, 2] < 0) | (boxes[:, 3] < 0)
    valid = ~apart
    cut = np.flatnonzero(valid & ~inside)
    if len(cut):
        size = np.stack([width[cut], height[cut]], axis=1)
        values, keep, _, _ = clip_candidates(np.swapaxes(uv[cut], 1, 2), size, segments)
        low = np.where(keep, values, np.inf).min(axis=2)
        boxes[cut] = np.concatenate([low, np.where(keep, values, -np.inf).max(axis=2)], axis=1)
        valid[cut] = np.isfinite(low[:, 0])
    boxes[~valid] = -1.0
    return boxes, valid


def clip_candidates(pts: np.ndarray, size: np.ndarray, segments: np.ndarray):
    """Candidate vertices of hull(points) ∩ [0, W] x [0, H], per coordinate (x, y), for points pts
    (N, 2, P) given coordinates first and size (N, 2) = (W, H).

    Candidates: the points inside the image; the image edges themselves (x = 0, x = W; y = 0, y = H) where
    the hull reaches them inside the image; the segments' crossings of the other axis' image edges. The
    clip's bounds are the extremes of the kept candidates. Returns values and keep (N, 2, P + 2 + 2S), and
    per segment its crossing parameter t of each image edge (N, axis, edge, S; -1 if parallel) and its
    direction d (N, 2, S).
    """
    n, s = len(pts), len(segments)
    inside = ((pts >= 0) & (pts <= size[:, :, None])).all(axis=1)              # (N, P)
    p = pts[:, :, segments[:, 0]]                                              # (N, 2, S)
    d = pts[:, :, segments[:, 1]] - p
    edge = np.concatenate([np.zeros((n, 2, 1)), size[:, :, None]], axis=2)     # (N, axis, low/high edge)
    t = np.divide(edge[..., None] - p[:, :, None], d[:, :, None], out=np.full((n, 2, 2, s), -1.0),
                  where=(d != 0)[:, :, None])
    other = p[:, ::-1, None] + t * d[:, ::-1, None]                            # the other coordinate there
    on_segment = (t >= 0) & (t <= 1)
    ok = on_segment & (other >= 0) & (other <= size[:, ::-1, None, None])
    # the hull meets the line x = 0 (x = W) between its extreme crossings: an image corner on that line is in
    # the hull when its y lies between them
    low = np.where(on_segment[:, 0], other[:, 0], np.inf).min(axis=2)[:, :, None]
    high = np.where(on_segment[:, 0], other[:, 0], -np.inf).max(axis=2)[:, :, None]
    corner = (low <= edge[:, 1, None]) & (edge[:, 1, None] <= high)            # (N, x edge, y edge)
    met = ok.any(axis=3) | np.stack([corner.any(axis=2), corner.any(axis=1)], axis=1)
    values = np.concatenate([pts, edge, other[:, ::-1].reshape(n, 2, 2 * s)], axis=2)
    keep = np.concatenate([np.broadcast_to(inside[:, None], pts.shape), met, ok[:, ::-1].reshape(n, 2, 2 * s)],
                          axis=2)
    return values, keep, t, d


def _may_meet_image(b: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray, width: np.ndarray,
                    height: np.ndarray) -> np.ndarray:
    """(C, N) False only where box b[c, n] (b: (N, 7) for every camera or (C, N, 7)) is certainly invalid in
    camera c: a corner certainly behind it,
    or every corner certainly beyond one image edge. Uses the boxes' exact extent along the plane normals
    (depth, and the four image-edge planes when K's last row is [0, 0, 1]) with a small margin, so that the
    exact test decides every borderline box."""
    C = len(K)
    planes = np.zeros((C, 5, 3))
    planes[:, 0, 2] = 1.0                                                      # depth, in the camera frame
    standard = np.all(K[:, 2] == [0.0, 0.0, 1.0], axis=1)
    edges = np.stack([K[:, 0], K[:, 1], width[:, None] * K[:, 2] - K[:, 0], height[:, None] * K[:, 2] - K[:, 1]],
                     axis=1)                                                   # u >= 0, v >= 0, u <= W, v <= H
    planes[standard, 1:] = edges[standard]
    normals = planes @ world_to_cam[:, :3, :3]                                 # (C, 5, 3) world coordinates
    offsets = np.einsum("cpk,ck->cp", planes, world_to_cam[:, :3, 3])
    offsets[~standard, 1:] = 1.0                                               # never culls there
    b = b.reshape((-1,) + b.shape[-2:])[:, None]                               # (C or 1, 1, N, 7)
    c, s = np.cos(b[..., 6]), np.sin(b[..., 6])
    nx, ny, nz = (normals[..., k, None] for k in range(3))                     # (C, 5, 1)
    extent = 0.5 * (np.abs(nx * c + ny * s) * b[..., 4] + np.abs(ny * c - nx * s) * b[..., 3]
                    + np.abs(nz) * b[..., 5])                                  # (C, 5, N)
    centre = normals @ np.swapaxes(b[:, 0, :, :3], 1, 2) + offsets[..., None]
    margin = 1e-9 * (np.abs(centre) + extent) + 1e-9
    behind = centre[:, 0] - extent[:, 0] < -margin[:, 0]                      # some corner at z < 0
    beyond = (centre[:, 1:] + extent[:, 1:] < -margin[:, 1:]).any(axis=1)     # every corner past one edge
    return ~(behind | beyond)


def corner_pixels(pc: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 8, 2) pixels of camera-frame corners pc (N, 8, 3); K is (3, 3) or per row (N, 3, 3)."""
    pix = pc @ np.swapaxes(K, -1, -2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return pix[..., :2] / pix[..., 2:3]


def corner_bounds(pc: np.ndarray, uv: np.ndarray, width, height) -> tuple[np.ndarray, np.ndarray]:
    """Image boxes of projected boxes from their camera-frame corners pc and pixels uv (N, 8, 3 / 2):
    valid when every corner has positive depth and the hull meets the image; invalid rows are -1."""
    front = np.all(pc[..., 2] > 0, axis=1)
    out = np.full((len(pc), 4), -1.0)
    valid = np.zeros(len(pc), dtype=bool)
    rows = np.flatnonzero(front)
    if len(rows):
        w = np.broadcast_to(np.asarray(width, dtype=np.float64), (len(pc),))[rows]
        h = np.broadcast_to(np.asarray(height, dtype=np.float64), (len(pc),))[rows]
        out[rows], valid[rows] = clip_hull_bounds(uv[rows], w, h, BOX_EDGES)
    return out, valid


def project_boxes_multi(boxes: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray, width, height,
                        integer: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Project boxes into C cameras at once: like `project_boxes` per camera, in one vectorised pass.

    boxes: (N, 7) seen by every camera, or (C, N, 7) per camera; K (C, 3, 3); world_to_cam (C, 4, 4);
    width, height (C,). Returns (C, N, 4) and (C, N). Box-camera pairs that certainly miss the image are
    culled before corners are computed.
    """
    K = np.asarray(K, dtype=np.float64).reshape(-1, 3, 3)
    T = np.asarray(world_to_cam, dtype=np.float64).reshape(-1, 4, 4)
    C = len(K)
    width = np.broadcast_to(np.asarray(width, dtype=np.float64), (C,))
    height = np.broadcast_to(np.asarray(height, dtype=np.float64), (C,))
    b = np.asarray(boxes, dtype=np.float64)
    shared = b.ndim == 2
    b = b.reshape(-1, 7) if shared else b.reshape(C, b.shape[-2], 7)
    out = np.full((C, b.shape[-2], 4), -1.0)
    valid = np.zeros((C, b.shape[-2]), dtype=bool)
    if not b.size:
        return out, valid
    cam, row = np.nonzero(_may_meet_image(b, K, T, width, height))
    if len(cam):
        if shared:
            seen, back = np.unique(row, return_inverse=True)
            local = corners(b[seen])[back]                                     # (P, 8, 3)
        else:
            local = corners(b[cam, row])
        pc = local @ np.swapaxes(T[cam, :3, :3], 1, 2) + T[cam, None, :3, 3]
        out[cam, row], valid[cam, row] = corner_bounds(pc, corner_pixels(pc, K[cam]), width[cam], height[cam])
    if integer:
        out = np.where(valid[..., None], np.floor(out), -1.0)
    return out, valid


def project_into(boxes: np.ndarray, cameras: Sequence[CameraView], integer: bool = False):
    """`project_boxes_multi` into the given cameras: boxes (N, 7), or (C, N, 7) per camera."""
    return project_boxes_multi(boxes, np.array([c.K for c in cameras]).reshape(-1, 3, 3),
                               np.array([c.world_to_cam for c in cameras]).reshape(-1, 4, 4),
                               np.array([c.width for c in cameras], dtype=np.float64),
                               np.array([c.height for c in cameras], dtype=np.float64), integer)


def project_boxes(boxes: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray, width: int, height: int,
                  integer: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 7) world boxes into one camera.

    A box is valid only if all 8 corners have positive depth and its hull meets the image. Returns
    (N, 4) [x1, y1, x2, y2] (invalid rows are -1) and the (N,) valid mask. `integer` truncates like the
    official code.
    """
    out, valid = project_boxes_multi(np.asarray(boxes, dtype=np.float64).reshape(-1, 7), K, world_to_cam,
                                     width, height, integer)
    return out[0], valid[0]


def project_points(points: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) world points; returns pixels (N, 2) and depth (N,)."""
    pc = camera_points(np.asarray(points, dtype=np.float64).reshape(-1, 3), world_to_cam)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc @ K.T)[:, :2] / pc[:, 2:3]
    return uv, pc[:, 2]
