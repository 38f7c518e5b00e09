"""Camera health and online extrinsic correction.

Per camera, pairs of (projection of a confident LiDAR-confirmed track, 2D detection) are collected at sync
ticks. Matching survives large calibration errors: a coarse search first finds the image offset that most
same-class pairs agree on (a vote over their centre differences), then boxes are matched by IoU at that offset.
Each pair is kept as two viewing rays in the camera frame: u, through the centre of the track's projection
with the stated extrinsic, and v, through the centre of the detected box. A small rotation C of the camera
frame (world_to_cam -> C world_to_cam) maps u onto v; it is fitted over the pairs of the last ticks by
iteratively reweighted least squares (the weighted Wahba problem, solved in closed form by an SVD; Cauchy
weights on the pixel residual).

States: `ok` (the stated extrinsic fits), `correcting` (a fitted correction is applied), `excluded` (the
reprojection error with the applied correction is too large to trust: the camera is left out of fusion,
stage 3 and async ticks, so its area counts as uncovered). A camera starts `ok`.
"""
from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field, replace

import numpy as np

from .assignment import match_image_boxes
from .config import HealthSettings
from .geometry import corners
from .projection import camera_points, project_into
from .types import CameraView

OK, CORRECTING, EXCLUDED = "ok", "correcting", "excluded"


@dataclass
class CameraHealthState:
    """One camera's pairs, its applied correction and state."""

    u: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))    # rays of the stated projection
    v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))    # rays of the detections
    focal: float = 1.0
    correction: np.ndarray = field(default_factory=lambda: np.eye(3))   # applied
    candidate: np.ndarray = field(default_factory=lambda: np.eye(3))    # latest fit, used for matching
    state: str = OK
    reprojection_px: float = float("nan")   # median residual of the kept pairs with the applied correction
    seen: list = field(default_factory=list)  # (expected, matched) tracks of the last sync ticks

    @property
    def match_rate(self) -> float:
        expected = sum(e for e, _ in self.seen)
        return sum(m for _, m in self.seen) / expected if expected >= 6 else 1.0

    @property
    def correction_deg(self) -> float:
        return float(np.degrees(rotation_angle(self.correction)))


class CameraHealth:
    """Per-camera extrinsic correction and exclusion (see the module docstring)."""

    def __init__(self, settings: HealthSettings):
        self.s = settings
        self.cameras: dict[str, CameraHealthState] = {}
        self.changes: deque[tuple[str, str, str]] = deque(maxlen=64)   # (camera, old, new state) for the caller
        self.transitions: Counter = Counter()                          # (camera, new state) -> count

    def apply(self, cameras: tuple[CameraView, ...]) -> tuple[CameraView, ...]:
        """The views with their corrections applied; excluded cameras left out."""
        if not self.s.enabled:
            return cameras
        out = []
        for cam in cameras:
            st = self.cameras.get(cam.name)
            if st is None or st.state == OK:
                out.append(cam)
            elif st.state == CORRECTING:
                out.append(corrected_view(cam, st.correction))
        return tuple(out)

    def observe(self, cameras: tuple[CameraView, ...], boxes: np.ndarray, labels: np.ndarray,
                velocity: np.ndarray, stamp: float) -> None:
        """Add this sync tick's pairs (raw camera views; confident LiDAR-confirmed track boxes) and refit."""
        if not self.s.enabled:
            return
        for cam in cameras:
            st = self.cameras.setdefault(cam.name, CameraHealthState(focal=float(cam.K[0, 0])))
            shifted = boxes.copy()
            shifted[:, :2] += velocity * (cam.stamp - stamp)
            u, v, expected = camera_pairs(cam, shifted, labels, st.candidate, self.s)
            st.seen = (st.seen + [(expected, len(u))])[-self.s.rate_ticks:]
            if len(u):
                st.u, st.v = np.vstack([st.u, u])[-self.s.window:], np.vstack([st.v, v])[-self.s.window:]
            self._update(cam.name, st)

    def report(self) -> dict[str, dict[str, float | str]]:
        """Per camera: reprojection_px, correction_deg, state, pairs, match_rate."""
        return {name: {"reprojection_px": st.reprojection_px, "correction_deg": st.correction_deg,
                       "state": st.state, "pairs": len(st.u), "match_rate": st.match_rate}
                for name, st in sorted(self.cameras.items())}

    def _update(self, name: str, st: CameraHealthState) -> None:
        s = self.s
        if len(st.u) >= s.min_pairs:
            fit = fit_rotation(st.u, st.v, s.fit_px / st.focal, st.candidate)
            fit_px = _median_px(fit, st)
            if np.degrees(rotation_angle(fit)) <= s.max_correction_deg:
                st.candidate = fit
            if fit_px <= s.fit_px and np.degrees(rotation_angle(fit)) <= s.max_correction_deg:
                small = np.degrees(rotation_angle(fit)) < s.min_correction_deg
                st.correction = np.eye(3) if small else fit
        st.reprojection_px = _median_px(st.correction, st) if len(st.u) else float("nan")
        new = st.state
        if (len(st.u) >= min(5, s.min_pairs) and st.reprojection_px > s.exclude_px) or \
                st.match_rate < s.min_match_rate:
            new = EXCLUDED
        elif len(st.u) >= s.min_pairs or st.state != EXCLUDED:
            new = OK if rotation_angle(st.correction) == 0.0 else CORRECTING
        if new != st.state:
            self.changes.append((name, st.state, new))
            self.transitions[(name, new)] += 1
            st.state = new


