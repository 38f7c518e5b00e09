"""Compiled Kalman steps of the tracker over all its tracks at once (numba, cached on disk, loaded by
kernels.warm_up).

`predict_kernel`: each row's motion-model step (motion.py), its Jacobian F and P <- F P F' + Q, in place.
`update_kernel`: the 3D box update of chosen rows (kalman.kf_update with motion.measure), in place.
`output_kernel`: the boxes and velocities of chosen rows (motion.to_output_rows), the bicycle slip given.
The numpy functions of motion.py and kalman.py stay the reference (the tests compare against them): the same
expressions in the same order, but products, the 9 x 9 solve and sin / cos / tan / arctan round differently
from numpy's BLAS, LAPACK and SIMD loops, so the results agree to rounding (relative ~1e-13), not bit for bit.
Rows are padded to the widest model (columns past a model's dimension are left alone); the model of a row is
its class's, `class_model[label]`, in the order of motion.MODELS.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .kernels import _solve_in_place
from .motion import BETA_EPS, MEAS_DIM, MODELS, OMEGA_EPS, REAR_RATIO, SLIP_RATIO, STATE_DIM, YAW_INDEX

CV, CA, CTRV, CTRA, BICYCLE = (MODELS.index(m) for m in ("CV", "CA", "CTRV", "CTRA", "BICYCLE"))
DIMS = np.array([STATE_DIM[m] for m in MODELS], dtype=np.int64)
YAWS = np.array([YAW_INDEX[m] for m in MODELS], dtype=np.int64)
# measurement rows of the linear models: z = X[:, rows]
# per model, the rows of its Jacobian F that its step writes (ascending; the others stay identity rows)
_MOVED = {CV: (0, 1, 8), CA: (0, 1, 2, 6, 7, 8), CTRV: (0, 1, 7), CTRA: (0, 1, 6, 8), BICYCLE: (0, 1, 6, 7, 8)}
N_MOVED = np.array([len(_MOVED[m]) for m in range(len(MODELS))], dtype=np.int64)
MOVED_ROWS = np.array([_MOVED[m] + (0,) * (6 - len(_MOVED[m])) for m in range(len(MODELS))], dtype=np.int64)
_LINEAR_ROWS = np.array([[0, 1, 2, 3, 4, 5, 6, 7, 9], [0, 1, 2, 3, 4, 5, 6, 7, 12]], dtype=np.int64)


@njit(cache=True)
def _wrap(a: float) -> float:
    """kalman.wrap_angle of one angle: [-pi, pi), unchanged if already in range."""
    if -np.pi <= a < np.pi:
        return a
    r = (a + np.pi) % (2.0 * np.pi) - np.pi
    return r - 2.0 * np.pi if r >= np.pi else r


@njit(cache=True)
def _linear_step(x, dt: float, model: int, F, out) -> None:
    """CV / CA: F as motion._cv_step / _ca_step, out = F x."""
    d = x.shape[0]
    if model == CV:
        F[0, 6], F[1, 7], F[8, 8] = dt, dt, 0.0
    else:
        for k in range(3):
            F[k, 6 + k] = dt
            F[k, 9 + k] = 0.5 * dt ** 2
            F[6 + k, 9 + k] = dt
    for i in range(d):
        acc = 0.0
        for j in range(d):
            acc += F[i, j] * x[j]
        out[i] = acc
    for i in range(d):
        x[i] = out[i]


@njit(cache=True)
def _ctrv_step(x, dt: float, F) -> None:
    """motion._ctrv_step of one state, in place."""
    v, th, om = x[6], x[7], x[8]
    straight = abs(om) < OMEGA_EPS
    w = 1.0 if straight else om
    th1 = th + om * dt
    s0, c0, s1, c1 = np.sin(th), np.cos(th), np.sin(th1), np.cos(th1)
    x[0] += v * dt * c0 if straight else v / w * (s1 - s0)
    x[1] += v * dt * s0 if straight else v / w * (c0 - c1)
    x[7] = _wrap(th1)
    F[0, 6] = dt * c0 if straight else (s1 - s0) / w
    F[0, 7] = -v * dt * s0 if straight else v / w * (c1 - c0)
    F[0, 8] = 0.0 if straight else v / w ** 2 * (s0 - s1) + v * dt / w * c1
    F[1, 6] = dt * s0 if straight else (c0 - c1) / w
    F[1, 7] = v * dt * c0 if straight else v / w * (s1 - s0)
    F[1, 8] = 0.0 if straight else v / w ** 2 * (c1 - c0) + v * dt / w * s1
    F[7, 8] = dt


@njit(cache=True)
def _ctra_step(x, dt: float, F) -> None:
    """motion._ctra_step of one state, in place."""
    v, a, th, om = x[6], x[7], x[8], x[9]
    straight = abs(om) < OMEGA_EPS
    w = 1.0 if straight else om
    th1 = th + om * dt
    v1 = v + a * dt
    s0, c0, s1, c1 = np.sin(th), np.cos(th), np.sin(th1), np.cos(th1)
    dist = v * dt + 0.5 * a * dt ** 2
    tx = (v1 * s1 - v * s0) / w + a * (c1 - c0) / w ** 2
    ty = (v * c0 - v1 * c1) / w + a * (s1 - s0) / w ** 2
    x[0] += dist * c0 if straight else tx
    x[1] += dist * s0 if straight else ty
    x[6] = v1
    x[8] = _wrap(th1)
    F[0, 6] = dt * c0 if straight else (s1 - s0) / w
    F[0, 7] = 0.5 * dt ** 2 * c0 if straight else dt * s1 / w + (c1 - c0) / w ** 2
    F[0, 8] = -dist * s0 if straight else -ty
    F[0, 9] = 0.0 if straight else (v1 * c1 * dt / w - (v1 * s1 - v * s0) / w ** 2
                                    - a * s1 * dt / w ** 2 - 2.0 * a * (c1 - c0) / w ** 3)
    F[1, 6] = dt * s0 if straight else (c0 - c1) / w
    F[1, 7] = 0.5 * dt ** 2 * s0 if straight else -dt * c1 / w + (s1 - s0) / w ** 2
    F[1, 8] = dist * c0 if straight else tx
    F[1, 9] = 0.0 if straight else (v1 * s1 * dt / w - (v * c0 - v1 * c1) / w ** 2
                                    + a * c1 * dt / w ** 2 - 2.0 * a * (s1 - s0) / w ** 3)
    F[6, 7] = dt
    F[8, 9] = dt


@njit(cache=True)
def _slip(sigma: float) -> float:
    return np.arctan(SLIP_RATIO * np.tan(sigma))


@njit(cache=True)
def _bicycle_step(x, dt: float, F) -> None:
    """motion._bicycle_step of one state, in place."""
    v, a, th = x[6], x[7], x[8]
    beta = _slip(x[9])
    straight = abs(beta) <= BETA_EPS
    sb = 1.0 if straight else np.sin(beta)
    lr = 1.0 if straight else REAR_RATIO * x[4]
    th1 = th if straight else th + v / lr * sb * dt
    s, c = np.sin(th), np.cos(th)
    s0, c0, s1, c1 = np.sin(th + beta), np.cos(th + beta), np.sin(th1 + beta), np.cos(th1 + beta)
    dist = v * dt + 0.5 * a * dt ** 2
    x[0] += dist * c if straight else lr * (s1 - s0) / sb
    x[1] += dist * s if straight else -lr * (c1 - c0) / sb
    x[6] = v + a * dt if straight else v
    x[7] = a if straight else 0.0
    x[8] = _wrap(th1)
    F[0, 6] = dt * c if straight else dt * c1
    F[0, 7] = 0.5 * dt ** 2 * c if straight else 0.0
    F[0, 8] = -dist * s if straight else lr * (c1 - c0) / sb
    F[1, 6] = dt * s if straight else dt * s1
    F[1, 7] = 0.5 * dt ** 2 * s if straight else 0.0
    F[1, 8] = dist * c if straight else lr * (s1 - s0) / sb
    F[6, 7] = dt if straight else 0.0
    F[7, 7] = 1.0 if straight else 0.0
    F[8, 6] = 0.0 if straight else dt * sb / lr


@njit(cache=True)
def _identity(F, d: int) -> None:
    for i in range(d):
        for j in range(d):
            F[i, j] = 1.0 if i == j else 0.0


@njit(cache=True)
def predict_kernel(X, P, label, class_model, q, dt, q_scale, grow) -> None:
    """In place for every row: X (n, D) <- the step of its model by dt, and (if `grow`) its covariance block
    P (n, D, D) <- F P F' + diag(q[label] * q_scale), q (classes, D) the per-class Q diagonals."""
    D = X.shape[1]
    F, A, out = np.empty((D, D)), np.empty((D, D)), np.empty(D)
    cols, nnz = np.empty((D, D), dtype=np.int64), np.empty(D, dtype=np.int64)
    for r in range(X.shape[0]):
        model = class_model[label[r]]
        d = DIMS[model]
        x = X[r, :d]
        _identity(F, d)
        if model == CV or model == CA:
            _linear_step(x, dt, model, F, out)
        elif model == CTRV:
            _ctrv_step(x, dt, F)
        elif model == CTRA:
            _ctra_step(x, dt, F)
        else:
            _bicycle_step(x, dt, F)
        if grow:
            _sandwich(F, P[r], d, MOVED_ROWS[model, :N_MOVED[model]], A, cols, nnz)
            for i in range(d):
                P[r, i, i] += q[label[r], i] * q_scale


