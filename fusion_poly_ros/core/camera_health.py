"""Camera health and online extrinsic correction.

Per camera, pairs of (projection of a confident LiDAR-confirmed track, 2D detection) are collected at sync
ticks, at most once per `interval` seconds (`CameraHealth._due`). Matching survives large calibration errors:
a coarse search first finds the image offset that most same-class pairs agree on (a vote over their centre
differences), then boxes are matched by IoU at that offset.
Each pair is kept as two viewing rays in the camera frame: u, through the centre of the track's projection
with the stated extrinsic, and v, through the centre of the detected box, with its expected noise: a pixel
floor plus a share of the box size (2D box noise and the track's own 3D error both grow with the box's size in
the image, while a rotation error moves every box by the same angle). Boxes cut by the image border (passing
vehicles in a side camera) pair, with `border_pairs`, through points of their uncut edges, which a rotation
moves as it moves a centre. A small rotation C of the camera frame
(world_to_cam -> C world_to_cam) maps u onto v; it is fitted over the pairs of the last ticks by iteratively
reweighted least squares (the weighted Wahba problem, solved in closed form by an SVD; Cauchy weights on the
normalised residual |C u - v| / noise). Decisions use the median normalised residual of the kept pairs, and
only once they come from `min_tracks` distinct tracks (pairs of one track over many ticks share its error).

States: `ok` (the stated extrinsic fits), `correcting` (a fitted correction is applied: it explains the pairs
and clearly beats the stated extrinsic), `excluded` (the reprojection error with the applied correction is too
large to trust, or the camera matches too few of the tracks it should see: it is left out of fusion, stage 3
and async ticks, so its area counts as uncovered). A camera starts `ok`. With `fit_excluded`, an excluded camera
whose pairs judge it (5 pairs of 2 tracks) is fitted on them and corrected by any fit that explains them: it is
lost to fusion otherwise, so a fit from fewer tracks than `min_tracks` beats leaving it out. A camera is
`verified` once its pairs back its extrinsic (the camera motion update may be limited to such cameras).
"""
from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field, replace
from typing import NamedTuple, Sequence

import numpy as np

from .assignment import CameraDetections, concat_dets, match_image_boxes
from .config import HealthSettings
from .kernels import coarse_offsets_kernel, fit_rotations_kernel, matched_rays_kernel, offset_votes_kernel
from .projection import at_camera_stamps, camera_arrays, project_into
from .types import CameraView

OK, CORRECTING, EXCLUDED = "ok", "correcting", "excluded"
EXCLUDE_PAIRS, EXCLUDE_TRACKS = 5, 2     # evidence enough to judge a given extrinsic (a fit needs min_pairs)


