"""Vectorised motion models CV, CA, CTRV, CTRA and BICYCLE (Poly-MOT / Fusion-Poly style).

Every function handles N tracks of one model at once: states X (N, d), dt scalar or (N,). The tracker steps
and updates its tracks with the compiled motion_kernels.py; `predict` and `measure` are their reference.
The measurement of every model is z = [x, y, z, w, l, h, vx, vy, yaw] (MEAS_DIM = 9).

State layouts:
  CV      [x, y, z, w, l, h, vx, vy, vz, yaw]                 (vz is reset to 0 by every step)
  CA      [x, y, z, w, l, h, vx, vy, vz, ax, ay, az, yaw]      (constant acceleration in 3-D)
  CTRV    [x, y, z, w, l, h, v, yaw, omega]
  CTRA    [x, y, z, w, l, h, v, a, yaw, omega]
  BICYCLE [x, y, z, w, l, h, v, a, yaw, sigma]                 (sigma: steering angle)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from fusion_poly_ros.core.kalman import kf_predict_cov, kf_update, wrap_angle
from fusion_poly_ros.core.types import CLASSES

__all__ = [
    "MODELS", "STATE_DIM", "MEAS_DIM", "YAW_INDEX", "OMEGA_EPS", "BETA_EPS",
    "init_state", "init_rows", "predict", "measure", "to_output", "to_output_rows", "bicycle_slip", "noise",
    "kf_predict_cov", "kf_update", "wrap_angle",
]

MEAS_DIM = 9
OMEGA_EPS = 1e-3    # CTRV/CTRA: |omega| < OMEGA_EPS takes the straight-line branch
BETA_EPS = 1e-3     # BICYCLE: |beta| <= BETA_EPS takes the straight-line branch
REAR_RATIO = 0.4    # l_r = l_f = 0.4 * l  (wheel-base ratio 0.8, front ratio 0.5)
SLIP_RATIO = 0.5    # beta = atan(l_r / (l_f + l_r) * tan(sigma))

# Per-class factors of the official tables (§7.5 / §12.2 of the reference).
_Q_FACTOR = {"bicycle": 0.81, "bus": 0.49, "car": 0.49, "motorcycle": 0.25,
             "pedestrian": 0.36, "trailer": 0.04, "truck": 0.49}
_R_FACTOR = {"bicycle": 1.0, "bus": 1.0, "car": 1.0, "motorcycle": 1.0,
             "pedestrian": 1.0, "trailer": 0.001, "truck": 1.0}
_P0_SPEED = {"bicycle": 10000.0, "bus": 1000.0, "car": 1000.0, "motorcycle": 1000.0,
             "pedestrian": 1000.0, "trailer": 1000.0, "truck": 1000.0}
_R_PATTERN = np.array([1, 1, 1, 1, 1, 1, 2, 2, 0.5], dtype=np.float64)
_BOX6 = np.ones(6)


@dataclass(frozen=True)
class _Model:
    dim: int
    yaw: int
    init: Callable[[np.ndarray, np.ndarray], np.ndarray]
    step: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
    measure: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    velocity: Callable[[np.ndarray], np.ndarray]
    q_pattern: np.ndarray
    p0: Callable[[str], np.ndarray]


def _eye(n: int, d: int) -> np.ndarray:
    return np.broadcast_to(np.eye(d), (n, d, d)).copy()


# ---------------------------------------------------------------- linear models (CV, CA)

def _cv_init(boxes: np.ndarray, vel: np.ndarray) -> np.ndarray:
    n = len(boxes)
    return np.column_stack([boxes[:, :6], vel, np.zeros(n), wrap_angle(boxes[:, 6])])


def _cv_step(X: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    F = _eye(len(X), 10)
    F[:, 0, 6] = dt
    F[:, 1, 7] = dt
    F[:, 8, 8] = 0.0
    return np.einsum("nij,nj->ni", F, X), F


def _ca_init(boxes: np.ndarray, vel: np.ndarray) -> np.ndarray:
    n = len(boxes)
    return np.column_stack([boxes[:, :6], vel, np.zeros((n, 4)), wrap_angle(boxes[:, 6])])


def _ca_step(X: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    F = _eye(len(X), 13)
    pos, vel, acc = [0, 1, 2], [6, 7, 8], [9, 10, 11]
    F[:, pos, vel] = dt[:, None]
    F[:, pos, acc] = 0.5 * dt[:, None] ** 2
    F[:, vel, acc] = dt[:, None]
    return np.einsum("nij,nj->ni", F, X), F


def _selection_measure(rows: list[int], d: int) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    sel = np.zeros((MEAS_DIM, d))
    sel[np.arange(MEAS_DIM), rows] = 1.0

    def measure(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return X[:, rows], np.broadcast_to(sel, (len(X), MEAS_DIM, d)).copy()

    return measure


# ---------------------------------------------------------------- heading models (CTRV, CTRA, BICYCLE)

def _heading_init(boxes: np.ndarray, vel: np.ndarray, with_accel: bool) -> np.ndarray:
    n = len(boxes)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    extra = [np.zeros(n)] if with_accel else []
    return np.column_stack([boxes[:, :6], speed, *extra, wrap_angle(boxes[:, 6]), np.zeros(n)])


def _heading_measure(X: np.ndarray, v_idx: int, yaw_idx: int, slip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """z = [x..h, v cos(yaw+slip), v sin(yaw+slip), yaw]; d/d(slip) is not modelled (as in the reference)."""
    n, d = X.shape
    v, yaw = X[:, v_idx], X[:, yaw_idx]
    c, s = np.cos(yaw + slip), np.sin(yaw + slip)
    z = np.column_stack([X[:, :6], v * c, v * s, yaw])
    H = np.zeros((n, MEAS_DIM, d))
    idx = np.arange(6)
    H[:, idx, idx] = 1.0
    H[:, 6, v_idx], H[:, 6, yaw_idx] = c, -v * s
    H[:, 7, v_idx], H[:, 7, yaw_idx] = s, v * c
    H[:, 8, yaw_idx] = 1.0
    return z, H


def _ctrv_step(X: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v, th, om = X[:, 6], X[:, 7], X[:, 8]
    straight = np.abs(om) < OMEGA_EPS
    w = np.where(straight, 1.0, om)
    th1 = th + om * dt
    s0, c0, s1, c1 = np.sin(th), np.cos(th), np.sin(th1), np.cos(th1)
    Xp = X.copy()
    Xp[:, 0] += np.where(straight, v * dt * c0, v / w * (s1 - s0))
    Xp[:, 1] += np.where(straight, v * dt * s0, v / w * (c0 - c1))
    Xp[:, 7] = wrap_angle(th1)
    F = _eye(len(X), 9)
    F[:, 0, 6] = np.where(straight, dt * c0, (s1 - s0) / w)
    F[:, 0, 7] = np.where(straight, -v * dt * s0, v / w * (c1 - c0))
    F[:, 0, 8] = np.where(straight, 0.0, v / w**2 * (s0 - s1) + v * dt / w * c1)
    F[:, 1, 6] = np.where(straight, dt * s0, (c0 - c1) / w)
    F[:, 1, 7] = np.where(straight, v * dt * c0, v / w * (s1 - s0))
    F[:, 1, 8] = np.where(straight, 0.0, v / w**2 * (c1 - c0) + v * dt / w * s1)
    F[:, 7, 8] = dt
    return Xp, F


def _ctra_step(X: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v, a, th, om = X[:, 6], X[:, 7], X[:, 8], X[:, 9]
    straight = np.abs(om) < OMEGA_EPS
    w = np.where(straight, 1.0, om)
    th1 = th + om * dt
    v1 = v + a * dt
    s0, c0, s1, c1 = np.sin(th), np.cos(th), np.sin(th1), np.cos(th1)
    dist = v * dt + 0.5 * a * dt**2
    # turning branch: closed-form integral of (v + a t) (cos, sin)(th + om t) over [0, dt]
    tx = (v1 * s1 - v * s0) / w + a * (c1 - c0) / w**2
    ty = (v * c0 - v1 * c1) / w + a * (s1 - s0) / w**2
    Xp = X.copy()
    Xp[:, 0] += np.where(straight, dist * c0, tx)
    Xp[:, 1] += np.where(straight, dist * s0, ty)
    Xp[:, 6] = v1
    Xp[:, 8] = wrap_angle(th1)
    F = _eye(len(X), 10)
    F[:, 0, 6] = np.where(straight, dt * c0, (s1 - s0) / w)
    F[:, 0, 7] = np.where(straight, 0.5 * dt**2 * c0, dt * s1 / w + (c1 - c0) / w**2)
    F[:, 0, 8] = np.where(straight, -dist * s0, -ty)
    F[:, 0, 9] = np.where(straight, 0.0, v1 * c1 * dt / w - (v1 * s1 - v * s0) / w**2
                          - a * s1 * dt / w**2 - 2.0 * a * (c1 - c0) / w**3)
    F[:, 1, 6] = np.where(straight, dt * s0, (c0 - c1) / w)
    F[:, 1, 7] = np.where(straight, 0.5 * dt**2 * s0, -dt * c1 / w + (s1 - s0) / w**2)
    F[:, 1, 8] = np.where(straight, dist * c0, tx)
    F[:, 1, 9] = np.where(straight, 0.0, v1 * s1 * dt / w - (v * c0 - v1 * c1) / w**2
                          + a * c1 * dt / w**2 - 2.0 * a * (s1 - s0) / w**3)
    F[:, 6, 7] = dt
    F[:, 8, 9] = dt
    return Xp, F


def _slip(X: np.ndarray) -> np.ndarray:
    return np.arctan(SLIP_RATIO * np.tan(X[:, 9]))


def _bicycle_step(X: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bicycle model; derivatives with respect to l and sigma are not modelled (as in the reference)."""
    v, a, th = X[:, 6], X[:, 7], X[:, 8]
    beta = _slip(X)
    straight = np.abs(beta) <= BETA_EPS
    sb = np.where(straight, 1.0, np.sin(beta))
    lr = np.where(straight, 1.0, REAR_RATIO * X[:, 4])
    th1 = np.where(straight, th, th + v / lr * sb * dt)
    s, c = np.sin(th), np.cos(th)
    s0, c0, s1, c1 = np.sin(th + beta), np.cos(th + beta), np.sin(th1 + beta), np.cos(th1 + beta)
    dist = v * dt + 0.5 * a * dt**2
    Xp = X.copy()
    Xp[:, 0] += np.where(straight, dist * c, lr * (s1 - s0) / sb)
    Xp[:, 1] += np.where(straight, dist * s, -lr * (c1 - c0) / sb)
    Xp[:, 6] = np.where(straight, v + a * dt, v)
    Xp[:, 7] = np.where(straight, a, 0.0)
    Xp[:, 8] = wrap_angle(th1)
    F = _eye(len(X), 10)
    F[:, 0, 6] = np.where(straight, dt * c, dt * c1)
    F[:, 0, 7] = np.where(straight, 0.5 * dt**2 * c, 0.0)
    F[:, 0, 8] = np.where(straight, -dist * s, lr * (c1 - c0) / sb)
    F[:, 1, 6] = np.where(straight, dt * s, dt * s1)
    F[:, 1, 7] = np.where(straight, 0.5 * dt**2 * s, 0.0)
    F[:, 1, 8] = np.where(straight, dist * c, lr * (s1 - s0) / sb)
    F[:, 6, 7] = np.where(straight, dt, 0.0)
    F[:, 7, 7] = np.where(straight, 1.0, 0.0)
    F[:, 8, 6] = np.where(straight, 0.0, dt * sb / lr)
    return Xp, F