@njit(cache=True)
def _sandwich(F, P, d: int, moved, A, cols, nnz) -> None:
    """P[:d, :d] <- F P F' over F's nonzero entries only: the sums of the dense products without their zero
    terms. F is the identity but for the rows `moved` (ascending); an identity row leaves its row of F P and
    its column of the result as they are, so only the moved rows, then the moved columns, are recomputed.
    A (D, D), cols (D, D) and nnz (D,) are scratch."""
    k = len(moved)
    for t in range(k):
        i, c = moved[t], 0
        for j in range(d):
            if F[i, j] != 0.0:
                cols[t, c] = j
                c += 1
        nnz[t] = c
    for t in range(k):                                   # the moved rows of F P
        i = moved[t]
        for j in range(d):
            acc = 0.0
            for s in range(nnz[t]):
                acc += F[i, cols[t, s]] * P[cols[t, s], j]
            A[t, j] = acc
    for t in range(k):
        for j in range(d):
            P[moved[t], j] = A[t, j]
    for t in range(k):                                   # the moved columns of (F P) F'
        j = moved[t]
        for i in range(d):
            acc = 0.0
            for s in range(nnz[t]):
                acc += P[i, cols[t, s]] * F[j, cols[t, s]]
            A[t, i] = acc
    for t in range(k):
        for i in range(d):
            P[i, moved[t]] = A[t, i]


