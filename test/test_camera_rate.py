"""Camera rate: the lifecycle gives nearly the same scores at 4 and 12 images per second, and the image-plane
update carries a stopping pedestrian through a LiDAR dropout."""
import copy

import numpy as np
import pytest

from fusion_poly_ros.core.config import default_config, from_dict
from fusion_poly_ros.core.tracker import FusionPolyTracker
from fusion_poly_ros.core.types import CLASS_INDEX, Tick
from scene import async_tick, sync_tick

CAR, PED, TRUCK = (CLASS_INDEX[c] for c in ("car", "pedestrian", "truck"))
LABELS = np.array([CAR, PED, TRUCK])
SIGMA_ASYNC_CAR = 0.8                                          # sigma_async of cars (config/nuscenes.yaml)
START = np.array([[10.0, -3.0, 0.8, 1.95, 4.6, 1.7, 0.0],
                  [12.0, 2.0, 0.9, 0.7, 0.7, 1.75, np.pi / 2],
                  [-15.0, 1.0, 1.5, 2.5, 7.0, 3.0, np.pi]])
VEL = np.array([[5.0, 0.0], [0.0, 0.8], [-4.0, 0.0]])
LIDAR_DROPOUT = (2.0, 3.5)          # s: no 3D detections in [start, end)
GONE = 5.0                          # s: the pedestrian leaves every sensor


def _config(update: bool):
    raw = copy.deepcopy(default_config().raw)
    raw["fate"]["camera_motion_update"] = update
    raw["fate"]["camera_update_verified"] = False        # the update from every camera (the filter: test_tracker)
    return from_dict(raw)


def _truth(t):
    b = START.copy()
    b[:, :2] += VEL * t
    return b


def _present(t):
    return np.array([True, t < GONE, True])


def _ticks(rate_hz: float, duration: float = 8.0):
    """Sync ticks every 0.5 s, camera-only ticks at `rate_hz` in between."""
    out, per = [], int(round(rate_hz / 2))
    for k in range(int(duration * 2)):
        t0 = 0.5 * k
        keep = _present(t0)
        lidar = not LIDAR_DROPOUT[0] <= t0 < LIDAR_DROPOUT[1]
        tick = sync_tick(t0, _truth(t0)[keep], LABELS[keep], velocity=VEL[keep])
        out.append(tick if lidar else Tick(t0, True, cameras=tick.cameras))
        for j in range(1, per):
            t = t0 + 0.5 * j / per
            out.append(async_tick(t, _truth(t), LABELS, visible=_present(t)))
    return out


def _sync_scores(rate_hz: float, update: bool = False):
    """Per sync tick: {track id: score}."""
    trk = FusionPolyTracker(_config(update))
    scores = []
    for tick in _ticks(rate_hz):
        out = trk.step(tick)
        if tick.sync:
            scores.append({int(i): float(s) for i, s in zip(out.id, out.score)})
    return scores, trk


def test_scores_at_4_and_12_hz_are_nearly_the_same_with_the_motion_update_off():
    slow, _ = _sync_scores(4.0)
    fast, _ = _sync_scores(12.0)
    assert [sorted(s) for s in slow] == [sorted(f) for f in fast]      # same tracks reported at every keyframe
    diff = max(abs(s[i] - f[i]) for s, f in zip(slow, fast) for i in s)
    assert diff < 0.05
    # the pedestrian, gone at 5 s, is deleted at the same keyframe at both rates
    assert [0 in s and 1 in s for s in slow] == [0 in f and 1 in f for f in fast]