@dataclass
class CameraHealthState:
    """One camera's pairs, its applied correction and state."""

    u: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))    # rays of the stated projection
    v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))    # rays of the detections
    noise: np.ndarray = field(default_factory=lambda: np.zeros(0))      # expected |u - v| of a pair (rad)
    track: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))   # track id of a pair
    focal: float = 1.0
    correction: np.ndarray = field(default_factory=lambda: np.eye(3))   # applied
    candidate: np.ndarray = field(default_factory=lambda: np.eye(3))    # latest fit, used for matching
    state: str = OK
    reprojection_px: float = float("nan")   # median residual of the kept pairs with the applied correction
    seen: list = field(default_factory=list)  # (expected, matched) tracks of the last observations
    votes: list = field(default_factory=list)  # coarse offset votes (K, 2) of the last observations, same candidate
    observed: float = -np.inf                 # sync stamp of the last observation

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
        self._last_stamp: float | None = None                         # of the previous sync tick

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

    def verified(self, name: str) -> bool:
        """Whether the camera's pairs back its extrinsic: `correcting`, or `ok` with kept pairs whose median
        normalised residual is within `exclude_sigma` (a camera without pairs may be degrees off). Every camera
        counts as verified with camera health off."""
        if not self.s.enabled:
            return True
        st = self.cameras.get(name)
        if st is None or st.state == EXCLUDED or not len(st.u):
            return False
        return st.state == CORRECTING or _median_sigma(st.correction, st) <= self.s.exclude_sigma

    def observe(self, cameras: tuple[CameraView, ...], boxes: np.ndarray, labels: np.ndarray,
                velocity: np.ndarray, stamp: float, ids: np.ndarray) -> None:
        """Add this sync tick's pairs (raw camera views; confident LiDAR-confirmed track boxes, their ids) and
        refit."""
        if not self.s.enabled:
            return
        n = self.s.window
        cameras = self._due(cameras, stamp)
        states = [self.cameras.setdefault(c.name, CameraHealthState(focal=float(c.K[0, 0]))) for c in cameras]
        shifted = at_camera_stamps(boxes, velocity, cameras, stamp)
        proj, valid = project_into(shifted, [corrected_view(c, st.candidate) for c, st in zip(cameras, states)])
        pairs = camera_pairs(cameras, shifted, labels, proj, valid, self.s, [st.votes for st in states],
                             np.stack([st.candidate for st in states]) if states else np.zeros((0, 3, 3)))
        for st, p in zip(states, pairs):
            st.seen = (st.seen + [(p.expected, p.matched)])[-self.s.rate_ticks:]
            st.votes = (st.votes + [p.votes])[-self.s.rate_ticks:]
            if len(p.u):
                st.u, st.v = np.vstack([st.u, p.u])[-n:], np.vstack([st.v, p.v])[-n:]
                st.noise = np.concatenate([st.noise, p.noise])[-n:]
                st.track = np.concatenate([st.track, np.asarray(ids)[p.rows]])[-n:]
            st.observed = stamp
        evidence = [self._evidence(st) for st in states]
        fits = self._fits([st if ev.fit else None for st, ev in zip(states, evidence)])
        for cam, st, ev, fit in zip(cameras, states, evidence, fits):
            self._update(cam.name, st, ev, fit)

    def _due(self, cameras: tuple[CameraView, ...], stamp: float) -> list[CameraView]:
        """The cameras to observe at this sync tick: those last observed at least `interval` ago (or after a
        jump back in time), the longest-waiting first, at most ceil(C dt / interval) of them for a tick dt after
        the previous one. At 2 Hz every camera is observed every tick; a 20 Hz LiDAR spreads them one per tick,
        which bounds the cost of a tick and keeps the pair window and the `rate_ticks` memory in seconds."""
        interval, last = self.s.interval, self._last_stamp
        self._last_stamp = stamp
        since = {c.name: stamp - self.cameras[c.name].observed if c.name in self.cameras else np.inf
                 for c in cameras}
        due = [c for c in cameras if since[c.name] >= interval - 1e-3 or since[c.name] < 0.0]   # 1 ms: stamp jitter
        if interval <= 0.0 or last is None or stamp <= last:
            return due
        cap = int(np.ceil(len(cameras) * (stamp - last) / interval - 1e-9))
        return sorted(due, key=lambda c: -since[c.name])[:max(cap, 1)]

    def report(self) -> dict[str, dict[str, float | str]]:
        """Per camera: reprojection_px, correction_deg, state, pairs, match_rate."""
        return {name: {"reprojection_px": st.reprojection_px, "correction_deg": st.correction_deg,
                       "state": st.state, "pairs": len(st.u), "match_rate": st.match_rate}
                for name, st in sorted(self.cameras.items())}

    def _evidence(self, st: CameraHealthState) -> Evidence:
        """What the camera's kept pairs allow: a fit (`enough` of them, or an excluded camera's `rescue`) and a
        judgement of the applied extrinsic."""
        s, tracks = self.s, len(np.unique(st.track))
        enough = len(st.u) >= s.min_pairs and tracks >= s.min_tracks
        judged = len(st.u) >= EXCLUDE_PAIRS and tracks >= EXCLUDE_TRACKS   # no free parameter to fit the noise
        return Evidence(enough, judged, s.fit_excluded and st.state == EXCLUDED and judged)

    def _fits(self, states: list[CameraHealthState | None]) -> list[np.ndarray | None]:
        """The fitted rotation of each given camera's pairs from its candidate (None for None), in one call."""
        given = [st for st in states if st is not None]
        if not given:
            return [None] * len(states)
        R = iter(fit_rotations([st.u for st in given], [st.v for st in given],
                               [st.noise * self.s.fit_sigma for st in given], np.stack([st.candidate for st in given])))
        return [None if st is None else next(R) for st in states]

    def _update(self, name: str, st: CameraHealthState, ev: Evidence, fit: np.ndarray | None) -> None:
        """Take the fit (None: none was made), judge the applied extrinsic and set the state."""
        s = self.s
        if fit is not None:
            angle = np.degrees(rotation_angle(fit))
            if angle <= s.max_correction_deg:
                if rotation_angle(fit.T @ st.candidate) * st.focal > s.bin_px / 2:
                    st.votes = []                                # taken at another candidate
                st.candidate = fit
                apply = angle >= s.min_correction_deg and self._takes(fit, st, ev)   # else identity: no checks
                st.correction = fit if apply else np.eye(3)
        residual = _ray_residuals(st.correction, st.u, st.v)                   # of the kept pairs (rad)
        st.reprojection_px = float(_median(residual) * st.focal) if len(st.u) else float("nan")
        new = st.state
        if (ev.judged and _median(residual / st.noise) > s.exclude_sigma) or st.match_rate < s.min_match_rate:
            new = EXCLUDED
        elif ev.fit or st.state != EXCLUDED:
            new = OK if rotation_angle(st.correction) == 0.0 else CORRECTING
        if new != st.state:
            self.changes.append((name, st.state, new))
            self.transitions[(name, new)] += 1
            st.state = new

    def _takes(self, fit: np.ndarray, st: CameraHealthState, ev: Evidence) -> bool:
        """Whether a fit large enough to apply is applied: accepted on `enough` pairs, or rescuing an excluded
        camera because it explains its pairs."""
        return (ev.enough and self._accept(fit, st)) or (ev.rescue and _median_sigma(fit, st) <= self.s.fit_sigma)

    def _accept(self, fit: np.ndarray, st: CameraHealthState) -> bool:
        """Whether to apply a fit. It must explain the pairs (median normalised residual <= fit_sigma). A first
        correction must also clearly beat the stated extrinsic on tracks it was not fitted to: fitted on the
        tracks of even id, it must improve the odd ones' median by `fit_margin`, and the other way round (a fit
        to the noise of a few tracks does not carry over to others). An applied one is refined while it beats
        the stated extrinsic at all."""
        sigma = _median_sigma(fit, st)
        if sigma > self.s.fit_sigma:
            return False
        if rotation_angle(st.correction) > 0.0:
            return sigma < _median_sigma(np.eye(3), st)
        even = st.track % 2 == 0
        return _held_out_gain(st, even, fit, self.s) and _held_out_gain(st, ~even, fit, self.s)