def _heading_velocity(X: np.ndarray, v_idx: int, yaw_idx: int, slip) -> np.ndarray:
    ang = X[:, yaw_idx] + slip
    return X[:, v_idx, None] * np.column_stack([np.cos(ang), np.sin(ang)])


# ---------------------------------------------------------------- registry

def _p0_ctrv(cls: str) -> np.ndarray:
    return np.r_[4.0 * _BOX6, _P0_SPEED[cls], 1.0, 0.1]


def _p0_ctra(cls: str) -> np.ndarray:
    return np.r_[4.0 * _BOX6, _P0_SPEED[cls], 10.0, 1.0, 0.1]


def _p0_bicycle(cls: str) -> np.ndarray:
    return np.r_[10.0 * _BOX6, _P0_SPEED[cls], 10.0, 10.0, 10.0]


_MODELS: dict[str, _Model] = {
    "CV": _Model(
        10, 9, _cv_init, _cv_step, _selection_measure([0, 1, 2, 3, 4, 5, 6, 7, 9], 10),
        lambda X: X[:, 6:8].copy(), np.r_[_BOX6, 2, 2, 1, 0.5], lambda cls: np.full(10, 0.01)),
    "CA": _Model(
        13, 12, _ca_init, _ca_step, _selection_measure([0, 1, 2, 3, 4, 5, 6, 7, 12], 13),
        lambda X: X[:, 6:8].copy(), np.r_[_BOX6, 2, 2, 1, 1, 1, 1, 0.5], lambda cls: np.full(13, 0.01)),
    "CTRV": _Model(
        9, 7, lambda b, v: _heading_init(b, v, False), _ctrv_step,
        lambda X: _heading_measure(X, 6, 7, 0.0), lambda X: _heading_velocity(X, 6, 7, 0.0),
        np.r_[_BOX6, 2, 0.5, 1], _p0_ctrv),
    "CTRA": _Model(
        10, 8, lambda b, v: _heading_init(b, v, True), _ctra_step,
        lambda X: _heading_measure(X, 6, 8, 0.0), lambda X: _heading_velocity(X, 6, 8, 0.0),
        np.r_[_BOX6, 2, 1, 0.5, 1], _p0_ctra),
    "BICYCLE": _Model(
        10, 8, lambda b, v: _heading_init(b, v, True), _bicycle_step,
        lambda X: _heading_measure(X, 6, 8, _slip(X)), lambda X: _heading_velocity(X, 6, 8, _slip(X)),
        np.r_[_BOX6, 2, 1, 0.5, 1], _p0_bicycle),
}

