"""Small vectorised rigid-transform helpers (numpy only): yaw <-> quaternion, pose <-> 4x4 matrix.

The one quaternion -> matrix of the package (nuscenes.geometry wraps it for w-first quaternions); angles are
wrapped by fusion_poly_ros.core.kalman.wrap_angle, to [-pi, pi).
"""
from __future__ import annotations

import numpy as np

from .errors import DecodeError


def yaw_to_quat(yaw: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (x, y, z, w) of rotations about +z."""
    half = 0.5 * np.asarray(yaw, dtype=np.float64)
    zero = np.zeros_like(half)
    return np.stack([zero, zero, np.sin(half), np.cos(half)], axis=-1)


def quat_to_yaw(q: np.ndarray) -> np.ndarray:
    """Heading (rotation of the body x axis about world z) of (N, 4) quaternions (x, y, z, w)."""
    q = np.asarray(q, dtype=np.float64)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of unit quaternions (x, y, z, w)."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape == (4,):                     # one quaternion (every pose message): the same arithmetic on floats
        x, y, z, w = q.tolist()
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a 3x3 rotation matrix."""
    from scipy.spatial.transform import Rotation
    q = Rotation.from_matrix(np.asarray(r, dtype=np.float64)).as_quat()
    return np.where(q[..., 3:4] < 0, -q, q)


def pose_matrix(translation: np.ndarray, quat_xyzw: np.ndarray, what: str) -> np.ndarray:
    """4x4 transform from a translation and a quaternion (normalised); DecodeError if not finite/zero."""
    t = np.asarray(translation, dtype=np.float64)
    q = np.asarray(quat_xyzw, dtype=np.float64)
    if not (np.isfinite(t).all() and np.isfinite(q).all()):
        raise DecodeError(f"{what}: non-finite translation or rotation")
    norm = float(np.linalg.norm(q))
    if norm < 1e-6:
        raise DecodeError(f"{what}: zero-norm quaternion")
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(q / norm)
    m[:3, 3] = t
    return m


def invert(m: np.ndarray) -> np.ndarray:
    """Inverse of rigid 4x4 transform(s) [R t; 0 1] -> [R^T -R^T t; 0 1]."""
    m = np.asarray(m, dtype=np.float64)
    out = np.zeros_like(m)
    rt = np.swapaxes(m[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, m[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out
