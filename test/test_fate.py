"""FATE scores and lifecycle with the real car numbers, step by step, and the count-based baseline."""
import copy

import numpy as np
import pytest

from fusion_poly_ros.core.config import default_config, from_dict
from fusion_poly_ros.core.fate import Lifecycle, fused_score, noisy_or
from fusion_poly_ros.core.tracker import FusionPolyTracker
from fusion_poly_ros.core.types import CLASS_INDEX, Tick, UpdateKind
from scene import async_tick, sync_tick

CAR = CLASS_INDEX["car"]
SIGMA_SYNC, SIGMA_ASYNC, ALPHA, BETA, THETA_DEL = 0.45, 0.8, 0.7, 0.45, 0.07
BOX = np.array([[15.0, 0.0, 0.8, 1.95, 4.6, 1.7, 0.0]])      # stationary car ahead, seen by CAM_FRONT
LABEL = np.array([CAR])
S2D = 0.9                                                     # 2D score of scene.cameras_at


def _or(p, o):
    return 1.0 - (1.0 - p) * (1.0 - o)


def _only(out):
    assert len(out) == 1
    return float(out.score[0]), UpdateKind(int(out.update_kind[0]))


def test_car_numbers_are_the_reference_ones():
    p = default_config().classes
    assert (p.sigma_sync[CAR], p.sigma_async[CAR], p.alpha[CAR], p.beta[CAR], p.theta_del[CAR]) == (
        SIGMA_SYNC, SIGMA_ASYNC, ALPHA, BETA, THETA_DEL)


def test_lifecycle_equations():
    life = Lifecycle(default_config())
    lab = np.array([CAR])
    s = life.birth_score(np.array([0.8]), np.array([0.9]), lab)
    assert s[0] == pytest.approx(ALPHA * 0.8 + (1 - ALPHA) * 0.9)
    assert life.birth_score(np.array([0.8]), np.array([0.0]), lab)[0] == pytest.approx(ALPHA * 0.8)
    assert life.predict(s, lab, sync=True)[0] == pytest.approx(SIGMA_SYNC * s[0])
    assert life.predict(s, lab, sync=False)[0] == pytest.approx(SIGMA_ASYNC * s[0])
    sp = np.array([0.4])
    assert life.observe_3d(sp, np.array([0.6]), np.array([0.9]), lab)[0] == pytest.approx(
        _or(0.4, ALPHA * 0.6 + (1 - ALPHA) * 0.9))
    assert life.observe_3d(sp, np.array([0.6]), np.array([0.0]), lab)[0] == pytest.approx(_or(0.4, ALPHA * 0.6))
    assert life.observe_2d(sp, np.array([0.9]), lab, sync=True)[0] == pytest.approx(_or(0.4, (1 - ALPHA) * 0.9))
    assert life.observe_2d(sp, np.array([0.9]), lab, sync=False)[0] == pytest.approx(_or(0.4, BETA * 0.9))
    np.testing.assert_allclose(fused_score(np.array([1.0]), np.array([0.0]), np.array([0.25])), [0.25])
    np.testing.assert_allclose(noisy_or(np.array([0.5, 0.0]), np.array([0.5, 0.3])), [0.75, 0.3])


def test_lifecycle_deletion_rules():
    life = Lifecycle(default_config())
    lab = np.full(4, CAR)
    # average = score_sum / n_records against theta_del 0.07 (strict <); max_age 100 missed sync ticks
    dead = life.dead(np.array([0.71, 0.69, 5.0, 5.0]), np.array([10, 10, 10, 10]), np.array([1, 1, 99, 100]),
                     np.ones(4, int), lab)
    assert dead.tolist() == [False, True, False, True]