def _held_out_gain(st: CameraHealthState, train: np.ndarray, start: np.ndarray, s: HealthSettings) -> bool:
    """Fitted on the `train` pairs, the rotation beats the stated extrinsic on the others by `fit_margin`."""
    test = ~train
    if len(np.unique(st.track[train])) < 2 or len(np.unique(st.track[test])) < 2:
        return False
    R = fit_rotation(st.u[train], st.v[train], st.noise[train] * s.fit_sigma, start)
    u, v, noise = st.u[test], st.v[test], st.noise[test]
    return bool(_median_residual(R, u, v, noise) <= (1.0 - s.fit_margin) * _median_residual(np.eye(3), u, v, noise))


def _median_sigma(R: np.ndarray, st: CameraHealthState) -> float:
    """Median residual of the kept pairs in units of their expected noise."""
    return _median_residual(R, st.u, st.v, st.noise)


def _median_residual(R: np.ndarray, u: np.ndarray, v: np.ndarray, noise: np.ndarray) -> float:
    """Median of |R u - v| / noise over pairs."""
    return float(_median(_ray_residuals(R, u, v) / noise))


def _median(x: np.ndarray) -> float:
    """np.median of a 1-D array, the same value without its overhead (NaN when x holds one)."""
    if not len(x):
        return float("nan")
    k, odd = len(x) // 2, len(x) % 2
    part = np.partition(x, [k, -1] if odd else [k - 1, k, -1])
    if np.isnan(part[-1]):
        return float("nan")
    return float(part[k] if odd else (part[k - 1] + part[k]) / 2)