def test_without_rate_invariance_the_12_hz_stream_would_inflate_the_scores():
    """The same scene with the official per-tick rule (every tick counts 0.25 s) drifts far apart."""
    raw = copy.deepcopy(default_config().raw)
    raw["official"].update(fixed_dt=True, sync_covariance=True, tick_records=True)   # every tick is a 0.25 s step
    trk_slow, trk_fast = FusionPolyTracker(from_dict(raw)), FusionPolyTracker(from_dict(raw))
    slow = [trk_slow.step(t) for t in _ticks(4.0)]
    fast = [trk_fast.step(t) for t in _ticks(12.0)]
    slow_ped = [float(o.score[o.id == 1][0]) for o, t in zip(slow, _ticks(4.0)) if t.sync and 1 in o.id]
    fast_ped = [float(o.score[o.id == 1][0]) for o, t in zip(fast, _ticks(12.0)) if t.sync and 1 in o.id]
    n = min(len(slow_ped), len(fast_ped))
    assert max(abs(a - b) for a, b in zip(slow_ped[:n], fast_ped[:n])) > 0.05


def _stopping_pedestrian(t):
    """A pedestrian 10 m ahead walking right at 1.4 m/s who stops at t = 2 s."""
    return np.array([[10.0, 1.0 - 1.4 * min(t, 2.0), 0.9, 0.7, 0.7, 1.75, -np.pi / 2]])


def _turn_error(update: bool, rate_hz: float = 12.0) -> tuple[float, int, FusionPolyTracker]:
    """Largest position error of the track (its state, reported or not) and the keyframes reporting it."""
    trk = FusionPolyTracker(_config(update))
    label = np.array([PED])
    per = int(round(rate_hz / 2))
    err, reported = 0.0, 0
    for k in range(8):
        t0 = 0.5 * k
        box = _stopping_pedestrian(t0)
        vel = (_stopping_pedestrian(t0 + 0.01)[:, :2] - box[:, :2]) / 0.01
        tick = sync_tick(t0, box, label, velocity=vel)
        out = trk.step(tick if t0 < 2.0 else Tick(t0, True, cameras=tick.cameras))
        reported += out.id.tolist() == [0]
        assert trk.tracks.id.tolist() == [0]
        err = max(err, float(np.hypot(*(trk.tracks.X[0, :2] - box[0, :2]))))
        for j in range(1, per):
            t = t0 + 0.5 * j / per
            trk.step(async_tick(t, _stopping_pedestrian(t), label))
    return err, reported, trk


def test_the_image_plane_update_follows_a_stopping_pedestrian_through_a_lidar_dropout():
    off, seen_off, _ = _turn_error(False)
    on, seen_on, trk = _turn_error(True)
    assert trk.stats["camera_motion_updates"] == 40                # every async tick
    assert off > 1.5                                          # pure prediction walks on
    assert on < 0.5 * off
    assert seen_on == 8 > seen_off                            # and the track stays matched and reported


@pytest.mark.parametrize("official", [False, True])
def test_official_tick_records(official):
    """A 12 Hz camera-only tick stands for 1/5 of a mid frame (score decay sigma_async^0.2, record weight 0.2);
    with official.tick_records it counts as a whole one, as every official mid frame does."""
    raw = copy.deepcopy(default_config().raw)
    raw["official"]["tick_records"] = official
    raw["switches"]["coverage"] = False        # the official rule: an async tick decays even an unseen track
    trk = FusionPolyTracker(from_dict(raw))
    car = np.array([[10.0, -3.0, 0.8, 1.95, 4.6, 1.7, 0.0]])
    trk.step(sync_tick(0.0, car, np.array([CAR]), cams=False))
    s0 = float(trk.tracks.score[0])
    assert (trk.tracks.score_sum[0], trk.tracks.n_records[0]) == pytest.approx((s0, 1.0))
    trk.step(Tick(1.0 / 12.0, False))                           # no camera delivered: pure prediction
    e = 1.0 if official else (1.0 / 12.0) / (0.5 - 1.0 / 12.0)
    s1 = s0 * SIGMA_ASYNC_CAR ** e
    assert trk.tracks.score[0] == pytest.approx(s1)
    assert (trk.tracks.score_sum[0], trk.tracks.n_records[0]) == pytest.approx((s0 + e * s1, 1.0 + e))
