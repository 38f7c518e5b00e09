"""Image-plane EKF update of tracks from their matched 2D detections (camera-only evidence moves the state).

Measurement: the detection's bounds z = [x1, y1, x2, y2]. Prediction h(X): the bounds of hull(corners) ∩ image
of the track's box at the camera's own stamp (centre moved by the track velocity times t_cam - t_tick), with
GAAM's analytic clipped-bounds derivative for the Jacobian. A bound on the image border, in the detection or in
the prediction, carries no information about the object and is left out (where the border cuts both bounds of
an axis, that axis is not measured), as is a bound the border clip puts at a crossing of a box edge. Noise per bound: std = pixel_std + relative_std[class] * extent (the
detection's width for x bounds, its height for y bounds), i.e. the 2D detector's pixel noise together with
the track's own size error, both growing with the box.

Only position and velocity-like columns take the gain: size, yaw and turn rate keep their values (a consider
or Schmidt update: the bounds' derivatives by size and yaw put their uncertainty into the innovation
covariance), and P follows the Joseph form.
Rows whose squared Mahalanobis distance exceeds the chi-square quantile of their number of measured bounds
are gated out.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from . import motion
from .gaam import clipped_bounds
from .geometry import corners
from .kernels import image_ekf_kernel
from .projection import camera_arrays
from .types import CameraView

_COORD = np.array([0, 1, 0, 1])                       # u or v of each bound x1, y1, x2, y2
# state columns a camera update may change, per motion model (position, then velocity / acceleration)
FREE_COLUMNS: dict[str, np.ndarray] = {
    "CV": np.array([0, 1, 2, 6, 7, 8]),
    "CA": np.array([0, 1, 2, 6, 7, 8, 9, 10, 11]),
    "CTRV": np.array([0, 1, 2, 6]),
    "CTRA": np.array([0, 1, 2, 6, 7]),
    "BICYCLE": np.array([0, 1, 2, 6, 7]),
}
# FREE_COLUMNS as a mask of the state columns, per motion model
_FREE_MASK = {model: np.isin(np.arange(motion.STATE_DIM[model]), free) for model, free in FREE_COLUMNS.items()}
# speed column of the heading models (the velocity is speed times (cos yaw, sin yaw))
_SPEED = {"CTRV": 6, "CTRA": 6, "BICYCLE": 6}


@dataclass(frozen=True)
class CameraUpdateSettings:
    """Noise and gate of the image-plane update."""

    pixel_std: float                # px, the detector's noise floor per bound
    relative_std: np.ndarray        # (classes,) per-bound std as a fraction of the box extent
    gate_probability: float         # chi-square quantile of the Mahalanobis gate
    border_margin: float = 1.0      # px: a bound this close to the image border is not measured


@dataclass(frozen=True)
class RowViews:
    """Per track row, the camera it is updated from: intrinsics, world -> camera, image size, and dt = the
    camera's stamp - the stamp of the states (one tick's matches in many cameras are updated in one batch)."""

    K: np.ndarray                   # (n, 3, 3)
    world_to_cam: np.ndarray        # (n, 4, 4)
    size: np.ndarray                # (n, 2) width, height in px
    dt: np.ndarray                  # (n,) s

    @classmethod
    def of(cls, cam: CameraView, n: int, dt: float) -> "RowViews":
        """n rows all seen by `cam`."""
        return cls(np.broadcast_to(np.asarray(cam.K, dtype=np.float64), (n, 3, 3)),
                   np.broadcast_to(np.asarray(cam.world_to_cam, dtype=np.float64), (n, 4, 4)),
                   np.broadcast_to(np.array([cam.width, cam.height], dtype=np.float64), (n, 2)), np.full(n, dt))

    @classmethod
    def stack(cls, cameras: tuple[CameraView, ...], index: np.ndarray, dt: np.ndarray) -> "RowViews":
        """Row i seen by cameras[index[i]], dt[i] after the states."""
        K, T, size = camera_arrays(cameras)
        return cls(K[index], T[index], size[index], np.asarray(dt, dtype=np.float64))

    def subset(self, rows) -> "RowViews":
        """The views of `rows` (an index or a mask)."""
        return RowViews(self.K[rows], self.world_to_cam[rows], self.size[rows], self.dt[rows])


@lru_cache(maxsize=8)
def _gate_table(probability: float) -> np.ndarray:
    """Chi-square quantiles for 0..4 measured bounds (0 is never used: such rows are unmeasured). Computed from
    the closed-form CDFs, since scipy.special / scipy.stats cost the node's start 0.3 / 1.4 s."""
    return np.array([np.inf] + [chi2_quantile(probability, k) for k in range(1, 5)])