def _median_px(R: np.ndarray, st: CameraHealthState) -> float:
    return float(np.median(np.linalg.norm(st.u @ R.T - st.v, axis=1)) * st.focal)


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad) of a rotation matrix."""
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def corrected_view(cam: CameraView, R: np.ndarray) -> CameraView:
    """The view with its camera frame rotated by R (world_to_cam -> R world_to_cam)."""
    C = np.eye(4)
    C[:3, :3] = R
    return replace(cam, world_to_cam=C @ cam.world_to_cam)


def fit_rotation(u: np.ndarray, v: np.ndarray, scale: float, start: np.ndarray, iterations: int = 6) -> np.ndarray:
    """Rotation R minimising sum rho(|R u - v|) (Cauchy rho with `scale`, rays as unit vectors), by IRLS from
    `start`; each step is the weighted Wahba problem, solved by an SVD."""
    R = start
    for _ in range(iterations):
        r = np.linalg.norm(u @ R.T - v, axis=1)
        w = 1.0 / (1.0 + (r / scale) ** 2)
        U, _, Vt = np.linalg.svd((v * w[:, None]).T @ u)
        R = U @ np.diag([1.0, 1.0, np.linalg.det(U) * np.linalg.det(Vt)]) @ Vt
    return R


def camera_pairs(cam: CameraView, boxes: np.ndarray, labels: np.ndarray, correction: np.ndarray,
                 s: HealthSettings) -> tuple[np.ndarray, np.ndarray, int]:
    """Rays (u, v), (K, 3) each, of the matched (track, detection) pairs of one camera, and how many tracks
    project fully inside its image (with the correction); boxes and detections cut by the image border are
    left out (their centres are biased)."""
    dets = cam.dets
    if not len(boxes):
        return np.zeros((0, 3)), np.zeros((0, 3)), 0
    size = np.array([cam.width, cam.height], dtype=np.float64)
    proj, valid = project_into(boxes, (corrected_view(cam, correction),))
    proj, valid = proj[0], valid[0] & ~_touches_border(proj[0], size)
    empty = np.zeros((0, 3)), np.zeros((0, 3)), int(valid.sum())
    if not len(dets):
        return empty
    keep_det = ~_touches_border(dets.boxes, size)
    offset = coarse_offset(proj[valid], labels[valid], dets.boxes[keep_det], dets.label[keep_det], s)
    shifted = proj + np.r_[offset, offset]
    limit = 1.0 - s.match_iou
    rows, cols = match_image_boxes(shifted, valid, labels, np.full(len(boxes), limit), dets.boxes,
                                   dets.label, np.where(keep_det, limit, -1.0))
    if not len(rows):
        return empty
    centre, ok = _stated_centres(cam, boxes[rows])
    det_centre = np.stack([dets.boxes[cols, 0] + dets.boxes[cols, 2], dets.boxes[cols, 1] + dets.boxes[cols, 3]],
                          axis=1) / 2
    Kinv = np.linalg.inv(cam.K)
    return _rays(centre[ok], Kinv), _rays(det_centre[ok], Kinv), int(valid.sum())


def coarse_offset(proj: np.ndarray, labels: np.ndarray, dets: np.ndarray, det_labels: np.ndarray,
                  s: HealthSettings) -> np.ndarray:
    """(2,) pixel offset (detections minus projections) most same-class pairs of similar height agree on:
    votes of their centre differences in bins of `bin_px` within `search_px`, the best 3 x 3 block of bins,
    refined to the mean difference inside it. Zero without at least 3 agreeing pairs."""
    if not len(proj) or not len(dets):
        return np.zeros(2)
    cp = np.stack([proj[:, 0] + proj[:, 2], proj[:, 1] + proj[:, 3]], axis=1) / 2
    cd = np.stack([dets[:, 0] + dets[:, 2], dets[:, 1] + dets[:, 3]], axis=1) / 2
    hp, hd = proj[:, 3] - proj[:, 1], dets[:, 3] - dets[:, 1]
    ratio = hd[None, :] / np.maximum(hp[:, None], 1e-6)
    diff = cd[None, :, :] - cp[:, None, :]                                  # (P, D, 2)
    ok = (labels[:, None] == det_labels[None, :]) & (ratio > 0.6) & (ratio < 1.6) & \
         (np.abs(diff) < s.search_px).all(axis=2)
    d = diff[ok]
    if len(d) < 3:
        return np.zeros(2)
    n = int(np.ceil(s.search_px / s.bin_px))
    idx = np.clip(np.floor(d / s.bin_px).astype(int) + n, 0, 2 * n - 1)
    votes = np.zeros((2 * n + 2, 2 * n + 2))
    np.add.at(votes, (idx[:, 0] + 1, idx[:, 1] + 1), 1.0)
    block = sum(np.roll(np.roll(votes, a, 0), b, 1) for a in (-1, 0, 1) for b in (-1, 0, 1))
    bx, by = np.unravel_index(np.argmax(block), block.shape)
    inside = (np.abs(idx[:, 0] + 1 - bx) <= 1) & (np.abs(idx[:, 1] + 1 - by) <= 1)
    if inside.sum() < 3:
        return np.zeros(2)
    return d[inside].mean(axis=0)


def _touches_border(boxes: np.ndarray, size: np.ndarray, margin: float = 2.0) -> np.ndarray:
    return ((boxes[:, :2] <= margin) | (boxes[:, 2:] >= size - margin)).any(axis=1)


def _stated_centres(cam: CameraView, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres (K, 2) of the unclipped projections with the stated extrinsic; ok where every corner is in front."""
    pc = camera_points(corners(boxes), cam.world_to_cam)                     # (K, 8, 3)
    ok = (pc[..., 2] > 0.1).all(axis=1)
    pix = pc @ cam.K.T
    uv = pix[..., :2] / np.maximum(pix[..., 2:], 1e-6)
    return (uv.min(axis=1) + uv.max(axis=1)) / 2, ok


def _rays(pixels: np.ndarray, Kinv: np.ndarray) -> np.ndarray:
    r = np.column_stack([pixels, np.ones(len(pixels))]) @ Kinv.T
    return r / np.linalg.norm(r, axis=1, keepdims=True)
