"""GAAM: refine mixed 3D detections so their projection agrees with the matched 2D box.

Per box the residuals are [1 - IoU2D(d, P(B)), (B - B0) / sigma]: the Gaussian prior keeps B near its
LiDAR estimate B0 (sigma: position in m, size relative, yaw in rad). All of a tick's mixed detections are solved at once, either by our batched Levenberg-Marquardt
(`lm`: per-box damping, forward-difference Jacobians evaluated for every box together) or by scipy's
trust-region-reflective solver on one problem with a block-diagonal Jacobian sparsity (`trf`, as the paper).
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from .geometry import iou_2d_pairs, iou_3d_pairs
from .projection import project_boxes
from .types import CameraView, Detections3D

STATE_COLUMNS = {"xyz": np.array([0, 1, 2]), "full": np.array([0, 1, 2, 3, 4, 5, 6])}


@dataclass(frozen=True)
class GaamSettings:
    state: str = "xyz"
    integer_projection: bool = False
    max_nfev: int = 60
    max_shift: float = 2.0
    max_rel_size_change: float = 0.3
    prior_sigma_position: float = 0.5
    prior_sigma_size: float = 0.1
    prior_sigma_yaw: float = 0.2
    solver: str = "lm"


class _Problem:
    """Residuals of all mixed boxes of one tick, grouped by their camera."""

    def __init__(self, boxes0, targets, cam_index, cameras, settings: GaamSettings):
        self.b0, self.targets, self.settings = boxes0, targets, settings
        self.cols = STATE_COLUMNS[settings.state]
        self.groups = [(cameras[c], np.flatnonzero(cam_index == c)) for c in np.unique(cam_index)]

    def boxes(self, x: np.ndarray) -> np.ndarray:
        b = self.b0.copy()
        b[:, self.cols] += x.reshape(len(b), len(self.cols))
        return b

    def iou2d(self, b: np.ndarray) -> np.ndarray:
        iou = np.zeros(len(b))
        for cam, idx in self.groups:
            box2d, valid = project_boxes(b[idx], cam.K, cam.world_to_cam, cam.width, cam.height,
                                         self.settings.integer_projection)
            iou[idx] = np.where(valid, iou_2d_pairs(box2d, self.targets[idx]), -1.0)   # -1: residual 2
        return iou

    def prior_scale(self) -> np.ndarray:
        """(K, d) prior standard deviations of the optimised columns."""
        st = self.settings
        sigma = np.empty((len(self.b0), 7))
        sigma[:, :3] = st.prior_sigma_position
        sigma[:, 3:6] = st.prior_sigma_size * self.b0[:, 3:6]
        sigma[:, 6] = st.prior_sigma_yaw
        return sigma[:, self.cols]

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Flat residuals [1 - IoU2D, prior...] per box (for scipy)."""
        x = x.reshape(len(self.b0), len(self.cols))
        return np.concatenate([self.image_residual(x)[:, None], x / self.prior_scale()], axis=1).ravel()

    def image_residual(self, x: np.ndarray) -> np.ndarray:
        return 1.0 - self.iou2d(self.boxes(x))


def refine(mix: Detections3D, box2d: np.ndarray, cam_index: np.ndarray, cameras: tuple[CameraView, ...],
           settings: GaamSettings, stats: Counter) -> Detections3D:
    """Refined copy of `mix`; boxes whose solve fails or diverges keep their original state (counted)."""
    if len(mix) == 0:
        return mix
    prob = _Problem(mix.boxes, np.asarray(box2d, dtype=np.float64), np.asarray(cam_index), cameras, settings)
    k, d = len(mix), len(prob.cols)
    try:
        if settings.solver == "trf":
            x = _solve_trf(prob, k, d, settings.max_nfev)
        else:
            x = _solve_lm(prob, k, d, settings.max_nfev)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError):
        stats["gaam_failed"] += k
        return mix
    refined = prob.boxes(x)
    accept = _accept(prob, refined, settings)
    stats["gaam_refined"] += int(accept.sum())
    stats["gaam_rejected"] += int((~accept).sum())
    boxes = np.where(accept[:, None], refined, mix.boxes)
    return Detections3D(boxes, mix.velocity, mix.score, mix.label)


def _solve_trf(prob: _Problem, k: int, d: int, max_nfev: int) -> np.ndarray:
    sparsity = sp.kron(sp.eye(k, format="csr"), np.ones((1 + d, d)), format="csr")
    sol = least_squares(prob.residuals, np.zeros(k * d), jac_sparsity=sparsity, method="trf",
                        diff_step=1e-6, max_nfev=max_nfev, ftol=1e-6, xtol=1e-6, gtol=1e-8)
    return sol.x


def _solve_lm(prob: _Problem, k: int, d: int, max_nfev: int, step: float = 1e-4) -> np.ndarray:
    """Batched Levenberg-Marquardt: one damped (d, d) normal system per box, all solved together.

    The image residual's Jacobian is a forward difference taken for every box at once (d evaluations);
    the prior's is the constant diagonal 1 / sigma.
    """
    x = np.zeros((k, d))
    inv_sigma = 1.0 / prob.prior_scale()
    r = prob.image_residual(x)
    cost = r * r + ((x * inv_sigma) ** 2).sum(1)
    lam = np.full(k, 1e-3)
    eye = np.eye(d)
    for _ in range(max(1, max_nfev // (d + 1))):
        J = np.empty((k, d))
        for j in range(d):
            xp = x.copy()
            xp[:, j] += step
            J[:, j] = (prob.image_residual(xp) - r) / step
        A = J[:, :, None] * J[:, None, :] + eye * inv_sigma[:, None, :] ** 2
        g = J * r[:, None] + x * inv_sigma ** 2
        delta = -np.linalg.solve(A + lam[:, None, None] * (A * eye), g[..., None])[..., 0]
        x_new = x + delta
        r_new = prob.image_residual(x_new)
        cost_new = r_new * r_new + ((x_new * inv_sigma) ** 2).sum(1)
        better = cost_new < cost
        x[better], r[better], cost[better] = x_new[better], r_new[better], cost_new[better]
        lam = np.where(better, lam / 3.0, lam * 4.0)
        if np.all((np.abs(delta).max(1) < 1e-4) | (lam > 1e6)):
            break
    return x.ravel()


def _accept(prob: _Problem, refined: np.ndarray, settings: GaamSettings) -> np.ndarray:
    """A refinement must be finite, overlap its 2D box without lowering the IoU, and stay within the bounds."""
    b0 = prob.b0
    ok = np.isfinite(refined).all(1)
    ok &= np.linalg.norm(refined[:, :3] - b0[:, :3], axis=1) <= settings.max_shift
    rel = np.abs(refined[:, 3:6] / b0[:, 3:6] - 1.0).max(axis=1)
    ok &= rel <= settings.max_rel_size_change
    safe = np.where(ok[:, None], refined, b0)
    iou = prob.iou2d(safe)
    ok &= (iou > 0) & (iou >= prob.iou2d(b0) - 1e-12)     # an invalid or disjoint projection is no evidence
    return ok