def chi2_tails(x: float, dof: int) -> tuple[float, float]:
    """Chi-square CDF and survival function for 1 to 4 degrees of freedom (closed forms with erf and exp;
    each tail computed directly, so neither loses digits to 1 - the other)."""
    half = 0.5 * x
    if dof in (1, 3):
        root = math.sqrt(half)
        extra = math.sqrt(4 * half / math.pi) * math.exp(-half) if dof == 3 else 0.0
        return math.erf(root) - extra, math.erfc(root) + extra
    if dof in (2, 4):
        extra = half * math.exp(-half) if dof == 4 else 0.0
        return -math.expm1(-half) - extra, math.exp(-half) + extra
    raise ValueError(f"chi2_tails: {dof} degrees of freedom (1 to 4 supported)")


def chi2_quantile(p: float, dof: int) -> float:
    """x with CDF(x) = p, by bisection to the last bit on the smaller tail (0 for p <= 0, inf for p >= 1)."""
    if p <= 0.0:
        return 0.0
    if p >= 1.0:
        return math.inf
    upper = p > 0.5
    target = 1.0 - p if upper else p

    def below(x: float) -> bool:                      # is x below the quantile?
        cdf, sf = chi2_tails(x, dof)
        return sf > target if upper else cdf < target

    lo, hi = 0.0, 8.0
    while below(hi) and hi < 1e4:
        lo, hi = hi, 2 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        lo, hi = (mid, hi) if below(mid) else (lo, mid)
    return hi


@dataclass
class UpdateResult:
    X: np.ndarray                   # (n, d) posterior states (rows not updated are unchanged)
    P: np.ndarray                   # (n, d, d)
    updated: np.ndarray             # (n,) bool: the update was applied
    gated: np.ndarray               # (n,) bool: measured but outside the gate
    unmeasured: np.ndarray          # (n,) bool: not projectable, or every bound on the border


def predicted_bounds(model: str, X: np.ndarray, cam: CameraView, dt: float) -> tuple[np.ndarray, np.ndarray,
                                                                                     np.ndarray]:
    """`predicted_bounds_rows` for n tracks all seen by `cam`, dt after the states."""
    return predicted_bounds_rows(model, X, RowViews.of(cam, len(X), dt))


def predicted_bounds_rows(model: str | np.ndarray, X: np.ndarray, views: RowViews) -> tuple[np.ndarray, np.ndarray,
                                                                                         np.ndarray]:
    """Image bounds (n, 4) of the tracks' boxes at their cameras' stamps (row i in views row i, views.dt after
    the state), which of them are measurable (n, 4: valid, and attained at a box corner inside the image rather
    than at a crossing of the border), and their Jacobians d bounds / d state (n, 4, d): position and velocity
    from GAAM's clipped-bounds derivative, size and yaw (for the innovation covariance only) from the bound's
    corner. `model`: the motion model of every row, or one per row (n,) with X padded to the largest state."""
    terms = _model_terms(model, X, views.dt)
    bounds = box_bounds_rows(terms.boxes, terms.vel, views)
    return bounds.box, bounds.ok, _state_jacobian(bounds, terms)


class _ModelTerms(NamedTuple):
    """What the update needs of each row's motion model."""

    boxes: np.ndarray               # (n, 7) the states' boxes
    vel: np.ndarray                 # (n, 2) and velocities
    centre: np.ndarray              # (n, 3, d) d box centre at the camera stamp / d state
    yaw: np.ndarray                 # (n,) state column of yaw
    free: np.ndarray                # (n, d) bool: FREE_COLUMNS