def test_score_sequence_through_the_tracker():
    """Scores tick by tick; time counts in units of 0.25 s (e): a sync tick 0.5 s after the previous tick
    decays sigma_sync sigma_async (the async share of the empty interval) and its record weighs 2. The official
    rule (coverage off): a LiDAR-only match or a miss counts the same with or without cameras."""
    trk = FusionPolyTracker(default_config().with_switches(coverage=False))
    # birth from a mix detection: alpha s3D + (1 - alpha) s2D, reported as such outside compat mode
    s, kind = _only(trk.step(sync_tick(0.0, BOX, LABEL, scores=[0.8])))
    want = ALPHA * 0.8 + (1 - ALPHA) * S2D
    assert kind is UpdateKind.BIRTH and s == pytest.approx(want)
    records, weights = [want], [1.0]
    # async tick: sigma_async prediction, Noisy-OR with beta s2D
    s, kind = _only(trk.step(async_tick(0.25, BOX, LABEL)))
    want = _or(SIGMA_ASYNC * want, BETA * S2D)
    assert kind is UpdateKind.CAMERA_ASYNC and s == pytest.approx(want)
    records.append(want)
    weights.append(1.0)
    # sync tick 0.25 s later, LiDAR only: stage 2, Noisy-OR with alpha s3D
    s, kind = _only(trk.step(sync_tick(0.5, BOX, LABEL, scores=[0.6], cams=False)))
    want = _or(SIGMA_SYNC * want, ALPHA * 0.6)
    assert kind is UpdateKind.LIDAR and s == pytest.approx(want)
    records.append(want)
    weights.append(1.0)
    # sync tick 0.5 s later, cameras only: stage 3, Noisy-OR with (1 - alpha) s2D
    cams = sync_tick(1.0, BOX, LABEL).cameras
    s, kind = _only(trk.step(Tick(1.0, True, cameras=cams)))
    want = _or(SIGMA_SYNC * SIGMA_ASYNC * want, (1 - ALPHA) * S2D)
    assert kind is UpdateKind.CAMERA_SYNC and s == pytest.approx(want)
    records.append(want)
    weights.append(2.0)
    # sync tick with a mix detection: Noisy-OR with the fused score
    s, kind = _only(trk.step(sync_tick(1.5, BOX, LABEL, scores=[0.5])))
    want = _or(SIGMA_SYNC * SIGMA_ASYNC * want, ALPHA * 0.5 + (1 - ALPHA) * S2D)
    assert kind is UpdateKind.MIX and s == pytest.approx(want)
    records.append(want)
    weights.append(2.0)
    # missed sync ticks: decay, reported once (punish_num 1), deleted when the time-weighted online average of
    # all records (async ones included) falls below theta_del
    t, misses = 1.5, 0
    while True:
        t += 0.5
        misses += 1
        want *= SIGMA_SYNC * SIGMA_ASYNC
        records.append(want)
        weights.append(2.0)
        out = trk.step(Tick(t, True))
        alive = np.average(records, weights=weights) >= THETA_DEL
        if misses == 1:
            s, kind = _only(out)
            assert kind is UpdateKind.PREDICTED and s == pytest.approx(want)
        else:
            assert len(out) == 0
        assert len(trk.tracks) == int(alive)
        if not alive:
            break
    # weighted sum 4.49 of the observed records over weight 7, plus the geometric tail (0.76 in all), weight 2
    # per missed tick: 5.25 / (7 + 2 m) < 0.07 first for m = 35
    assert misses == 35 and trk.stats["tracks_ended"] == 1


def test_rate_invariant_decay_and_evidence():
    """Five async ticks standing for 1/5 mid frame each decay and observe like the one official mid frame; a
    sync tick whose interval had no async tick decays for the missing mid frame too."""
    life = Lifecycle(default_config())
    lab = np.array([CAR])
    s = np.array([0.6])
    fast, obs = s, s
    for _ in range(5):
        fast = life.predict(fast, lab, sync=False, e=0.2)
        obs = life.observe_2d(obs, np.array([S2D]), lab, sync=False, e=0.2)
    assert fast[0] == pytest.approx(life.predict(s, lab, sync=False)[0]) == pytest.approx(SIGMA_ASYNC * 0.6)
    assert 1 - obs[0] == pytest.approx((1 - s[0]) * (1 - BETA * S2D))
    assert life.predict(fast, lab, sync=True, e=0.0)[0] == pytest.approx(SIGMA_SYNC * SIGMA_ASYNC * 0.6)
    assert life.predict(s, lab, sync=True, e=1.0)[0] == pytest.approx(SIGMA_SYNC * SIGMA_ASYNC * 0.6)


@pytest.mark.parametrize("rate_hz,e", [(4.0, 1.0), (6.0, 0.5), (12.0, 0.2)])
def test_an_async_tick_stands_for_its_share_of_the_interval(rate_hz, e):
    trk = FusionPolyTracker(default_config())
    trk.step(sync_tick(0.0, BOX, LABEL))
    stamps = np.arange(1, int(round(rate_hz / 2))) / rate_hz
    for t in stamps:
        trk.step(Tick(float(t), False))
        assert trk._e == pytest.approx(e)
    trk.step(Tick(0.5, True))
    assert trk._e == pytest.approx(0.0, abs=1e-9)
    trk.step(Tick(1.0, True))                                   # an interval without async ticks
    assert trk._e == pytest.approx(1.0)


