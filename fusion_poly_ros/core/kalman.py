"""Batched Kalman-filter steps shared by every motion model.

All functions work on a stack of N independent filters: states X (N, d), covariances P (N, d, d).
`kf_predict_cov` and `kf_update` are the reference of the tracker's compiled motion_kernels.py.
"""
from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Wrap angles (scalar or array) to [-pi, pi); angles already in range are returned unchanged."""
    a = np.asarray(a, dtype=np.float64)
    r = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    # np.mod may round a tiny negative argument up to exactly 2*pi, which would give +pi.
    r = np.where(r >= np.pi, r - 2.0 * np.pi, r)
    return np.where((a >= -np.pi) & (a < np.pi), a, r)[()]


def as_covariance(M, n: int, k: int, name: str) -> np.ndarray:
    """Expand M to (n, k, k): M may be a diagonal (k,), per-track diagonals (n, k) or full (n, k, k)."""
    M = np.asarray(M, dtype=np.float64)
    if M.shape == (k,):
        return np.broadcast_to(np.diag(M), (n, k, k))
    if M.shape == (n, k):
        out = np.zeros((n, k, k))
        idx = np.arange(k)
        out[:, idx, idx] = M
        return out
    if M.shape == (n, k, k):
        return M
    raise ValueError(f"{name}: expected shape ({k},), ({n}, {k}) or ({n}, {k}, {k}), got {M.shape}")


def _check_stack(X: np.ndarray, P: np.ndarray) -> tuple[int, int]:
    if X.ndim != 2:
        raise ValueError(f"X: expected shape (N, d), got {X.shape}")
    n, d = X.shape
    if P.shape != (n, d, d):
        raise ValueError(f"P: expected shape ({n}, {d}, {d}), got {P.shape}")
    return n, d


def kf_predict_cov(P: np.ndarray, F: np.ndarray, Q) -> np.ndarray:
    """Propagate covariances: F P F^T + Q. F is (N, d, d) or a shared (d, d); Q as in `as_covariance`."""
    P = np.asarray(P, dtype=np.float64)
    F = np.asarray(F, dtype=np.float64)
    if P.ndim != 3 or P.shape[1] != P.shape[2]:
        raise ValueError(f"P: expected shape (N, d, d), got {P.shape}")
    n, d, _ = P.shape
    if F.shape not in ((n, d, d), (d, d)):
        raise ValueError(f"F: expected shape ({n}, {d}, {d}) or ({d}, {d}), got {F.shape}")
    return F @ P @ np.swapaxes(F, -1, -2) + as_covariance(Q, n, d, "Q")


def kf_update(X: np.ndarray, P: np.ndarray, z: np.ndarray, z_hat: np.ndarray, H: np.ndarray, R,
              yaw_index: int | None, meas_yaw_index: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """One batched (E)KF measurement update; returns (X_post, P_post).

    z, z_hat: (N, m); H: (N, m, d); R: (m,), (N, m) diagonal or (N, m, m).
    yaw_index: state column of yaw, wrapped to [-pi, pi) after the update, and the residual of
    measurement column `meas_yaw_index` (default: the last one, as in z = [..., yaw]) is wrapped too.
    yaw_index=None disables all angle handling (e.g. image-centre measurements).
    """
    X = np.asarray(X, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)
    z_hat = np.asarray(z_hat, dtype=np.float64)
    H = np.asarray(H, dtype=np.float64)
    n, d = _check_stack(X, P)
    if z.ndim != 2 or z.shape[0] != n:
        raise ValueError(f"z: expected shape ({n}, m), got {z.shape}")
    m = z.shape[1]
    if z_hat.shape != (n, m):
        raise ValueError(f"z_hat: expected shape ({n}, {m}), got {z_hat.shape}")
    if H.shape != (n, m, d):
        raise ValueError(f"H: expected shape ({n}, {m}, {d}), got {H.shape}")
    y = z - z_hat
    if yaw_index is not None:
        y[:, meas_yaw_index] = wrap_angle(y[:, meas_yaw_index])
    PHt = P @ np.swapaxes(H, 1, 2)                       # (N, d, m)
    S = H @ PHt + as_covariance(R, n, m, "R")            # (N, m, m)
    # K = P H^T S^-1  <=>  S^T K^T = (P H^T)^T
    K = np.swapaxes(np.linalg.solve(np.swapaxes(S, 1, 2), np.swapaxes(PHt, 1, 2)), 1, 2)
    X_post = X + np.einsum("nij,nj->ni", K, y)
    P_post = (np.eye(d) - K @ H) @ P
    if yaw_index is not None:
        X_post[:, yaw_index] = wrap_angle(X_post[:, yaw_index])
    return X_post, P_post