def _model_terms(model: str | np.ndarray, X: np.ndarray, dt: np.ndarray) -> _ModelTerms:
    """`_ModelTerms` of states X (n, d) of `model` (one name, or one per row), dt (n,) before the camera."""
    n, d = X.shape
    models = np.broadcast_to(np.asarray(model), (n,))
    out = _ModelTerms(np.zeros((n, 7)), np.zeros((n, 2)), np.zeros((n, 3, d)), np.zeros(n, np.int64),
                      np.zeros((n, d), dtype=bool))
    for name in np.unique(models):
        sel, k = np.flatnonzero(models == name), motion.STATE_DIM[str(name)]
        out.boxes[sel], out.vel[sel] = motion.to_output(str(name), X[sel, :k])
        out.centre[sel, :, :k] = _centre_jacobian(str(name), X[sel, :k], dt[sel])
        out.yaw[sel] = motion.YAW_INDEX[str(name)]
        out.free[sel, :k] = _FREE_MASK[str(name)]
    return out


class Bounds(NamedTuple):
    """Image bounds of boxes in their rows' cameras and their derivatives (`box_bounds_rows`)."""

    box: np.ndarray                 # (n, 4) x1, y1, x2, y2
    ok: np.ndarray                  # (n, 4) bool: measurable
    dcentre: np.ndarray             # (n, 4, 3) d bound / d box centre (0 where not ok)
    dshape: np.ndarray              # (n, 4, 4) d bound / d (w, l, h, yaw) (0 where not ok)

    def subset(self, rows) -> "Bounds":
        """The bounds of `rows` (an index or a mask)."""
        return Bounds(*(a[rows] for a in self))