def test_pure_3d_birth_and_compat_birth_score():
    trk = FusionPolyTracker(default_config().with_switches(coverage=True))
    # cameras deliver, one covers the car but detects nothing: the missing 2D box counts (alpha s3D)
    s, _ = _only(trk.step(sync_tick(0.0, BOX, LABEL, scores=[0.8], visible=np.array([False]))))
    assert s == pytest.approx(ALPHA * 0.8)
    # no camera delivered: nothing could have confirmed it, the 3D score stands alone
    aware = FusionPolyTracker(default_config().with_switches(coverage=True))
    s, _ = _only(aware.step(sync_tick(0.0, BOX, LABEL, scores=[0.8], cams=False)))
    assert s == pytest.approx(0.8)
    raw = copy.deepcopy(default_config().raw)
    raw["official"]["raw_birth_score"] = True
    compat = FusionPolyTracker(from_dict(raw))
    s, _ = _only(compat.step(sync_tick(0.0, BOX, LABEL, scores=[0.8])))
    assert s == pytest.approx(0.8)                               # official: the raw s3D at birth
    # the internal score is still the fused one: the next prediction decays alpha s3D + (1 - alpha) s2D
    blind = sync_tick(0.5, BOX, LABEL, visible=np.array([False])).cameras
    s, kind = _only(compat.step(Tick(0.5, True, cameras=blind)))
    # (a sync tick after an interval without async ticks also stands for its mid frame: sigma_async once)
    fused = ALPHA * 0.8 + (1 - ALPHA) * S2D
    assert kind is UpdateKind.PREDICTED and s == pytest.approx(SIGMA_SYNC * SIGMA_ASYNC * fused)


def test_async_ticks_do_not_count_as_misses():
    trk = FusionPolyTracker(default_config().with_switches(coverage=False))
    trk.step(sync_tick(0.0, BOX, LABEL))
    trk.step(Tick(0.25, False))                                  # async, nothing seen
    assert trk.tracks.miss.tolist() == [0]
    s, kind = _only(trk.step(Tick(0.5, True)))                   # first missed sync tick: still reported
    assert kind is UpdateKind.PREDICTED
    assert s == pytest.approx(SIGMA_SYNC * SIGMA_ASYNC * (ALPHA * 0.8 + (1 - ALPHA) * S2D))   # e = 1 each


def _config_with(edit):
    raw = copy.deepcopy(default_config().raw)
    edit(raw)
    return from_dict(raw)


def test_max_age_deletes_before_the_average_does():
    cfg = _config_with(lambda r: r["classes"]["car"].update(max_age=3))
    trk = FusionPolyTracker(cfg)
    trk.step(sync_tick(0.0, BOX, LABEL, scores=[0.9]))
    for k in (1, 2):
        trk.step(Tick(0.5 * k, True))
        assert len(trk.tracks) == 1
    trk.step(Tick(1.5, True))
    assert len(trk.tracks) == 0                                  # 3 missed sync ticks, average still ~0.37


def test_baseline_count_based_deletion():
    cfg = default_config().with_switches(fate=False)
    max_age = cfg.baseline.max_age
    assert max_age == 6
    trk = FusionPolyTracker(cfg)
    s, _ = _only(trk.step(sync_tick(0.0, BOX, LABEL, scores=[0.05])))
    assert s == pytest.approx(0.05)                              # no fused score, no score-based deletion
    s, kind = _only(trk.step(sync_tick(0.5, BOX, LABEL, scores=[0.05])))
    assert kind is UpdateKind.MIX and s == pytest.approx(0.05)
    for k in range(1, max_age + 1):
        trk.step(Tick(0.5 + 0.5 * k, True))
        assert len(trk.tracks) == (1 if k < max_age else 0), k


def test_reported_scores_scale_only_uncovered_tracks_by_their_class_factor():
    life = Lifecycle(default_config())
    bike, p = CLASS_INDEX["bicycle"], default_config().classes
    assert (p.score_scale_uncovered[bike], p.score_scale_uncovered[CAR]) == (0.5, 1.0)
    got = life.reported(np.array([0.8, 0.8, 0.6]), np.array([bike, CAR, bike]), np.array([False, False, True]))
    assert got.tolist() == pytest.approx([0.4, 0.8, 0.6])