MODELS: tuple[str, ...] = tuple(_MODELS)
STATE_DIM: dict[str, int] = {name: m.dim for name, m in _MODELS.items()}
YAW_INDEX: dict[str, int] = {name: m.yaw for name, m in _MODELS.items()}
_YAW_COLUMNS = np.array([m.yaw for m in _MODELS.values()])
_LINEAR = np.isin(MODELS, ("CV", "CA"))
_BICYCLE = MODELS.index("BICYCLE")


def _model(model: str) -> _Model:
    try:
        return _MODELS[model]
    except KeyError:
        raise ValueError(f"unknown motion model {model!r}; expected one of {MODELS}") from None


def _states(model: str, X) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    d = STATE_DIM[model]
    if X.ndim != 2 or X.shape[1] != d:
        raise ValueError(f"X: {model} states must have shape (N, {d}), got {X.shape}")
    return X


def _time_steps(dt, n: int) -> np.ndarray:
    dt = np.asarray(dt, dtype=np.float64)
    if dt.ndim == 0:
        dt = np.full(n, float(dt))
    if dt.shape != (n,):
        raise ValueError(f"dt: expected a scalar or shape ({n},), got {dt.shape}")
    if not np.all(np.isfinite(dt)):
        raise ValueError("dt: time steps must be finite")
    return dt