def _ray_residuals(R: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """|R u - v| per pair (rad)."""
    return _norms(u @ R.T - v)


def _norms(x: np.ndarray) -> np.ndarray:
    """Euclidean norms over the last axis (of length 3): np.linalg.norm's sum, in its order, written out."""
    return np.sqrt(x[..., 0] * x[..., 0] + x[..., 1] * x[..., 1] + x[..., 2] * x[..., 2])


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad) of a rotation matrix."""
    return float(np.arccos(min(max((R[0, 0] + R[1, 1] + R[2, 2] - 1.0) / 2.0, -1.0), 1.0)))


def corrected_view(cam: CameraView, R: np.ndarray) -> CameraView:
    """The view with its camera frame rotated by R (world_to_cam -> R world_to_cam)."""
    C = np.eye(4)
    C[:3, :3] = R
    return replace(cam, world_to_cam=C @ cam.world_to_cam)


def fit_rotation(u: np.ndarray, v: np.ndarray, scale: float | np.ndarray, start: np.ndarray,
                 iterations: int = 6) -> np.ndarray:
    """Rotation R minimising sum rho(|R u - v| / scale) (Cauchy rho; rays as unit vectors; `scale` per pair or
    one for all), by IRLS from `start`; each step is the weighted Wahba problem, solved by an SVD."""
    scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (len(u),))
    return fit_rotations([u], [v], [scale], start[None], iterations)[0]


def fit_rotations(u: Sequence[np.ndarray], v: Sequence[np.ndarray], scale: Sequence[np.ndarray], start: np.ndarray,
                  iterations: int = 6) -> np.ndarray:
    """`fit_rotation` of C pair sets at once: per set u, v (n, 3) and scale (n,); start (C, 3, 3) (compiled:
    `kernels.fit_rotations_kernel`)."""
    bounds = np.zeros(len(u) + 1, np.int64)
    bounds[1:] = np.cumsum([len(x) for x in u])
    return fit_rotations_kernel(np.concatenate([np.zeros((0, 3))] + list(u)),
                                np.concatenate([np.zeros((0, 3))] + list(v)),
                                np.concatenate([np.zeros(0)] + [np.asarray(x, dtype=np.float64) for x in scale]),
                                bounds, np.ascontiguousarray(start, dtype=np.float64), iterations)


class Evidence(NamedTuple):
    """What a camera's kept pairs allow at one observation (`CameraHealth._evidence`)."""

    enough: bool        # min_pairs of min_tracks: a correction may be fitted and accepted
    judged: bool        # EXCLUDE_PAIRS of EXCLUDE_TRACKS: the applied extrinsic is judged
    rescue: bool        # an excluded camera, judged: fitted and taken if the fit explains its pairs

    @property
    def fit(self) -> bool:
        return self.enough or self.rescue


class Pairs(NamedTuple):
    """One camera's matched (track, detection) pairs at one tick."""

    u: np.ndarray          # (K, 3) rays through the stated projections' centres
    v: np.ndarray          # (K, 3) rays through the detections' centres
    noise: np.ndarray      # (K,) expected |u - v| (rad)
    rows: np.ndarray       # (K,) rows of the track boxes
    expected: int          # tracks projecting fully inside the image (with the correction)
    matched: int           # of them, how many are paired (the match rate's count; border pairs come on top)
    votes: np.ndarray      # (M, 2) this tick's coarse offset votes

    @classmethod
    def empty(cls, expected: int = 0, votes: np.ndarray | None = None) -> "Pairs":
        """No pairs."""
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64), expected, 0,
                   np.zeros((0, 2)) if votes is None else votes)


class PaddedDets(NamedTuple):
    """The cameras' 2D detections padded to one count D: boxes (C, D, 4), label (C, D), `keep` (C, D), the
    real boxes not cut by the image border, and `cut` (C, D), the real boxes it cuts."""

    boxes: np.ndarray
    label: np.ndarray
    keep: np.ndarray
    cut: np.ndarray

    @classmethod
    def of(cls, cameras: Sequence[CameraView], size: np.ndarray) -> "PaddedDets":
        """Padded detections of `cameras`, image sizes (C, 2)."""
        count = [len(c.dets) for c in cameras]
        boxes, label = np.zeros((len(cameras), max(count), 4)), np.full((len(cameras), max(count)), -1, np.int64)
        real = np.arange(max(count))[None, :] < np.array(count)[:, None]
        for k, cam in enumerate(cameras):
            boxes[k, :count[k]], label[k, :count[k]] = cam.dets.boxes, cam.dets.label
        touches = _touches_border(boxes, size[:, None])
        return cls(boxes, label, real & ~touches, real & touches)


