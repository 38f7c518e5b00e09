"""FusionPolyTracker: one step per sync or async tick over struct-of-arrays track state."""
from __future__ import annotations

import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from functools import partial
from typing import Callable

import numpy as np

from . import kernels, motion
from .motion_kernels import output_kernel, predict_kernel, update_kernel
from .config import TrackerConfig
from .facm import match_3d, match_projected, project_tracks
from .camera_update import CameraUpdateSettings, RowViews, image_update_rows
from .fate import Lifecycle
from .gaam import refine
from .camera_health import CameraHealth
from .coverage import covered
from .preprocess import fuse, scale_nms_index, score_mask, validate_2d, validate_3d
from .projection import camera_points
from .types import CLASSES, CameraView, Detections2D, Detections3D, Tick, Tracks, UpdateKind

DMAX = max(motion.STATE_DIM.values())
MODEL_INDEX = {m: i for i, m in enumerate(motion.MODELS)}


@dataclass
class TrackState:
    """All live tracks as aligned arrays (state padded to DMAX columns)."""

    id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    label: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    X: np.ndarray = field(default_factory=lambda: np.zeros((0, DMAX)))
    P: np.ndarray = field(default_factory=lambda: np.zeros((0, DMAX, DMAX)))
    score: np.ndarray = field(default_factory=lambda: np.zeros(0))
    score_sum: np.ndarray = field(default_factory=lambda: np.zeros(0))
    n_records: np.ndarray = field(default_factory=lambda: np.zeros(0))      # total record weight
    hits: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    miss: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    age: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    kind: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    out_score: np.ndarray = field(default_factory=lambda: np.zeros(0))
    out_velocity: np.ndarray = field(default_factory=lambda: np.full((0, 2), np.nan))
    covered: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))   # a tick camera could see it

    def __len__(self) -> int:
        return len(self.id)

    def keep(self, mask: np.ndarray) -> None:
        for name, value in vars(self).items():
            setattr(self, name, value[mask])

    def append(self, other: "TrackState") -> None:
        for name, value in vars(self).items():
            setattr(self, name, np.concatenate([value, getattr(other, name)]))


