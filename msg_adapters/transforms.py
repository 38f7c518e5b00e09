"""Small vectorised rigid-transform helpers (numpy only): yaw <-> quaternion, pose <-> 4x4 matrix.

The one quaternion -> matrix of the package (nuscenes.geometry wraps it for w-first quaternions); angles are
wrapped by fusion_poly_ros.core.kalman.wrap_angle, to [-pi, pi).
"""
from __future__ import annotations

import math
from typing import Sequence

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
        return np.array(_rotation_rows(*q.tolist()))
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (x, y, z, w), w >= 0, of (..., 3, 3) rotation matrices (Shepperd's method:
    the largest of 4w^2, 4x^2, 4y^2, 4z^2 picks the numerically safe formula)."""
    r = np.asarray(r, dtype=np.float64)
    m = r.reshape(-1, 3, 3)
    m00, m01, m02 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    m10, m11, m12 = m[:, 1, 0], m[:, 1, 1], m[:, 1, 2]
    m20, m21, m22 = m[:, 2, 0], m[:, 2, 1], m[:, 2, 2]
    trace = m00 + m11 + m22
    candidates = np.stack([                                   # (n, 4 formulas, 4 components)
        np.stack([1 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12], axis=-1),
        np.stack([m01 + m10, 1 - m00 + m11 - m22, m12 + m21, m02 - m20], axis=-1),
        np.stack([m02 + m20, m12 + m21, 1 - m00 - m11 + m22, m10 - m01], axis=-1),
        np.stack([m21 - m12, m02 - m20, m10 - m01, 1 + trace], axis=-1),
    ], axis=1)
    pick = np.argmax(np.stack([m00, m11, m22, trace], axis=-1), axis=-1)
    q = candidates[np.arange(len(m)), pick]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[:, 3:4] < 0, -q, q)
    return q.reshape(r.shape[:-2] + (4,))


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products a * b of broadcastable (..., 4) quaternions (x, y, z, w)."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions a fraction u (N,) of the way from q0 to q1 along the shorter arc (u outside
    [0, 1] extrapolates at the same angular rate)."""
    q0 = np.asarray(q0, dtype=np.float64)
    d = quat_multiply(q0 * [-1.0, -1.0, -1.0, 1.0], q1)         # q0^-1 q1 for unit q0
    d = np.where(d[:, 3:4] < 0, -d, d)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    half_sin = np.linalg.norm(d[:, :3], axis=-1)                 # sin(theta / 2), theta the relative angle
    half = np.arctan2(half_sin, d[:, 3])
    u = np.asarray(u, dtype=np.float64).reshape(-1)
    tiny = half_sin < 1e-12
    scale = np.where(tiny, u, np.sin(u * half) / np.where(tiny, 1.0, half_sin))
    step = np.concatenate([d[:, :3] * scale[:, None], np.cos(u * half)[:, None]], axis=-1)
    q = quat_multiply(q0, step)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _rotation_rows(x: float, y: float, z: float, w: float) -> list[list[float]]:
    """quat_to_matrix of one unit quaternion, as rows of floats."""
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def pose_matrix(translation: Sequence[float], quat_xyzw: Sequence[float], what: str) -> np.ndarray:
    """4x4 transform from a translation (3) and a quaternion (4, normalised: by np.linalg.norm's
    sqrt(q . q)); DecodeError if not finite, zero or of the wrong length."""
    try:
        t, q = [float(v) for v in translation], [float(v) for v in quat_xyzw]
    except (TypeError, ValueError) as exc:
        raise DecodeError(f"{what}: translation or rotation is not numeric ({exc})") from exc
    if len(t) != 3 or len(q) != 4:
        raise DecodeError(f"{what}: {len(t)} translation and {len(q)} rotation values, expected 3 and 4")
    if not all(map(math.isfinite, t + q)):
        raise DecodeError(f"{what}: non-finite translation or rotation")
    qa = np.array(q)
    norm = math.sqrt(qa.dot(qa))
    if norm < 1e-6:
        raise DecodeError(f"{what}: zero-norm quaternion")
    rows = _rotation_rows(*(v / norm for v in q))
    return np.array([rows[0] + t[:1], rows[1] + t[1:2], rows[2] + t[2:], [0.0, 0.0, 0.0, 1.0]])


def invert(m: np.ndarray) -> np.ndarray:
    """Inverse of rigid 4x4 transform(s) [R t; 0 1] -> [R^T -R^T t; 0 1]."""
    m = np.asarray(m, dtype=np.float64)
    out = np.zeros_like(m)
    rt = np.swapaxes(m[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, m[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out
