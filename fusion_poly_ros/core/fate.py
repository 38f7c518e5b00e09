"""FATE: existence scores and lifecycle (score-based), and the count-based baseline of Poly-MOT.

Scores follow the paper: prediction s = sigma_tau s; sync observation s_fused = alpha s3D + (1 - alpha) s2D;
async observation beta s2D; update by Noisy-OR 1 - (1 - s_pred)(1 - s_obs); deletion when the online
average of the posterior scores falls below theta_del, or after max_age missed sync ticks.

Rate invariance: each tick stands for e official mid frames (tracker._mid_frames): an async image for its
share of a keyframe interval's camera-only time (1 in the official 4 Hz stream, 1/5 at 12 Hz), a sync tick for
the share that no async tick covered (0 when they covered it). The prediction decays by sigma_async^e (times
sigma_sync at sync ticks), an async observation is 1 - (1 - beta s2D)^e, and the online average weights a record
by e (1 + e at sync ticks): the same scores per keyframe interval at any camera rate.
"""
from __future__ import annotations

import numpy as np

from .config import TrackerConfig


def fused_score(s3d: np.ndarray, s2d: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """alpha s3D + (1 - alpha) s2D (s2D = 0 for pure 3D, s3D = 0 for pure 2D)."""
    return alpha * s3d + (1.0 - alpha) * s2d


def noisy_or(s_pred: np.ndarray, s_obs: np.ndarray) -> np.ndarray:
    return 1.0 - (1.0 - s_pred) * (1.0 - s_obs)


class Lifecycle:
    """Score prediction/update and deletion for arrays of tracks, per the config's `fate` switch."""

    def __init__(self, cfg: TrackerConfig):
        self.cfg = cfg
        self.on = cfg.switches.fate
        p = cfg.classes
        self.sigma = {True: p.sigma_sync, False: p.sigma_async}
        self.alpha, self.beta, self.theta_del = p.alpha, p.beta, p.theta_del
        self.max_age = p.max_age if self.on else np.full(len(p.max_age), cfg.baseline.max_age)
        self.min_hit = p.min_hit if self.on else np.full(len(p.min_hit), cfg.baseline.min_hit)
        self.score_decay = p.score_decay
        self.sigma_uncovered = {True: p.sigma_sync_uncovered, False: np.ones(len(p.sigma_sync))}
        self.theta_del_uncovered = p.theta_del_uncovered
        self.score_scale_uncovered = p.score_scale_uncovered

    def birth_score(self, s3d: np.ndarray, s2d: np.ndarray, label: np.ndarray,
                    covered: np.ndarray | None = None) -> np.ndarray:
        """Fused score at birth; an uncovered detection keeps its 3D score (a missing 2D box is no evidence)."""
        return fused_score(s3d, s2d, self._alpha(label, covered)) if self.on else s3d.copy()

    def predict(self, score: np.ndarray, label: np.ndarray, sync: bool, e: float | None = None,
                covered: np.ndarray | None = None) -> np.ndarray:
        """Prior scores; e: the official mid frames the tick stands for (see the module docstring; default 1 at
        async ticks, 0 at sync ticks). Tracks no camera covers decay by `sigma_sync_uncovered` at sync ticks and
        not at all for mid frames (nothing could observe them there)."""
        if self.on:
            e = (0.0 if sync else 1.0) if e is None else e
            sync_factor = self.sigma[True][label] if sync else 1.0
            decay = self.sigma[False][label] ** e
            if covered is not None:
                if sync:
                    sync_factor = np.where(covered, sync_factor, self.sigma_uncovered[True][label])
                decay = np.where(covered, decay, 1.0)
            return sync_factor * decay * score
        if not sync:
            return score.copy()
        return np.maximum(score - self.score_decay[label], 0.0)

    def observe_3d(self, s_pred, s3d, s2d, label, covered: np.ndarray | None = None) -> np.ndarray:
        """Posterior score for a sync match with a 3D box (s2d = 0 for pure 3D; no 2D term where uncovered)."""
        if not self.on:
            return s3d.copy()
        return noisy_or(s_pred, fused_score(s3d, s2d, self._alpha(label, covered)))

    def _alpha(self, label: np.ndarray, covered: np.ndarray | None) -> np.ndarray:
        alpha = self.alpha[label]
        return alpha if covered is None else np.where(covered, alpha, 1.0)

    def observe_2d(self, s_pred, s2d, label, sync: bool, e: float = 1.0) -> np.ndarray:
        """Posterior score for a camera-only match: (1 - alpha) s2D at sync ticks, 1 - (1 - beta s2D)^e at async
        ticks."""
        if not self.on:
            return s_pred.copy()
        if sync:
            return noisy_or(s_pred, (1.0 - self.alpha[label]) * s2d)
        return noisy_or(s_pred, 1.0 - (1.0 - self.beta[label] * s2d) ** e)

    def reported(self, score: np.ndarray, label: np.ndarray, covered: np.ndarray) -> np.ndarray:
        """The scores to report: `score_scale_uncovered` times the score where no tick camera covers the track, so
        that a LiDAR-only track (slow decay, no 2D term) does not outrank a 2D-confirmed one of equal evidence."""
        return np.where(covered, score, self.score_scale_uncovered[label] * score)

    def dead(self, score_sum: np.ndarray, n_records: np.ndarray, miss: np.ndarray, hits: np.ndarray,
             label: np.ndarray, covered: np.ndarray | None = None) -> np.ndarray:
        """Tracks to delete: too many missed sync ticks, a tentative track missed, or (FATE) a low average
        (below `theta_del_uncovered` for tracks no camera covers now); n_records: the records' total weight."""
        dead = miss >= self.max_age[label]
        dead |= (hits < self.min_hit[label]) & (miss > 0)
        if self.on:
            theta = self.theta_del[label]
            if covered is not None:
                theta = np.where(covered, theta, self.theta_del_uncovered[label])
            dead |= score_sum / np.maximum(n_records, 1e-12) < theta
        return dead