def camera_pairs(cameras: Sequence[CameraView], boxes: np.ndarray, labels: np.ndarray, proj: np.ndarray,
                 valid: np.ndarray, s: HealthSettings, past_votes: Sequence[list[np.ndarray]],
                 candidates: np.ndarray) -> list[Pairs]:
    """Per camera, the matched (track, detection) pairs, given the boxes (C, N, 7) at the cameras' stamps and
    their projections (proj, valid) with the cameras' candidate corrections (C, 3, 3), and how many tracks
    project fully inside its image. Boxes and detections cut by the image border are matched among themselves
    (with `border_pairs`, `_edge_pairs`) or left out: their centres are biased. A camera's coarse offset is
    voted by this tick's candidates and its `past_votes` (a camera that sees one object per tick still finds
    it)."""
    if not boxes.shape[1] or not len(cameras):
        return [Pairs.empty() for _ in cameras]
    arrays = camera_arrays(cameras)
    K, size = arrays[0], arrays[2]
    arrays += (np.linalg.inv(K),)                       # K, T, size and K's inverse of every camera
    cut = valid & _touches_border(proj, size[:, None])
    valid = valid & ~cut
    expected = valid.sum(axis=1)
    dets = PaddedDets.of(cameras, size)
    votes, voter = offset_votes(proj, valid, labels, dets, s)
    mine = [votes[voter == k] for k in range(len(cameras))]
    offset = coarse_offsets([list(past) + [v] for past, v in zip(past_votes, mine)], s)
    shifted = proj + np.concatenate([offset, offset], axis=1)[:, None, :]
    d2 = concat_dets([cam.dets for cam in cameras])
    real = dets.keep | dets.cut
    matches = _match(shifted, valid, labels, d2, dets.keep[real], s)
    out = _matched_pairs(arrays, boxes, d2, matches, expected, mine, s)
    if not s.border_pairs:
        return out
    edge = _match(shifted, cut, labels, d2, dets.cut[real], s)
    if not len(edge[0]):
        return out
    return [p._replace(u=np.vstack([p.u, e.u]), v=np.vstack([p.v, e.v]), noise=np.r_[p.noise, e.noise],
                       rows=np.r_[p.rows, e.rows])
            for p, e in zip(out, _edge_pairs(arrays, proj, candidates, d2, edge, s))]


def _match(box2d: np.ndarray, valid: np.ndarray, labels: np.ndarray, d2: CameraDetections, usable: np.ndarray,
           s: HealthSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, cameras) of the cameras' valid projections (C, N, 4) matched to their `usable` detections
    (of the cameras' detections `d2`) by 2D IoU of at least `match_iou`."""
    limit = 1.0 - s.match_iou
    return match_image_boxes(box2d, valid, labels, np.full(len(labels), limit), d2, np.where(usable, limit, -1.0))


def _edge_pairs(arrays: tuple[np.ndarray, ...], proj: np.ndarray, candidates: np.ndarray, d2: CameraDetections,
                matches: tuple[np.ndarray, np.ndarray, np.ndarray], s: HealthSettings) -> list[Pairs]:
    """Pairs of projections (C, N, 4, with the candidate corrections) and detections cut by the image border,
    through the bounds the border cuts in neither (`edge_points`): a small rotation moves those as it moves a
    centre. The projection's ray is turned back to the stated camera frame by the candidate's inverse. `arrays`:
    the cameras' K, world_to_cam, size (projection.camera_arrays) and K's inverse."""
    K, _, size, K_inv = arrays
    rows, cols, cam = matches
    b = d2.boxes[d2.start[cam] + cols]
    pa, pb, ok = edge_points(proj[cam, rows], b, size[cam])
    Kinv = K_inv[cam]
    u = np.einsum("nj,nji->ni", _rays_rows(pa, Kinv), candidates[cam])                # ray @ C: C^T ray
    extent = np.sqrt((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]))
    noise = (s.noise_px + s.noise_rel * extent) / K[cam, 0, 0]
    v = _rays_rows(pb, Kinv)
    return [Pairs(u[sel], v[sel], noise[sel], rows[sel], 0, 0, np.zeros((0, 2)))
            for sel in (ok & (cam == k) for k in range(len(K)))]


