"""Quaternion and rigid-transform helpers for nuScenes records (quaternions are w, x, y, z)."""
from __future__ import annotations

import numpy as np

from msg_adapters.transforms import quat_to_matrix


def quaternion_matrix(q) -> np.ndarray:
    """(..., 3, 3) rotation matrices of (..., 4) quaternions w, x, y, z (normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return quat_to_matrix(np.roll(q, -1, axis=-1))


def yaw_quaternion(yaw) -> np.ndarray:
    """(..., 4) quaternions of rotations by `yaw` about +z."""
    half = 0.5 * np.asarray(yaw, dtype=np.float64)
    zero = np.zeros_like(half)
    return np.stack([np.cos(half), zero, zero, np.sin(half)], axis=-1)


def quaternion_yaw(q) -> np.ndarray:
    """Yaw of (N, 4) box quaternions as the official code derives it (reference §0.3).

    The quaternion is negated when its rotation axis points below the xy plane; the yaw is then its
    rotation angle 2·atan2(|v|, w) wrapped to (-pi, pi]. For pure-yaw quaternions this is the heading.
    """
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, 3:4] < 0, -q, q)
    angle = 2.0 * np.arctan2(np.linalg.norm(q[:, 1:], axis=1), q[:, 0])
    wrapped = np.mod(angle + np.pi, 2 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def record_boxes(records) -> np.ndarray:
    """(N, 7) [x, y, z, w, l, h, yaw] of nuScenes box records (annotations or submission rows: translation, size,
    rotation w, x, y, z; yaw by `quaternion_yaw`)."""
    out = np.zeros((len(records), 7))
    if len(records):
        out[:, :3] = [r["translation"] for r in records]
        out[:, 3:6] = [r["size"] for r in records]
        out[:, 6] = quaternion_yaw([r["rotation"] for r in records])
    return out


def pose_matrix(translation, rotation) -> np.ndarray:
    """4x4 child->parent transform of a nuScenes (translation, rotation wxyz) record."""
    T = np.eye(4)
    T[:3, :3] = quaternion_matrix(rotation)
    T[:3, 3] = np.asarray(translation, dtype=np.float64)
    return T


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform: [R^T, -R^T t]."""
    inv = np.eye(4)
    inv[:3, :3] = T[:3, :3].T
    inv[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return inv