class FusionPolyTracker:
    """Fusion-Poly: GAAM + FACM + FATE over 3D and per-camera 2D detections.

    `step(tick)` returns the reported tracks. Counters of dropped input and GAAM outcomes are in `stats`,
    per-stage wall times (ms, cumulative) in `timings`.
    """

    def __init__(self, config: TrackerConfig):
        kernels.warm_up()                     # once per process: the first tick must not load compiled code
        self.cfg = config
        self.params = config.classes
        self.life = Lifecycle(config)
        self.gaam = config.gaam
        self._q, self._r, self._p0 = self._noise_tables()
        f = config.fate
        self._camera_noise = CameraUpdateSettings(np.sqrt(f.gamma) * f.camera_pixel_std,
                                                  np.sqrt(f.gamma) * self.params.camera_rel_std,
                                                  f.camera_gate_probability)
        self._class_model = np.array([MODEL_INDEX[m] for m in self.params.motion_model])
        self._health_settings = config.camera_health
        self.next_id = 0
        self.reset()

    def reset(self) -> None:
        """Forget all tracks and the clock; ids keep counting, so no id is reused by one tracker."""
        self.tracks = TrackState()
        self.last_stamp: float | None = None
        self._async_share = 0.0                   # mid frames' worth of async ticks since the last sync tick
        self.last_output = Tracks.empty()
        self.stats: Counter = Counter()
        self.timings: dict[str, float] = defaultdict(float)
        self._health = CameraHealth(self._health_settings)
        self._observation: Callable[[], None] | None = None     # the last sync tick's, until settle()

    @property
    def health(self) -> CameraHealth:
        """The camera-health estimator, with the last sync tick's observation in it."""
        self.settle()
        return self._health

    def settle(self) -> None:
        """Feed camera health the last sync tick's observation. `step` leaves it pending so that the tick's
        tracks can go out first (the node publishes, then settles); the next step and any read of `health` settle
        it anyway, so the results do not depend on when this runs."""
        observation, self._observation = self._observation, None
        if observation is not None:
            self._timed("health", observation)

    # ----------------------------------------------------------------- public step
    def step(self, tick: Tick) -> Tracks:
        """Advance to `tick` and return the tracks reported at it."""
        if not np.isfinite(tick.stamp):               # would otherwise become last_stamp and block every tick
            self.stats["tick_bad_stamp"] += 1
            return self.last_output
        if self.last_stamp is not None and not tick.stamp > self.last_stamp:
            self.stats["tick_not_after_previous"] += 1
            return self.last_output
        if not tick.sync and not self.cfg.switches.use_async:
            self.stats["async_tick_ignored"] += 1
            return self.last_output
        self.stats["sync_ticks" if tick.sync else "async_ticks"] += 1
        raw_cameras = self._clean_cameras(tick.cameras)
        cameras = self.health.apply(raw_cameras)            # corrected extrinsics, excluded cameras left out
        dt = self._dt(tick)
        self._e = self._mid_frames(tick.sync, dt)
        self._timed("predict", self._predict, tick, dt, cameras)
        posterior = None                # every track's output box and velocity after the tick's updates
        if tick.sync:
            self._sync(tick, validate_3d(tick.dets3d, self.stats), cameras)
            if self._health_settings.enabled:
                posterior = self._track_output(np.arange(len(self.tracks)))
                self._observation = self._health_observation(tick, raw_cameras, posterior[1])
        else:
            self._async(tick, cameras)
        out = self._timed("lifecycle", self._finish, tick.sync, posterior)
        self.last_stamp, self.last_output = tick.stamp, out
        return out

    # ----------------------------------------------------------------- stages
    def _clean_cameras(self, cameras: tuple[CameraView, ...]) -> tuple[CameraView, ...]:
        out = []
        for cam in cameras:
            finite = np.isfinite(cam.K).all() and np.isfinite(cam.world_to_cam).all() and np.isfinite(cam.stamp)
            if not finite or cam.width <= 0 or cam.height <= 0:
                self.stats["camera_bad_calibration"] += 1
                continue
            dets = validate_2d(cam.dets, self.stats)
            out.append(cam if dets is cam.dets else CameraView(cam.name, cam.stamp, cam.K, cam.world_to_cam,
                                                                cam.width, cam.height, dets))
        return tuple(out)

    def _dt(self, tick: Tick) -> float:
        if self.cfg.official.fixed_dt:
            t = self.cfg.timing
            return t.compat_dt_async if self.cfg.switches.use_async else t.compat_dt_sync
        dt = 0.0 if self.last_stamp is None else tick.stamp - self.last_stamp
        if dt > self.cfg.timing.max_dt:
            self.stats["dt_clipped"] += 1
            dt = self.cfg.timing.max_dt
        return dt

    def _mid_frames(self, sync: bool, dt: float) -> float:
        """How many official mid frames this tick stands for (fate.py): an async image dt after the previous
        tick covers dt / (2 tau - dt) of a keyframe interval's camera-only time (1 at 4 Hz, 1/5 at 12 Hz; at most
        1); a sync tick, the share of its interval that no async tick covered (0 without async ticks). With
        official.tick_records every async tick is one mid frame and a sync tick none, as in the official code."""
        tau = self.cfg.timing.async_reference_dt
        if self.cfg.official.tick_records:
            return 0.0 if sync else 1.0
        if not sync:
            e = min(1.0, dt / max(2.0 * tau - dt, 1e-9))
            self._async_share += e
            return e
        e = max(0.0, 1.0 - self._async_share) if self.cfg.switches.use_async and self.last_stamp is not None \
            else 0.0
        self._async_share = 0.0
        return e

    def _predict(self, tick: Tick, dt: float, cameras: tuple[CameraView, ...]) -> None:
        tr = self.tracks
        tr.kind[:] = UpdateKind.PREDICTED
        tr.out_velocity[:] = np.nan
        if not len(tr):
            self._prior = self._track_output(np.arange(0))
            return
        official = self.cfg.official.sync_covariance
        grow_cov = tick.sync or not official
        q_scale = 1.0 if official else dt / self.cfg.timing.q_reference_dt
        predict_kernel(tr.X, tr.P, tr.label, self._class_model, self._q, float(dt), q_scale, grow_cov)
        self._prior = self._track_output(np.arange(len(tr)))     # the predicted boxes, for the tick's matches
        tr.covered = self._track_coverage(self._prior[0], cameras)
        tr.score = self.life.predict(tr.score, tr.label, tick.sync, self._e, tr.covered)
        tr.age += 1
        if tick.sync:
            tr.miss += 1

    def _sync(self, tick: Tick, dets: Detections3D, cameras: tuple[CameraView, ...]) -> None:
        sw, p = self.cfg.switches, self.params
        # 3D-2D fusion is pre-processing, not FACM: with every switch off (the paper's baseline) mix rows still
        # bypass the pure-3D score filter and NMS; only GAAM and the cascade are switched.
        fused = self._timed("fusion", fuse, dets, cameras, p, self.cfg.official.integer_pixels, self.stats)
        pure3d, pure3d_covered = self._timed("nms", self._filter_pure3d, fused)
        mix = fused.mix
        if sw.gaam and len(mix):
            mix = self._timed("gaam", self._refine, mix, fused.mix_box2d, fused.mix_camera, cameras)
        groups = [(mix, fused.mix_s2d, np.ones(len(mix), bool), p.theta_fm, UpdateKind.MIX),
                  (pure3d, np.zeros(len(pure3d)), pure3d_covered, p.theta_sm, UpdateKind.LIDAR)]
        raw = [fused.mix.boxes, pure3d.boxes]                      # LiDAR's own boxes, before GAAM moved them
        if not sw.facm:
            groups = [(_concat(mix, pure3d), np.r_[fused.mix_s2d, np.zeros(len(pure3d))],
                       np.r_[np.ones(len(mix), bool), pure3d_covered], p.theta_fm, UpdateKind.LIDAR)]
            raw = [np.concatenate(raw)]
        free = np.ones(len(self.tracks), dtype=bool)
        prior = self._prior                                        # unmatched tracks keep it through the stages
        rows, cols, kinds, start = [], [], [], 0                   # the matches, rows of all groups' detections
        for stage, (d, _, _, limit, kind) in enumerate(groups, start=1):
            r, c = self._timed(f"stage{stage}", self._stage_3d, d, prior[0], free, limit, sw.facm)
            free[c] = False
            rows.append(r + start)
            cols.append(c)
            kinds.append(np.full(len(r), kind, np.int8))
            start += len(d)
        dets = _concat(*(g[0] for g in groups))
        s2d, cov = (np.concatenate([g[i] for g in groups]) for i in (1, 2))
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        self._lidar_box = np.full((len(self.tracks), 7), np.nan)  # per track: the raw 3D box that updated it
        self._lidar_box[cols] = np.concatenate(raw)[rows]
        self._timed("update", self._update_3d, cols, dets.subset(rows), s2d[rows], np.concatenate(kinds))
        if sw.facm:
            self._timed("stage3", self._stage_2d, tick, cameras, fused.pure2d, prior, free, p.theta_tm, True)
        unmatched = np.ones(len(dets), dtype=bool)                 # one birth call, the groups in order
        unmatched[rows] = False
        self._birth(dets.subset(unmatched), s2d[unmatched], cov[unmatched])

    def _refine(self, mix: Detections3D, box2d: np.ndarray, camera: np.ndarray,
                cameras: tuple[CameraView, ...]) -> Detections3D:
        integer = self.cfg.official.integer_pixels
        return refine(mix, box2d, camera, cameras, self.gaam, self.stats, integer_pixels=integer)

    def _health_observation(self, tick: Tick, cameras: tuple[CameraView, ...],
                            velocity: np.ndarray) -> Callable[[], None]:
        """The camera-health observation of this tick, its inputs copied now: the confident tracks that LiDAR
        updated at this tick, at the raw 3D box that updated them (`velocity`: every track's output velocity);
        GAAM and the track state were pulled by the cameras' own extrinsics, so they would make a wrong extrinsic
        look right."""
        tr, n = self.tracks, len(self._lidar_box)
        lidar = (tr.kind[:n] == UpdateKind.MIX) | (tr.kind[:n] == UpdateKind.LIDAR)
        rows = np.flatnonzero(lidar & (tr.score[:n] >= self._health_settings.min_score))
        return partial(self._health.observe, cameras, self._lidar_box[rows], tr.label[rows], velocity[rows],
                       tick.stamp, tr.id[rows])

    def _filter_pure3d(self, fused) -> tuple[Detections3D, np.ndarray]:
        """Score filter (LiDAR-only thresholds for uncovered rows) and scale-NMS; rows and their coverage."""
        p = self.params
        covered = fused.pure3d_covered if self.cfg.switches.coverage else np.ones(len(fused.pure3d), bool)
        keep = score_mask(fused.pure3d, p, covered)
        dets, covered = fused.pure3d.subset(keep), covered[keep]
        idx = scale_nms_index(dets, p, self.cfg.association.nms_gate)
        return dets.subset(idx), covered[idx]

    def _track_coverage(self, boxes: np.ndarray, cameras: tuple[CameraView, ...]) -> np.ndarray:
        """Which predicted tracks (their `boxes`) a tick camera could see (all with the coverage switch off)."""
        if not self.cfg.switches.coverage:
            return np.ones(len(boxes), bool)
        return covered(boxes, cameras)

    def _async(self, tick: Tick, cameras: tuple[CameraView, ...]) -> None:
        if self.cfg.switches.facm:
            n = len(self.tracks)
            dets2d, prior = tuple(c.dets for c in cameras), self._prior
            projected = self._timed("async", self._stage_2d, tick, cameras, dets2d, prior, np.ones(n, dtype=bool),
                                    self.params.theta_async, False)
            if self.cfg.fate.camera_motion_update and n:
                self._timed("camera_update", self._camera_motion_update, tick, cameras,
                            self._update_dets(cameras, dets2d), projected)

    def _update_dets(self, cameras: tuple[CameraView, ...], dets2d: tuple[Detections2D, ...]
                     ) -> tuple[Detections2D, ...]:
        """The 2D detections that feed the camera motion update: every camera's, or with
        fate.camera_update_verified only those of the cameras camera health has verified (the others' empty)."""
        if not self.cfg.fate.camera_update_verified:
            return dets2d
        return tuple(d if self.health.verified(c.name) else Detections2D.empty() for c, d in zip(cameras, dets2d))

    def _stage_3d(self, dets: Detections3D, prior_boxes: np.ndarray, free: np.ndarray, limit: np.ndarray,
                  facm: bool):
        idx = np.flatnonzero(free)
        metric = self.params.metric if facm else ("agiou_3d",) * len(CLASSES)
        rows, cols = match_3d(dets, prior_boxes[idx], self.tracks.label[idx], limit, metric,
                              self.cfg.association.center_gate, self.stats)
        return rows, idx[cols]

    def _stage_2d(self, tick: Tick, cameras, dets2d, prior: tuple[np.ndarray, np.ndarray], free: np.ndarray,
                  limit: np.ndarray, sync: bool) -> tuple[np.ndarray, np.ndarray] | None:
        """Score matches of the `free` tracks' projections to the 2D detections; returns those projections
        ((C, n, 4) boxes and validity; None without free tracks or cameras)."""
        idx = np.flatnonzero(free)
        if not len(idx) or not cameras:
            return None
        projected = project_tracks(prior[0][idx], prior[1][idx], cameras, tick.stamp,
                                   self.cfg.association.camera_time_shift, self.cfg.official.integer_pixels)
        m = match_projected(projected, self.tracks.label[idx], dets2d, limit, self.stats)
        if not len(m.track):
            return projected
        local = np.unique(m.track)
        s2d = m.best_score(len(idx))[local]
        rows = idx[local]
        tr = self.tracks
        tr.score[rows] = self.life.observe_2d(tr.score[rows], s2d, tr.label[rows], sync, self._e)
        self._record_hit(rows, UpdateKind.CAMERA_SYNC if sync else UpdateKind.CAMERA_ASYNC)
        if not sync and not self.cfg.fate.camera_motion_update:
            self.stats["camera_motion_updates_skipped"] += len(rows)
        return projected

    # ----------------------------------------------------------------- updates
    def _update_3d(self, rows: np.ndarray, dets: Detections3D, s2d: np.ndarray, kind: np.ndarray) -> None:
        """The 3D updates of tracks `rows` (distinct) by `dets`, each row's UpdateKind in `kind`."""
        if not len(rows):
            return
        tr = self.tracks
        z = np.concatenate([dets.boxes[:, :6], dets.velocity, dets.boxes[:, 6:7]], axis=1)
        update_kernel(tr.X, tr.P, rows, z, tr.label, self._class_model, self._r)
        tr.score[rows] = self.life.observe_3d(tr.score[rows], dets.score, s2d, tr.label[rows], tr.covered[rows])
        self._record_hit(rows, kind)

    def _camera_motion_update(self, tick: Tick, cameras, dets2d, projected: tuple[np.ndarray, np.ndarray] | None
                              ) -> None:
        """Async, with fate.camera_motion_update: the tracks' own 2D matches (every class under the cost limit
        fate.camera_match_limit on 1 - IoU2D, not the async score matches under theta_async) update position
        and velocity in the image plane, R = gamma C (camera_update.py). A track seen by several cameras takes
        them one after the other, in camera order; each round (every track's k-th camera) is one batch per
        motion model. `projected`: every track's projection into `cameras` (the async stage's)."""
        if projected is None:
            return
        limit = np.full(len(CLASSES), self.cfg.fate.camera_match_limit)
        m = match_projected(projected, self.tracks.label, dets2d, limit)
        if not len(m.track):
            return
        track = m.track
        order = np.lexsort((m.camera, track))
        track, camera, det_index = track[order], m.camera[order], m.det[order]
        first = np.r_[True, track[1:] != track[:-1]]
        start = np.maximum.accumulate(np.where(first, np.arange(len(track)), 0))
        rounds = np.arange(len(track)) - start                                   # k-th camera of its track
        shift = self.cfg.association.camera_time_shift
        stamps = np.array([c.stamp - tick.stamp if shift else 0.0 for c in cameras])
        det = np.zeros((len(track), 4))
        for c in np.unique(camera):
            pick = camera == c
            det[pick] = dets2d[c].boxes[det_index[pick]]
        for k in range(int(rounds.max()) + 1 if len(rounds) else 0):
            pick = np.flatnonzero(rounds == k)
            self._image_update(track[pick], RowViews.stack(cameras, camera[pick], stamps[camera[pick]]), det[pick])

    def _image_update(self, rows: np.ndarray, views: RowViews, det: np.ndarray) -> None:
        """One batch of image-plane updates: tracks `rows` (distinct) by boxes `det` in their `views`."""
        tr = self.tracks
        models = np.asarray(motion.MODELS)[self._class_model[tr.label[rows]]]
        res = image_update_rows(models, tr.X[rows], tr.P[rows], tr.label[rows], det, views, self._camera_noise)
        tr.X[rows], tr.P[rows] = res.X, res.P
        self.stats["camera_motion_updates"] += int(res.updated.sum())
        self.stats["camera_motion_gated"] += int(res.gated.sum())
        self.stats["camera_motion_unmeasured"] += int(res.unmeasured.sum())

    def _record_hit(self, rows: np.ndarray, kind: UpdateKind | np.ndarray) -> None:
        tr = self.tracks
        tr.hits[rows] += 1
        tr.miss[rows] = 0
        tr.kind[rows] = kind

    def _birth(self, dets: Detections3D, s2d: np.ndarray, covered: np.ndarray) -> None:
        n = len(dets)
        if not n:
            return
        new = TrackState(
            id=np.arange(self.next_id, self.next_id + n), label=dets.label.copy(),
            X=motion.init_rows(self._class_model[dets.label], dets.boxes, dets.velocity, DMAX),
            P=np.zeros((n, DMAX, DMAX)), score=self.life.birth_score(dets.score, s2d, dets.label, covered),
            score_sum=np.zeros(n), n_records=np.zeros(n), hits=np.ones(n, np.int64),
            miss=np.zeros(n, np.int64), age=np.zeros(n, np.int64), kind=np.full(n, UpdateKind.BIRTH, np.int8),
            out_score=np.zeros(n), out_velocity=dets.velocity.copy(), covered=covered.copy())
        self.next_id += n
        new.P[:, np.arange(DMAX), np.arange(DMAX)] = self._p0[dets.label]
        raw = self.cfg.official.raw_birth_score
        new.out_score = dets.score.copy() if raw else new.score.copy()
        self.tracks.append(new)

    # ----------------------------------------------------------------- lifecycle and output
    def _finish(self, sync: bool, posterior: tuple[np.ndarray, np.ndarray] | None = None) -> Tracks:
        """Records, deletion and the reported tracks; `posterior`: every track's output (boxes, velocities) if
        already computed (`_track_output`, elementwise: the same values as of the reported rows alone)."""
        tr = self.tracks
        born = tr.kind == UpdateKind.BIRTH
        w = 1.0 + self._e if sync else self._e         # the online average, weighted by time (fate.py)
        tr.score_sum += w * tr.score
        tr.n_records += w
        dead = self.life.dead(tr.score_sum, tr.n_records, tr.miss, tr.hits, tr.label, tr.covered) & ~born
        alive = np.flatnonzero(~dead)
        if dead.any():
            self.stats["tracks_ended"] += int(dead.sum())
            tr.keep(alive)
        confirmed = tr.hits >= self.life.min_hit[tr.label]
        report = np.flatnonzero(confirmed & (tr.miss <= self.cfg.fate.punish_num))
        if posterior is None:
            boxes, vel = self._track_output(report)
        else:
            boxes, vel = posterior[0][alive[report]], posterior[1][alive[report]]
        born = tr.kind[report] == UpdateKind.BIRTH
        vel[born] = tr.out_velocity[report[born]]
        score = np.where(born, tr.out_score[report], tr.score[report])
        score = self.life.reported(score, tr.label[report], tr.covered[report])
        return Tracks(tr.id[report].copy(), tr.label[report].copy(), np.maximum(score, 0.0), boxes, vel,
                      tr.age[report].copy(), tr.hits[report].copy(), tr.kind[report].copy())

    def _track_output(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Boxes (n, 7) and velocities (n, 2) of tracks `idx`."""
        tr = self.tracks
        models = self._class_model[tr.label[idx]]
        return output_kernel(tr.X, idx, models, motion.bicycle_slip(models, tr.X[idx]))

    def _noise_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per class, of its motion model: the diagonals of Q (C, DMAX), R (C, 9) and P0 (C, DMAX), zero past
        the model's dimension."""
        n = len(CLASSES)
        q, r, p0 = np.zeros((n, DMAX)), np.zeros((n, motion.MEAS_DIM)), np.zeros((n, DMAX))
        for c, (name, model) in enumerate(zip(CLASSES, self.params.motion_model)):
            d = motion.STATE_DIM[model]
            q[c, :d], r[c], p0[c, :d] = motion.noise(model, name)
        return q, r, p0

    def _timed(self, name: str, fn, *args):
        t0 = time.perf_counter()
        out = fn(*args)
        self.timings[name] += (time.perf_counter() - t0) * 1e3
        return out


def _concat(*dets: Detections3D) -> Detections3D:
    """The detections of `dets` in order (one of them: itself)."""
    if len(dets) == 1:
        return dets[0]
    return Detections3D(*(np.concatenate(f) for f in zip(*((d.boxes, d.velocity, d.score, d.label) for d in dets))))

