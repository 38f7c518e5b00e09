"""FusionPolyTracker end to end on scripted scenes with the real camera rig."""
import copy
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion_poly_ros.core import motion
from fusion_poly_ros.core.config import default_config, from_dict
from fusion_poly_ros.core.tracker import FusionPolyTracker
from fusion_poly_ros.core.types import CLASS_INDEX, Detections2D, Detections3D, Tick, UpdateKind
from scene import async_tick, cameras_at, sync_tick

CAR, PED, TRUCK, TRAILER = (CLASS_INDEX[c] for c in ("car", "pedestrian", "truck", "trailer"))
LABELS = np.array([CAR, PED, TRUCK])
START = np.array([[10.0, -3.0, 0.8, 1.95, 4.6, 1.7, 0.0],       # car ahead, driving away at 5 m/s
                  [12.0, 2.0, 0.9, 0.7, 0.7, 1.75, np.pi / 2],   # pedestrian ahead, walking left at 0.8 m/s
                  [-15.0, 1.0, 1.5, 2.5, 7.0, 3.0, np.pi]])      # truck behind, driving away at 4 m/s
VEL = np.array([[5.0, 0.0], [0.0, 0.8], [-4.0, 0.0]])
DROPOUT = (1.5, 2.0)                                             # sync ticks whose LiDAR frame is empty


def _truth(t):
    b = START.copy()
    b[:, :2] += VEL * t
    return b


def _scene(with_async=True):
    """Sync ticks every 0.5 s (empty during the dropout), async camera ticks in between."""
    ticks = []
    for k in range(13):
        t = 0.25 * k
        if k % 2 == 0:
            ticks.append(Tick(t, True) if t in DROPOUT else sync_tick(t, _truth(t), LABELS, velocity=VEL))
        elif with_async:
            ticks.append(async_tick(t, _truth(t), LABELS))
    return ticks


def _run(ticks, cfg=None):
    trk = FusionPolyTracker(cfg or default_config())
    return trk, [trk.step(t) for t in ticks]


def _kinds(out):
    return {int(i): UpdateKind(int(k)) for i, k in zip(out.id, out.update_kind)}