@njit(cache=True)
def _measure(x, model: int, z_hat, H) -> int:
    """motion.measure of one state: z_hat (9,) and H (9, d) (zeroed by the caller); returns yaw's column."""
    if model == CV or model == CA:
        rows = _LINEAR_ROWS[0 if model == CV else 1]
        for m in range(MEAS_DIM):
            z_hat[m] = x[rows[m]]
            H[m, rows[m]] = 1.0
        return rows[MEAS_DIM - 1]
    yaw = 7 if model == CTRV else 8
    slip = _slip(x[9]) if model == BICYCLE else 0.0
    v = x[6]
    c, s = np.cos(x[yaw] + slip), np.sin(x[yaw] + slip)
    for m in range(6):
        z_hat[m] = x[m]
        H[m, m] = 1.0
    z_hat[6], z_hat[7], z_hat[8] = v * c, v * s, x[yaw]
    H[6, 6], H[6, yaw] = c, -v * s
    H[7, 6], H[7, yaw] = s, v * c
    H[8, yaw] = 1.0
    return yaw


@njit(cache=True)
def update_kernel(X, P, rows, z, label, class_model, R) -> None:
    """In place, tracks `rows` (distinct) by 3D measurements z (len(rows), 9) = [x, y, z, w, l, h, vx, vy, yaw]:
    the EKF update of kalman.kf_update (yaw residual and state yaw wrapped), R (classes, 9) diagonals. The
    products with H run over its nonzero entries (the dense sums without their zero terms)."""
    D, M = X.shape[1], MEAS_DIM
    z_hat, y, H = np.empty(M), np.empty(M), np.empty((M, D))
    PHt, St, Z, IKH, B = np.empty((D, M)), np.empty((M, M)), np.empty((M, D)), np.empty((D, D)), np.empty((D, D))
    h_cols, h_rows = np.empty((M, D), dtype=np.int64), np.empty((D, M), dtype=np.int64)
    n_cols, n_rows = np.empty(M, dtype=np.int64), np.empty(D, dtype=np.int64)
    for n in range(len(rows)):
        r = rows[n]
        model = class_model[label[r]]
        d = DIMS[model]
        x, Pr = X[r, :d], P[r, :d, :d]
        H[:, :d] = 0.0
        yaw = _measure(x, model, z_hat, H)
        _nonzeros(H, d, h_cols, n_cols, h_rows, n_rows)
        for m in range(M):
            y[m] = z[n, m] - z_hat[m]
        y[M - 1] = _wrap(y[M - 1])
        for i in range(d):                                   # P H'
            for m in range(M):
                acc = 0.0
                for t in range(n_cols[m]):
                    acc += Pr[i, h_cols[m, t]] * H[m, h_cols[m, t]]
                PHt[i, m] = acc
        for a in range(M):                                   # S' = (H P H' + R)', right-hand side (P H')'
            for b in range(M):
                acc = 0.0
                for t in range(n_cols[b]):
                    acc += H[b, h_cols[b, t]] * PHt[h_cols[b, t], a]
                St[a, b] = acc
            St[a, a] += R[label[r], a]
            for i in range(d):
                Z[a, i] = PHt[i, a]
        _solve_in_place(St, Z[:, :d])                        # K' = S'^-1 (P H')'
        for i in range(d):
            acc = 0.0
            for m in range(M):
                acc += Z[m, i] * y[m]
            x[i] += acc
        x[yaw] = _wrap(x[yaw])
        for i in range(d):                                   # P <- (I - K H) P
            for j in range(d):
                acc = 0.0
                for t in range(n_rows[j]):
                    acc += Z[h_rows[j, t], i] * H[h_rows[j, t], j]
                IKH[i, j] = (1.0 if i == j else 0.0) - acc
        for i in range(d):
            for j in range(d):
                acc = 0.0
                for k in range(d):
                    acc += IKH[i, k] * Pr[k, j]
                B[i, j] = acc
        Pr[:, :] = B[:d, :d]