def edge_points(a: np.ndarray, b: np.ndarray, size: np.ndarray, margin: float = 2.0
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (M, 2) of box pairs a, b (M, 4) that a rotation moves alike though the image border (size (2,)
    or (M, 2)) cuts them: per axis the centre where neither box touches the border, the bound of the far side where one
    side touches it in either box; `ok` (M,) where no axis is cut on both sides."""
    low = (a[:, :2] <= margin) | (b[:, :2] <= margin)
    high = (a[:, 2:] >= size - margin) | (b[:, 2:] >= size - margin)

    def point(box: np.ndarray) -> np.ndarray:
        return np.where(low, box[:, 2:], np.where(high, box[:, :2], (box[:, :2] + box[:, 2:]) / 2))

    return point(a), point(b), ~(low & high).any(axis=1)


def _matched_pairs(arrays: tuple[np.ndarray, ...], boxes: np.ndarray, d2: CameraDetections,
                   matches: tuple[np.ndarray, np.ndarray, np.ndarray], expected: np.ndarray, votes: list[np.ndarray],
                   s: HealthSettings) -> list[Pairs]:
    """The Pairs of every camera's matches (rows, cols, cameras; the cameras' detections `d2` concatenated):
    rays through the centres of the box's stated projection and of the detection, and the pair's noise; pairs
    with a corner behind the camera are left out. `arrays` as in `_edge_pairs`."""
    rows, cols, cam = matches
    K, T, _, K_inv = arrays
    b = boxes[cam, rows]
    u, v, noise, ok = matched_rays_kernel(b, np.cos(b[:, 6]), np.sin(b[:, 6]), d2.boxes[d2.start[cam] + cols], cam,
                                          K, T, K_inv, float(s.noise_px), float(s.noise_rel))
    out = []
    for k in range(len(K)):
        mine = cam == k
        if not mine.any():
            out.append(Pairs.empty(int(expected[k]), votes[k]))
            continue
        sel = mine & ok
        out.append(Pairs(u[sel], v[sel], noise[sel], rows[sel], int(expected[k]), int(sel.sum()), votes[k]))
    return out


def offset_votes(proj: np.ndarray, valid: np.ndarray, labels: np.ndarray, dets: PaddedDets,
                 s: HealthSettings) -> tuple[np.ndarray, np.ndarray]:
    """(K, 2) centre differences (detection minus projection) of the same-class pairs of similar height within
    `search_px`, of valid projections (C, N, 4) and kept detections, and the (K,) camera of each (votes ordered
    by camera, projection, detection; compiled: `kernels.offset_votes_kernel`)."""
    return offset_votes_kernel(np.ascontiguousarray(proj), np.ascontiguousarray(valid),
                               np.ascontiguousarray(labels, dtype=np.int64), dets.boxes, dets.label, dets.keep,
                               float(s.search_px))


def coarse_offsets(votes: Sequence[list[np.ndarray]], s: HealthSettings) -> np.ndarray:
    """(C, 2) pixel offset most of each camera's votes (its list of (K, 2) arrays) agree on: bins of `bin_px`
    within `search_px`, the best 3 x 3 block of bins, refined to the mean vote inside it. Zero without at least
    3 agreeing votes (compiled: `kernels.coarse_offsets_kernel`)."""
    d = np.concatenate([np.zeros((0, 2))] + [v for vs in votes for v in vs])
    cam = np.repeat(np.arange(len(votes)), [sum(len(v) for v in vs) for vs in votes])
    return coarse_offsets_kernel(d, cam, len(votes), int(np.ceil(s.search_px / s.bin_px)), float(s.bin_px))


def _touches_border(boxes: np.ndarray, size: np.ndarray, margin: float = 2.0) -> np.ndarray:
    return ((boxes[..., :2] <= margin) | (boxes[..., 2:] >= size - margin)).any(axis=-1)


def _rays_rows(pixels: np.ndarray, Kinv: np.ndarray) -> np.ndarray:
    """Unit rays (M, 3) through pixels (M, 2), each with its own inverse intrinsics Kinv (M, 3, 3)."""
    r = np.einsum("nij,nj->ni", Kinv, np.column_stack([pixels, np.ones(len(pixels))]))
    return r / _norms(r)[:, None]