def box_bounds_rows(boxes: np.ndarray, vel: np.ndarray, views: RowViews) -> Bounds:
    """`predicted_bounds_rows`' geometry for boxes (n, 7) moving at velocities vel (n, 2), whatever their motion
    model: the bounds, their measurability and their derivatives by the box centre and by its shape."""
    n = len(boxes)
    centre = boxes[:, :3].copy()
    centre[:, :2] += vel * views.dt[:, None]
    K, T = views.K, views.world_to_cam
    pinhole = np.all(K[:, 2] == [0.0, 0.0, 1.0], axis=1)
    if n == 0 or not pinhole.all():
        out = Bounds(np.full((n, 4), -1.0), np.zeros((n, 4), dtype=bool), np.zeros((n, 4, 3)), np.zeros((n, 4, 4)))
        if n and pinhole.any():
            for whole, part in zip(out, box_bounds_rows(boxes[pinhole], vel[pinhole], views.subset(pinhole))):
                whole[pinhole] = part
        return out
    KR = K @ T[:, :3, :3]                                                        # (n, 3, 3)
    local = corners(boxes) - boxes[:, None, :3]                                  # (n, 8, 3)
    offset = np.einsum("nij,nj->ni", KR, centre) + np.einsum("nij,nj->ni", K, T[:, :3, 3])
    pix = offset[:, :, None] + KR @ np.swapaxes(local, 1, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        box, valid, dcentre = clipped_bounds(pix, KR, views.size, np.ones(n, dtype=bool))
        uv = pix[:, :2] / pix[:, 2:3]
    at = np.concatenate([uv.argmin(axis=2), uv.argmax(axis=2)], axis=1)          # (n, 4) extreme corners
    corner_value = uv[np.arange(n)[:, None], _COORD, at]
    ok = valid[:, None] & (np.abs(box - corner_value) <= 1e-6 * (1.0 + np.abs(box)))
    ok &= np.isfinite(box) & np.isfinite(dcentre).all(axis=2)
    dcentre = np.where(ok[..., None], dcentre, 0.0)
    moves = _corner_moves(boxes, local[np.arange(n)[:, None], at])              # (n, 4, 3, 4): w, l, h, yaw
    return Bounds(box, ok, dcentre, np.einsum("nbk,nbkp->nbp", dcentre, moves))


def _state_jacobian(bounds: Bounds, terms: _ModelTerms) -> np.ndarray:
    """d bounds / d state (n, 4, d) of states whose boxes have `bounds`."""
    H = bounds.dcentre @ terms.centre
    H[:, :, 3:6] += bounds.dshape[..., :3]
    H[np.arange(len(H)), :, terms.yaw] += bounds.dshape[..., 3]
    return H


def _corner_moves(boxes: np.ndarray, local: np.ndarray) -> np.ndarray:
    """d corner / d (w, l, h, yaw), (n, k, 3, 4), of k corners of each box from their offsets `local` (n, k, 3)."""
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    axes = np.zeros((len(boxes), 3, 3))                                          # box y (w), x (l), z (h) axes
    axes[:, 0, :2] = np.stack([-s, c], axis=1)
    axes[:, 1, :2] = np.stack([c, s], axis=1)
    axes[:, 2, 2] = 1.0
    along = np.einsum("nkj,naj->nka", local, axes) / boxes[:, None, 3:6]       # (n, k, 3) offset / size
    out = np.zeros(local.shape + (4,))
    out[..., :3] = np.einsum("nka,naj->nkja", along, axes)
    out[..., 0, 3], out[..., 1, 3] = -local[..., 1], local[..., 0]               # z x offset
    return out


def _centre_jacobian(model: str, X: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """d (box centre at the camera stamp) / d state, (n, 3, d); dt (n,)."""
    n, d = X.shape
    J = np.zeros((n, 3, d))
    J[:, [0, 1, 2], [0, 1, 2]] = 1.0
    if model in _SPEED:
        v, yaw = X[:, _SPEED[model]], X[:, motion.YAW_INDEX[model]]
        c, s = np.cos(yaw), np.sin(yaw)
        J[:, 0, _SPEED[model]], J[:, 1, _SPEED[model]] = c * dt, s * dt
        J[:, 0, motion.YAW_INDEX[model]], J[:, 1, motion.YAW_INDEX[model]] = -v * s * dt, v * c * dt
    else:
        J[:, 0, 6] = J[:, 1, 7] = dt
    return J


def bound_noise(det: np.ndarray, label: np.ndarray, settings: CameraUpdateSettings) -> np.ndarray:
    """(n, 4) measurement variances of the detection bounds."""
    extent = np.abs(det[:, 2:] - det[:, :2])[:, [0, 1, 0, 1]]
    std = settings.pixel_std + settings.relative_std[label][:, None] * extent
    return std * std


def measured_bounds(pred: np.ndarray, det: np.ndarray, cam: CameraView | np.ndarray, margin: float) -> np.ndarray:
    """(n, 4) bool: bounds that lie off the image border both in the prediction and in the detection; `cam` is
    the camera or the (n, 2) image sizes of the rows."""
    size = np.array([[cam.width, cam.height]], dtype=np.float64) if isinstance(cam, CameraView) else cam
    limit = np.concatenate([size, size], axis=1)
    off = lambda b: (b > margin) & (b < limit - margin)               # noqa: E731
    return off(pred) & off(det)


def image_update(model: str, X: np.ndarray, P: np.ndarray, label: np.ndarray, det: np.ndarray, cam: CameraView,
                 dt: float, settings: CameraUpdateSettings) -> UpdateResult:
    """One gated image-plane update of n tracks of one motion model, each by its matched box `det` (n, 4) in
    camera `cam`; dt = cam.stamp - the stamp of the states."""
    return image_update_rows(model, X, P, label, det, RowViews.of(cam, len(X), dt), settings)


def image_update_rows(model: str | np.ndarray, X: np.ndarray, P: np.ndarray, label: np.ndarray, det: np.ndarray,
                      views: RowViews, settings: CameraUpdateSettings) -> UpdateResult:
    """`image_update` with each row in its own camera (views row i), all rows in one batch; `model`: one motion
    model for every row, or one per row (n,) with X (n, d) and P (n, d, d) zero beyond each row's state."""
    terms = _model_terms(model, X, views.dt)
    bounds = box_bounds_rows(terms.boxes, terms.vel, views)
    use = measured_bounds(bounds.box, det, views.size, settings.border_margin) & bounds.ok
    count = use.sum(axis=1)
    unmeasured = count == 0
    X_post, P_post, ok = image_ekf_kernel(
        np.ascontiguousarray(X, dtype=np.float64), np.ascontiguousarray(P, dtype=np.float64),
        np.where(use[..., None], _state_jacobian(bounds, terms), 0.0), np.where(use, det - bounds.box, 0.0),
        np.where(use, bound_noise(det, label, settings), 1.0), count, _gate_table(settings.gate_probability),
        terms.free)
    return UpdateResult(X_post, P_post, ok, ~unmeasured & ~ok, unmeasured)