@njit(cache=True)
def _nonzeros(H, d: int, cols, n_cols, rows, n_rows) -> None:
    """The nonzero entries of H[:, :d]: per row their columns (cols, n_cols), per column their rows (rows,
    n_rows), each in ascending order."""
    n_rows[:d] = 0
    for m in range(H.shape[0]):
        n_cols[m] = 0
        for k in range(d):
            if H[m, k] != 0.0:
                cols[m, n_cols[m]] = k
                n_cols[m] += 1
                rows[k, n_rows[k]] = m
                n_rows[k] += 1


@njit(cache=True)
def output_kernel(X, rows, models, slip):
    """motion.to_output_rows of the states X[rows]: boxes (n, 7) and velocities (n, 2); models (n,) the rows'
    models, slip (n,) their slip angles (motion.bicycle_slip: numpy's tan and arctan, 0 off the bicycle model).
    The same values as the numpy function (elementwise; cos and sin are the C library's in both)."""
    n = len(rows)
    boxes, velocity = np.empty((n, 7)), np.empty((n, 2))
    for k in range(n):
        x, m = X[rows[k]], models[k]
        yaw = x[YAWS[m]]
        for i in range(6):
            boxes[k, i] = x[i]
        boxes[k, 6] = yaw
        if m == CV or m == CA:
            velocity[k, 0], velocity[k, 1] = x[6], x[7]
        else:
            ang = yaw + slip[k]
            velocity[k, 0], velocity[k, 1] = x[6] * np.cos(ang), x[6] * np.sin(ang)
    return boxes, velocity