# ---------------------------------------------------------------- public API

def init_state(model: str, boxes: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """Initial states (N, d) from boxes (N, 7) [x, y, z, w, l, h, yaw] and velocities (N, 2)."""
    m = _model(model)
    boxes = np.asarray(boxes, dtype=np.float64)
    velocity = np.asarray(velocity, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 7:
        raise ValueError(f"boxes: expected shape (N, 7), got {boxes.shape}")
    if velocity.shape != (len(boxes), 2):
        raise ValueError(f"velocity: expected shape ({len(boxes)}, 2), got {velocity.shape}")
    return m.init(boxes, velocity)


def init_rows(models: np.ndarray, boxes: np.ndarray, velocity: np.ndarray, width: int) -> np.ndarray:
    """`init_state` of rows of different models: models (N,) indices into MODELS, states (N, width) padded with
    zeros past each model's dimension (width at least the largest). The same values as `init_state` per model:
    the box, the velocity (CV, CA) or the speed (heading models), the wrapped yaw; zeros elsewhere."""
    models, boxes = np.asarray(models), np.asarray(boxes, dtype=np.float64)
    velocity = np.asarray(velocity, dtype=np.float64)
    X = np.zeros((len(boxes), width))
    X[:, :6] = boxes[:, :6]
    linear = _LINEAR[models]
    X[linear, 6:8] = velocity[linear]
    heading = velocity[~linear]
    X[~linear, 6] = np.hypot(heading[:, 0], heading[:, 1])
    X[np.arange(len(boxes)), _YAW_COLUMNS[models]] = wrap_angle(boxes[:, 6])
    return X


def predict(model: str, X: np.ndarray, dt) -> tuple[np.ndarray, np.ndarray]:
    """Propagate states by dt (scalar or (N,)); returns (X_pred with yaw in [-pi, pi), Jacobian F (N, d, d))."""
    m = _model(model)
    X = _states(model, X)
    return m.step(X, _time_steps(dt, len(X)))


def measure(model: str, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Predicted measurements z_hat (N, 9) = [x, y, z, w, l, h, vx, vy, yaw] and Jacobians H (N, 9, d)."""
    m = _model(model)
    return m.measure(_states(model, X))


def to_output(model: str, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (N, 7) [x, y, z, w, l, h, yaw] and world-frame velocities (N, 2) of the states."""
    m = _model(model)
    X = _states(model, X)
    return np.column_stack([X[:, :6], X[:, m.yaw]]), m.velocity(X)


def to_output_rows(models: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`to_output` of rows of different models: models (N,) indices into MODELS, X (N, D) states padded to
    any D at least their model's dimension. The same values as `to_output` per model."""
    models, X = np.asarray(models), np.asarray(X, dtype=np.float64)
    yaw = X[np.arange(len(X)), _YAW_COLUMNS[models]]
    ang = yaw + bicycle_slip(models, X)
    heading = X[:, 6, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    return np.column_stack([X[:, :6], yaw]), np.where(_LINEAR[models, None], X[:, 6:8], heading)


def bicycle_slip(models: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(N,) the slip angle of the bicycle rows of X (N, D) (models (N,) indices into MODELS), 0 elsewhere."""
    slip = np.zeros(len(X))
    bicycle = models == _BICYCLE
    if bicycle.any():
        slip[bicycle] = _slip(X[bicycle])
    return slip


def noise(model: str, class_name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Diagonals (Q (d,), R (9,), P0 (d,)) of the official constant noise tables for this class."""
    m = _model(model)
    if class_name not in CLASSES:
        raise ValueError(f"unknown class {class_name!r}; expected one of {CLASSES}")
    return _Q_FACTOR[class_name] * m.q_pattern, _R_FACTOR[class_name] * _R_PATTERN, m.p0(class_name)
