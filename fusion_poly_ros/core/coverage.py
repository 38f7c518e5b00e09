"""Camera coverage: could a camera that delivered 2D detections for this tick have seen a box?

A box is covered when, in at least one of the tick's cameras (only cameras that delivered a message are in a
tick; a dead or excluded camera is absent), all its corners lie in front of the camera and its projection meets
the image: exactly the boxes that 3D-2D fusion and 2D matching can pair. Only for a covered box is a missing 2D
partner evidence against it; an uncovered one is judged as a LiDAR-only detection.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .kernels import covered_kernel
from .projection import BOX_EDGES, camera_arrays
from .types import CameraView


def covered(boxes: np.ndarray, cameras: Sequence[CameraView]) -> np.ndarray:
    """(N,) bool: box n (world frame, (N, 7)) projects validly into at least one of `cameras` (the validity of
    projection.project_into, camera by camera until one holds: `kernels.covered_kernel`)."""
    boxes = np.ascontiguousarray(boxes, dtype=np.float64).reshape(-1, 7)
    if not len(cameras) or not len(boxes):
        return np.zeros(len(boxes), dtype=bool)
    K, T, size = camera_arrays(cameras)
    yaw = boxes[:, 6]
    return covered_kernel(boxes, np.cos(yaw), np.sin(yaw), K, T, size, BOX_EDGES)


def covered_from_valid(valid: np.ndarray) -> np.ndarray:
    """(N,) coverage from a (C, N) projection-validity mask of the tick's cameras (C may be 0)."""
    return np.asarray(valid, dtype=bool).any(axis=0)
