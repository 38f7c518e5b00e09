"""Projection of 3D boxes into a pinhole camera, giving the enclosing 2D box of hull(corners) ∩ image."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .geometry import corners
from .kernels import clip_bounds_kernel, project_kernel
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
    default; projected boxes may pass BOX_EDGES (see `_box_edges`). Invalid rows are -1.
    """
    n = len(uv)
    size = np.stack([np.broadcast_to(np.asarray(width, dtype=np.float64), (n,)),
                     np.broadcast_to(np.asarray(height, dtype=np.float64), (n,))], axis=1)
    return _clip_bounds(np.swapaxes(uv, 1, 2), size, segments)


def _clip_bounds(pts: np.ndarray, size: np.ndarray, segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`clip_hull_bounds` for points given coordinates first, pts (N, 2, P), and size (N, 2) = (W, H): the
    bounds of the points inside the image, the image edges where the hull's span on an edge line reaches into
    the image, and the segments' crossings of the image edges (compiled: `kernels.clip_bounds_kernel`)."""
    return clip_bounds_kernel(np.ascontiguousarray(pts, dtype=np.float64),
                              np.ascontiguousarray(size, dtype=np.float64), np.ascontiguousarray(segments))


def project_boxes_multi(boxes: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray, width, height,
                        integer: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Project boxes into C cameras at once: like `project_boxes` per camera, in one compiled pass
    (`kernels.project_kernel`, which skips box-camera pairs that certainly miss the image).

    boxes: (N, 7) seen by every camera, or (C, N, 7) per camera; K (C, 3, 3); world_to_cam (C, 4, 4);
    width, height (C,). Returns (C, N, 4) and (C, N).
    """
    K = np.ascontiguousarray(K, dtype=np.float64).reshape(-1, 3, 3)
    T = np.ascontiguousarray(world_to_cam, dtype=np.float64).reshape(-1, 4, 4)
    C = len(K)
    size = np.empty((C, 2))
    size[:, 0], size[:, 1] = width, height
    b = np.asarray(boxes, dtype=np.float64)
    b = np.ascontiguousarray(b.reshape(1, -1, 7) if b.ndim == 2 else b.reshape(C, b.shape[-2], 7))
    yaw = b[..., 6]
    out, valid = project_kernel(b, np.cos(yaw), np.sin(yaw), K, T, size, BOX_EDGES)
    if integer:
        out = np.where(valid[..., None], np.floor(out), -1.0)
    return out, valid


def camera_arrays(cameras: Sequence[CameraView]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cameras' intrinsics K (C, 3, 3), world -> camera transforms (C, 4, 4) and image sizes (C, 2) =
    (width, height), as float64 arrays. A tick's stages ask for the same tuple of (frozen) views several times:
    the last tuple's arrays are kept and returned again for it, so callers must not write to them."""
    global _last_arrays
    if type(cameras) is tuple and cameras is _last_arrays[0]:
        return _last_arrays[1]
    K = np.array([c.K for c in cameras], dtype=np.float64).reshape(-1, 3, 3)
    T = np.array([c.world_to_cam for c in cameras], dtype=np.float64).reshape(-1, 4, 4)
    size = np.array([(c.width, c.height) for c in cameras], dtype=np.float64).reshape(-1, 2)
    _last_arrays = (cameras, (K, T, size))
    return K, T, size


_last_arrays: tuple = (None, None)


def at_camera_stamps(boxes: np.ndarray, velocity: np.ndarray, cameras: Sequence[CameraView],
                     stamp: float) -> np.ndarray:
    """(C, N, 7) the boxes (N, 7) as each camera sees them at its own stamp: moved by their velocities (N, 2)
    times the camera's stamp - `stamp`."""
    out = np.repeat(boxes[None], len(cameras), axis=0)
    out[:, :, :2] += velocity * np.array([cam.stamp - stamp for cam in cameras])[:, None, None]
    return out


def project_into(boxes: np.ndarray, cameras: Sequence[CameraView], integer: bool = False):
    """`project_boxes_multi` into the given cameras: boxes (N, 7), or (C, N, 7) per camera."""
    K, T, size = camera_arrays(cameras)
    return project_boxes_multi(boxes, K, T, size[:, 0], size[:, 1], integer)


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
