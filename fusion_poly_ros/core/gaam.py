"""GAAM: refine mixed 3D detections so their projection agrees with the matched 2D box.

Per box the residuals are [1 - IoU2D(d, P(B)), (B - B0) / sigma]: the Gaussian prior keeps B near its
LiDAR estimate B0 (sigma: position in m, size relative, yaw in rad). All of a tick's mixed detections are
solved at once, either by our batched Levenberg-Marquardt (`lm`: per-box damping and stopping; image
Jacobians analytic for the centre-only state, also where the image border clips the box, and forward
differences otherwise) or by scipy's trust-region-reflective solver on one problem with a block-diagonal
Jacobian sparsity (`trf`, as the paper). Every box is projected into its own camera, all boxes in one
vectorised pass.
"""
from __future__ import annotations

from collections import Counter

import numpy as np

from .config import GaamSettings
from .geometry import corners, iou_2d_pairs
from .kernels import clipped_bounds_kernel, gaam_lm_kernel, iou_gradient_kernel
from .projection import BOX_EDGES, camera_arrays, project_boxes_multi
from .types import CameraView, Detections3D

STATE_COLUMNS = {"xyz": np.array([0, 1, 2]), "full": np.array([0, 1, 2, 3, 4, 5, 6])}


class _Problem:
    """Residuals of all mixed boxes of one tick; every box is projected into its own camera."""

    def __init__(self, boxes0, targets, cam_index, cameras, settings: GaamSettings, integer_pixels: bool):
        self.b0, self.targets, self.settings, self.integer_pixels = boxes0, targets, settings, integer_pixels
        self.cols = STATE_COLUMNS[settings.state]
        K, T, size = camera_arrays(cameras)
        self.K, self.T, self.size = K[cam_index], T[cam_index], size[cam_index]
        # centre-only states with exact bounds: the corners move rigidly and the image Jacobian is analytic
        self.analytic = (settings.state == "xyz" and not integer_pixels
                         and bool(np.all(self.K[:, 2] == [0.0, 0.0, 1.0])))
        if self.analytic:
            R, t = self.T[:, :3, :3], self.T[:, :3, 3]
            self.KR = self.K @ R                                                       # (K, 3, 3)
            self.base = np.einsum("nij,nj->ni", self.KR, boxes0[:, :3]) + np.einsum("nij,nj->ni", self.K, t)
            local = corners(boxes0) - boxes0[:, None, :3]                              # (K, 8, 3)
            self.corner_pix = self.KR @ np.swapaxes(local, 1, 2)                       # (K, 3, 8)
            self.target_area = (targets[:, 2] - targets[:, 0]) * (targets[:, 3] - targets[:, 1])

    def boxes(self, x: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        b = (self.b0 if idx is None else self.b0[idx]).copy()
        b[:, self.cols] += x.reshape(len(b), len(self.cols))
        return b

    def iou2d(self, b: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        """IoU of boxes b (one per row of `idx`, default all) with their targets; -1 where not projectable."""
        idx = np.arange(len(self.b0)) if idx is None else idx
        box2d, valid = project_boxes_multi(b[:, None], self.K[idx], self.T[idx], self.size[idx, 0],
                                           self.size[idx, 1], self.integer_pixels)
        return np.where(valid[:, 0], iou_2d_pairs(box2d[:, 0], self.targets[idx]), -1.0)   # -1: residual 2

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

    def image_residual(self, x: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        return 1.0 - self.iou2d(self.boxes(x, idx), idx)

    def linearise(self, x: np.ndarray, running: np.ndarray, step: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
        """Image residuals (K,) at states x (K, d) and their Jacobians (K, d), exact for the `running` rows
        (the others are skipped or approximate): analytic for centre-only states, else forward differences
        (all running rows and columns in one projection)."""
        if self.analytic:
            pix = (self.base + (self.KR @ x[..., None])[..., 0])[:, :, None] + self.corner_pix
            box, valid, dbox = clipped_bounds(pix, self.KR, self.size, running)
            r, grad = iou_gradient_kernel(box, self.targets, self.target_area, valid)
            return r, -(grad[:, None] @ dbox)[:, 0]
        r, J = np.zeros(len(x)), np.zeros(x.shape)
        idx = np.flatnonzero(running)
        m, d = len(idx), x.shape[1]
        xs = np.concatenate([x[idx, None], x[idx, None] + step * np.eye(d)], axis=1)   # (m, 1 + d, d)
        rs = self.image_residual(xs.reshape(-1, d), np.repeat(idx, d + 1)).reshape(m, d + 1)
        r[idx], J[idx] = rs[:, 0], (rs[:, 1:] - rs[:, :1]) / step
        return r, J


def clipped_bounds(pix: np.ndarray, KR: np.ndarray, size: np.ndarray, exact: np.ndarray):
    """Image boxes of hull(corners) ∩ image for homogeneous corner pixels pix (m, 3, 8), valid as in
    `project_boxes` (every corner at positive depth, the hull meeting the image; invalid rows hold garbage),
    and the bounds' derivatives w.r.t. the box centre (m, 4, 3): a corner's pixel moves by
    (KR[row] - u KR[2]) / depth per metre; where the image border clips the box, a bound moves as the corner
    it is, as the crossing of a box edge with an image edge (sliding along the box edge), or not (an image
    edge), exactly as projection.clip_hull_bounds clips. Rows crossing the image border are clipped only where
    `exact` (the others keep their corners' bounds). Compiled: `kernels.clipped_bounds_kernel`.
    """
    return clipped_bounds_kernel(np.ascontiguousarray(pix, dtype=np.float64), np.ascontiguousarray(KR),
                                 np.ascontiguousarray(size, dtype=np.float64), np.ascontiguousarray(exact),
                                 BOX_EDGES)


def refine(mix: Detections3D, box2d: np.ndarray, cam_index: np.ndarray, cameras: tuple[CameraView, ...],
           settings: GaamSettings, stats: Counter, *, integer_pixels: bool = False) -> Detections3D:
    """Refined copy of `mix`; boxes whose solve fails or diverges keep their original state (counted).
    integer_pixels: projections truncated to whole pixels, as the official code (official.integer_pixels)."""
    if len(mix) == 0:
        return mix
    prob = _Problem(mix.boxes, np.ascontiguousarray(box2d, dtype=np.float64), np.asarray(cam_index), cameras,
                    settings, integer_pixels)
    k, d = len(mix), len(prob.cols)
    try:
        if settings.solver == "trf":
            x, iou = _solve_trf(prob, k, d, settings.max_nfev), None
        else:
            x, iou = _solve_lm(prob, k, d, settings.max_nfev)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError):
        stats["gaam_failed"] += k
        return mix
    refined = prob.boxes(x)
    accept = _accept(prob, refined, settings, iou)
    stats["gaam_refined"] += int(accept.sum())
    stats["gaam_rejected"] += int((~accept).sum())
    boxes = np.where(accept[:, None], refined, mix.boxes)
    return Detections3D(boxes, mix.velocity, mix.score, mix.label)


def _solve_trf(prob: _Problem, k: int, d: int, max_nfev: int) -> np.ndarray:
    """scipy's trust-region solver (the official profile); scipy is imported here, off the node's start."""
    import scipy.sparse as sp
    from scipy.optimize import least_squares
    sparsity = sp.kron(sp.eye(k, format="csr"), np.ones((1 + d, d)), format="csr")
    sol = least_squares(prob.residuals, np.zeros(k * d), jac_sparsity=sparsity, method="trf",
                        diff_step=1e-6, max_nfev=max_nfev, ftol=1e-6, xtol=1e-6, gtol=1e-8)
    return sol.x


def _solve_lm(prob: _Problem, k: int, d: int, max_nfev: int) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Batched Levenberg-Marquardt: one damped (d, d) normal system per box, all solved together.

    Each box stops on its own (step below 1e-4 or damping above 1e6); stopped boxes keep their state and
    are no longer evaluated exactly. One projection per iteration gives the residuals and image Jacobians
    (see `_Problem.linearise`); the prior's Jacobian is the constant diagonal 1 / sigma. The iteration budget
    is that of forward differences, max_nfev / (d + 1). Returns the flat solution and the image IoU of every
    box at the start and at the solution. Analytic problems run compiled (`kernels.gaam_lm_kernel`, equal to
    `_lm_iterations` to rounding), the others in numpy.
    """
    iterations = max(1, max_nfev // (d + 1))
    if prob.analytic:
        x, r0, r = gaam_lm_kernel(prob.base, np.ascontiguousarray(prob.KR), prob.corner_pix,
                                  np.ascontiguousarray(prob.size), prob.targets, prob.target_area,
                                  np.ascontiguousarray(prob.prior_scale() ** -2.0), iterations, BOX_EDGES)
    else:
        with np.errstate(divide="ignore", invalid="ignore"):      # rows behind the camera are masked out
            x, r0, r = _lm_iterations(prob, k, d, iterations)
    return x.ravel(), (1.0 - r0, 1.0 - r)


def _lm_iterations(prob: _Problem, k: int, d: int, iterations: int):
    """The loop of `_solve_lm`: (k, d) state offsets after at most `iterations` steps, and the image
    residuals at the start and there."""
    x = np.zeros((k, d))
    w2 = prob.prior_scale() ** -2.0
    running = np.ones(k, dtype=bool)
    r, J = prob.linearise(x, running)
    r0, cost = r, r * r
    lam = np.full(k, 1e-3)
    eye = np.eye(d)
    for _ in range(iterations):
        damped = eye * (w2 + lam[:, None] * (J * J + w2))[:, None, :]       # A + lam diag(A), A = J'J + W
        delta = -np.linalg.solve(J[:, :, None] * J[:, None, :] + damped, (J * r[:, None] + x * w2)[..., None])[..., 0]
        x_new = x + delta
        r_new, J_new = prob.linearise(x_new, running)
        cost_new = r_new * r_new + (x_new * x_new * w2).sum(1)
        better = running & (cost_new < cost)
        col = better[:, None]
        x, J, r, cost = np.where(col, x_new, x), np.where(col, J_new, J), np.where(better, r_new, r), \
            np.where(better, cost_new, cost)
        lam = np.where(better, lam / 3.0, lam * 4.0)
        running &= (np.abs(delta).max(1) >= 1e-4) & (lam <= 1e6)
        if not running.any():
            break
    return x, r0, r


def _accept(prob: _Problem, refined: np.ndarray, settings: GaamSettings,
            iou: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """A refinement must be finite, overlap its 2D box without lowering the IoU, and stay within the bounds.
    iou: the image IoU at B0 and at the refinement, when the solver has them."""
    b0 = prob.b0
    ok = np.isfinite(refined).all(1)
    ok &= np.linalg.norm(refined[:, :3] - b0[:, :3], axis=1) <= settings.max_shift
    rel = np.abs(refined[:, 3:6] / b0[:, 3:6] - 1.0).max(axis=1)
    ok &= rel <= settings.max_rel_size_change
    if iou is None:
        iou = prob.iou2d(b0), prob.iou2d(np.where(ok[:, None], refined, b0))
    start, end = iou
    ok &= (end > 0) & (end >= start - 1e-12)     # an invalid or disjoint projection is no evidence
    return ok