def _same(a, b):
    for name in ("id", "label", "score", "boxes", "velocity", "age", "hits", "update_kind"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


# ------------------------------------------------------------------ LiDAR dropout bridged by the cameras

def test_ids_stay_stable_through_a_lidar_dropout_bridged_by_async_matches():
    ticks = _scene(with_async=True)
    trk, outs = _run(ticks)
    for tick, out in zip(ticks, outs):
        assert out.id.tolist() == [0, 1, 2], tick.stamp            # every tick reports all three, same ids
        np.testing.assert_array_equal(out.label, LABELS)
        np.testing.assert_allclose(out.boxes[:, :2], _truth(tick.stamp)[:, :2], atol=0.05)
        kinds = set(_kinds(out).values())
        if tick.stamp == 0.0:
            assert kinds == {UpdateKind.BIRTH}
        elif not tick.sync:
            assert kinds == {UpdateKind.CAMERA_ASYNC}
        elif tick.stamp in DROPOUT:
            assert kinds == {UpdateKind.PREDICTED}                 # first miss since the async match
        else:
            assert kinds == {UpdateKind.MIX}
    assert trk.next_id == 3 and trk.stats["tracks_ended"] == 0
    assert trk.stats["async_ticks"] == 6 and trk.stats["sync_ticks"] == 7


def test_without_async_ticks_tracks_go_unreported_in_the_dropout_but_survive():
    ticks = _scene(with_async=False)
    trk, outs = _run(ticks)
    by_stamp = dict(zip([t.stamp for t in ticks], outs))
    assert set(_kinds(by_stamp[1.5]).values()) == {UpdateKind.PREDICTED}   # miss 1 <= punish_num
    assert len(by_stamp[2.0]) == 0                                         # miss 2: alive, not reported
    assert by_stamp[2.5].id.tolist() == [0, 1, 2]                          # picked up again, same ids
    assert set(_kinds(by_stamp[2.5]).values()) == {UpdateKind.MIX}
    assert trk.next_id == 3 and trk.stats["tracks_ended"] == 0


def test_async_ticks_are_ignored_when_switched_off():
    trk, outs = _run(_scene(with_async=True), default_config().with_switches(use_async=False))
    assert trk.stats["async_tick_ignored"] == 6 and trk.stats["async_ticks"] == 0
    by_stamp = {t.stamp: o for t, o in zip(_scene(with_async=True), outs)}
    assert len(by_stamp[2.0]) == 0 and by_stamp[2.5].id.tolist() == [0, 1, 2]


def test_camera_motion_update_is_a_switch_on_in_the_shipped_config():
    ticks = _scene(with_async=True)
    seen = _truth(0.25)
    seen[1, 1] += 0.3                                                       # the images see the pedestrian 0.3 m left
    ticks[1] = async_tick(0.25, seen, LABELS)
    assert default_config().fate.camera_motion_update and default_config().fate.gamma == 1.0
    raw = default_config().raw
    raw["fate"]["camera_update_verified"] = False           # at 0.25 s no camera has pairs yet (tested below)
    trk, on = _run(ticks, from_dict(raw))
    assert trk.stats["camera_motion_updates"] > 0 and "camera_motion_updates_skipped" not in trk.stats
    raw["fate"]["camera_motion_update"] = False
    trk, off = _run(ticks, from_dict(raw))
    assert trk.stats["camera_motion_updates_skipped"] == 18 and "camera_motion_updates" not in trk.stats
    assert ticks[1].stamp == 0.25 and not ticks[1].sync                    # the first async tick
    np.testing.assert_array_equal(on[0].boxes, off[0].boxes)
    moved = on[1].boxes[:, :3] - off[1].boxes[:, :3]                       # the 2D boxes moved the tracks
    assert 0.01 < moved[1, 1] < 0.3 and np.abs(moved[[0, 2]]).max() < 1e-6


def test_camera_motion_update_takes_its_own_matches_beyond_the_async_score_gate():
    """The car's images see it 0.5 m to the side: IoU about 0.7, outside the car's theta_async (0.1, IoU >= 0.9),
    so no async score match; the update's own match (1 - IoU <= camera_match_limit) still moves it."""
    ticks = _scene(with_async=True)
    seen = _truth(0.25)
    seen[0, 1] += 0.5
    ticks[1] = async_tick(0.25, seen, LABELS)
    raw = default_config().raw
    raw["fate"].update(camera_motion_update=True, gamma=1.0, camera_update_verified=False)
    moved = {}
    for limit in (0.7, 0.1):
        raw["fate"]["camera_match_limit"] = limit
        trk = FusionPolyTracker(from_dict(raw))
        out = [trk.step(t) for t in ticks[:2]]
        assert _kinds(out[1])[0] == UpdateKind.PREDICTED                   # no async score match of the car
        moved[limit] = out[1].boxes[0, 1] - _truth(0.25)[0, 1]
    assert 0.05 < moved[0.7] < 0.5 and abs(moved[0.1]) < 0.02


def test_with_camera_update_verified_only_cameras_whose_pairs_back_them_feed_the_camera_motion_update():
    """CAM_FRONT's stated extrinsic is 8 degrees off (yaw), its 2D boxes come from the true one. At the first
    async tick (0.25 s) no camera has pairs yet: with fate.camera_update_verified nothing is updated, without
    it both matched tracks are. At 0.75 s CAM_BACK is verified by its pair (the truck) and CAM_FRONT is not
    (it pairs nothing, as a camera without confident tracks in view would not): only the truck is updated."""
    error = np.eye(4)
    error[:3, :3] = Rotation.from_rotvec(np.radians([0.0, 8.0, 0.0])).as_matrix()
    ticks = [replace(t, cameras=tuple(replace(c, world_to_cam=error @ c.world_to_cam) if c.name == "CAM_FRONT"
                                      else c for c in t.cameras)) for t in _scene(with_async=True)[:4]]
    raw = default_config().raw
    assert raw["fate"]["camera_update_verified"] is True                   # shipped
    updates = {}
    for verified in (False, True):
        raw["fate"]["camera_update_verified"] = verified
        trk, counts = FusionPolyTracker(from_dict(raw)), []
        for tick in ticks:
            before = trk.stats["camera_motion_updates"]
            trk.step(tick)
            counts.append(trk.stats["camera_motion_updates"] - before)
        updates[verified] = counts
        assert trk.health.verified("CAM_BACK") and not trk.health.verified("CAM_FRONT")
        assert trk.health.report()["CAM_FRONT"]["pairs"] == 0
    assert updates[False] == [0, 2, 0, 2] and updates[True] == [0, 0, 0, 1]


def test_a_sync_ticks_health_observation_waits_for_settle_and_changes_nothing():
    """step leaves a sync tick's camera-health observation pending (the node publishes first, then settles);
    a tracker settled after every step and one never settled (its next step and reads of `health` settle it)
    give the same tracks and the same health."""
    settled, lazy = FusionPolyTracker(default_config()), FusionPolyTracker(default_config())
    for tick in _scene(with_async=True):
        before = settled.timings["health"]
        out, other = settled.step(tick), lazy.step(tick)
        assert settled.timings["health"] == before                    # not observed during the step
        settled.settle()
        assert (settled.timings["health"] > before) == tick.sync           # every sync tick observes
        np.testing.assert_array_equal(out.id, other.id)
        np.testing.assert_array_equal(out.boxes, other.boxes)
    assert str(settled.health.report()) == str(lazy.health.report())
    assert settled.health.report()["CAM_FRONT"]["pairs"] > 0


# ------------------------------------------------------------------ determinism and reset

def test_two_runs_are_identical_and_reset_starts_over_with_fresh_ids():
    ticks = _scene()
    trk, first = _run(ticks)
    _, second = _run(ticks)
    for a, b in zip(first, second):
        _same(a, b)
    stats = dict(trk.stats)
    ids_used = trk.next_id
    assert ids_used > 0
    trk.reset()
    assert len(trk.tracks) == 0 and trk.next_id == ids_used and not trk.stats
    again = [trk.step(t) for t in ticks]                 # the first stamp (0.0) is accepted after reset
    for a, b in zip(first, again):                       # same tracks, ids continued: none is reused
        np.testing.assert_array_equal(b.id, a.id + ids_used)
        _same(a, replace(b, id=b.id - ids_used))
    assert dict(trk.stats) == stats


# ------------------------------------------------------------------ bad input

def test_out_of_order_and_duplicate_stamps_are_dropped_and_counted():
    ticks = _scene()
    trk = FusionPolyTracker(default_config())
    reference = _run(ticks)[1]
    for k, tick in enumerate(ticks):
        out = trk.step(tick)
        _same(out, reference[k])
        if k in (2, 5):
            trk.step(tick)                               # duplicate
            trk.step(replace(tick, stamp=tick.stamp - 0.1))   # older than the previous tick
            trk.step(Tick(float("nan"), True))           # no usable stamp
    assert trk.stats["tick_not_after_previous"] == 4 and trk.stats["tick_bad_stamp"] == 2
    assert trk.next_id == 3


def test_nan_first_stamp_does_not_block_the_tracker():
    trk = FusionPolyTracker(default_config())
    trk.step(Tick(float("nan"), True, Detections3D(START[:1], VEL[:1], [0.8], [CAR])))
    assert len(trk.tracks) == 0
    out = trk.step(sync_tick(0.0, START[:1], [CAR]))
    assert len(out) == 1 and trk.stats["tick_bad_stamp"] == 1


def test_empty_ticks():
    trk = FusionPolyTracker(default_config())
    assert len(trk.step(Tick(0.0, True))) == 0
    assert len(trk.step(Tick(0.25, False))) == 0
    out = trk.step(sync_tick(0.5, START, LABELS, velocity=VEL))
    assert len(out) == 3
    out = trk.step(Tick(0.75, False))
    assert set(_kinds(out).values()) == {UpdateKind.PREDICTED}
    out = trk.step(Tick(1.0, True, Detections3D.empty(), ()))
    assert set(_kinds(out).values()) == {UpdateKind.PREDICTED}


def test_nan_and_negative_size_detections_are_cleaned_and_counted():
    boxes = np.vstack([START, START[:1], START[:1]])
    boxes[3, 0] = np.nan
    boxes[4, 4] = -4.6
    labels = np.r_[LABELS, CAR, CAR]
    cams = cameras_at(0.0, START, LABELS)
    front = next(i for i, c in enumerate(cams) if c.name == "CAM_FRONT")
    d = cams[front].dets
    cams = list(cams)
    cams[front] = replace(cams[front], dets=Detections2D(np.vstack([d.boxes, [np.nan, 0, 10, 10]]),
                                                         np.r_[d.score, 0.5], np.r_[d.label, CAR]))
    tick = Tick(0.0, True, Detections3D(boxes, None, np.full(5, 0.8), labels), tuple(cams))
    trk = FusionPolyTracker(default_config())
    out = trk.step(tick)
    assert len(out) == 3 and np.isfinite(out.boxes).all()
    assert trk.stats["3d_non_finite"] == 1 and trk.stats["3d_non_positive_size"] == 1
    assert trk.stats["2d_non_finite"] == 1
    assert trk.stats["gaam_refined"] == 3                          # the clean boxes were still fused


@pytest.mark.parametrize("spoil", [
    lambda c: replace(c, K=np.full((3, 3), np.nan)),
    lambda c: replace(c, world_to_cam=np.where(np.eye(4) > 0, np.inf, 0.0)),
    lambda c: replace(c, width=0),
    lambda c: replace(c, height=-900),
])
def test_camera_with_bad_calibration_is_skipped_and_counted(spoil):
    tick = sync_tick(0.0, START, LABELS, velocity=VEL)
    front = next(i for i, c in enumerate(tick.cameras) if c.name == "CAM_FRONT")
    cams = tuple(spoil(c) if i == front else c for i, c in enumerate(tick.cameras))
    trk = FusionPolyTracker(default_config())
    out = trk.step(replace(tick, cameras=cams))
    assert trk.stats["camera_bad_calibration"] == 1
    assert len(out) == 3
    # boxes seen only by the front camera are not fused (the car is also partly in CAM_FRONT_RIGHT)
    seen_elsewhere = sum(len(c.dets) for i, c in enumerate(tick.cameras) if i != front)
    assert seen_elsewhere == 2 and trk.stats["gaam_refined"] == seen_elsewhere
    # the next tick with good cameras fuses all three
    out = trk.step(sync_tick(0.5, _truth(0.5), LABELS, velocity=VEL))
    assert set(_kinds(out).values()) == {UpdateKind.MIX}


# ------------------------------------------------------------------ time steps

def _trailer_after(cfg, gap):
    box = np.array([[20.0, 5.0, 1.5, 2.5, 10.0, 3.5, 0.0]])
    trk = FusionPolyTracker(cfg)
    trk.step(sync_tick(0.0, box, [TRAILER], velocity=[[4.0, 0.0]], cams=False))
    out = trk.step(Tick(gap, True))
    assert out.update_kind.tolist() == [UpdateKind.PREDICTED]
    return out.boxes[0, 0] - box[0, 0], trk


@pytest.mark.parametrize("gap", [0.3, 1.0])
def test_official_fixed_dt(gap):
    raw = copy.deepcopy(default_config().raw)
    raw["official"]["fixed_dt"] = True
    moved, _ = _trailer_after(from_dict(raw), gap)
    assert moved == pytest.approx(4.0 * 0.25)                  # high mode: 0.25 s per tick whatever the stamps
    raw["switches"]["use_async"] = False
    moved, _ = _trailer_after(from_dict(raw), gap)
    assert moved == pytest.approx(4.0 * 0.5)                   # low mode: 0.5 s


@pytest.mark.parametrize("official", [False, True])
def test_official_sync_covariance(official):
    """Official: P = F P F' + Q (Q unscaled) at sync ticks only; default: at every tick, Q scaled by dt / 0.5 s."""
    raw = copy.deepcopy(default_config().raw)
    raw["official"]["sync_covariance"] = official
    trk = FusionPolyTracker(from_dict(raw))
    box = np.array([[20.0, 5.0, 1.5, 2.5, 10.0, 3.5, 0.0]])
    trk.step(sync_tick(0.0, box, [TRAILER], velocity=[[4.0, 0.0]], cams=False))
    d = motion.STATE_DIM["CV"]
    x0, p0 = trk.tracks.X[0, :d].copy(), trk.tracks.P[0, :d, :d].copy()
    q = np.diag(motion.noise("CV", "trailer")[0])
    trk.step(Tick(0.25, False))                                 # a camera-only tick without cameras
    _, f = motion.predict("CV", x0[None], 0.25)
    p_async = trk.tracks.P[0, :d, :d].copy()
    np.testing.assert_allclose(p_async, p0 if official else f[0] @ p0 @ f[0].T + 0.5 * q)
    x1 = trk.tracks.X[0, :d].copy()
    trk.step(Tick(0.5, True))
    _, f = motion.predict("CV", x1[None], 0.25)
    np.testing.assert_allclose(trk.tracks.P[0, :d, :d], f[0] @ p_async @ f[0].T + (1.0 if official else 0.5) * q)


@pytest.mark.parametrize("gap", [0.3, 1.0])
def test_default_uses_real_dt(gap):
    moved, trk = _trailer_after(default_config(), gap)
    assert moved == pytest.approx(4.0 * gap)
    assert trk.stats["dt_clipped"] == 0


def test_long_gap_is_clipped_to_max_dt_and_counted():
    cfg = default_config()
    moved, trk = _trailer_after(cfg, 5.0)
    assert moved == pytest.approx(4.0 * cfg.timing.max_dt)
    assert trk.stats["dt_clipped"] == 1


# ------------------------------------------------------------------ reported kinds

def test_reported_update_kinds():
    car = START[:1]
    trk = FusionPolyTracker(default_config())
    seq = [
        (sync_tick(0.0, car, [CAR]), UpdateKind.BIRTH),
        (sync_tick(0.5, car, [CAR]), UpdateKind.MIX),
        (sync_tick(1.0, car, [CAR], cams=False), UpdateKind.LIDAR),
        (Tick(1.5, True, cameras=cameras_at(1.5, car, np.array([CAR]))), UpdateKind.CAMERA_SYNC),
        (async_tick(1.75, car, [CAR]), UpdateKind.CAMERA_ASYNC),
        (Tick(2.0, True), UpdateKind.PREDICTED),
        (Tick(2.25, False), UpdateKind.PREDICTED),
    ]
    for tick, kind in seq:
        out = trk.step(tick)
        assert _kinds(out) == {0: kind}, tick.stamp
    hits = trk.step(Tick(2.5, True))
    assert len(hits) == 0                                          # second missed sync tick: not reported
    assert trk.tracks.hits.tolist() == [5]                         # birth + mix + lidar + camera sync + async


def test_one_tick_updates_stage_1_and_stage_2_matches_and_births_the_rest():
    """Two cars, the second out of every camera's view at 0.5 s, and a third car new at 0.5 s: one tick updates
    the first by its mix detection, the second by its pure 3D one, and births the third."""
    cars = np.array([[10.0, -3.0, 0.8, 1.95, 4.6, 1.7, 0.0], [-20.0, 6.0, 0.8, 1.95, 4.6, 1.7, 0.0],
                     [25.0, 8.0, 0.8, 1.95, 4.6, 1.7, 0.0]])
    labels = np.full(3, CAR)
    trk = FusionPolyTracker(default_config())
    trk.step(sync_tick(0.0, cars[:2], labels[:2]))
    trk.step(sync_tick(0.5, cars, labels, visible=np.array([True, False, True])))
    tr = trk.tracks
    assert tr.id.tolist() == [0, 1, 2]
    assert [UpdateKind(int(k)) for k in tr.kind] == [UpdateKind.MIX, UpdateKind.LIDAR, UpdateKind.BIRTH]
    assert tr.hits.tolist() == [2, 2, 1] and tr.miss.tolist() == [0, 0, 0]
    np.testing.assert_allclose(tr.X[:2, :3], cars[:2, :3], atol=1e-6)       # updated onto unmoved boxes
