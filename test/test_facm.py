"""FACM: which stage matches what, the async stage, the gates, and the single-stage ablation."""
from dataclasses import replace

import numpy as np
import pytest

from fusion_poly_ros.core.config import default_config, from_dict
from fusion_poly_ros.core.facm import gated_cost_3d, match_2d, match_3d
from fusion_poly_ros.core.geometry import agiou_3d, agiou_bev, center_distance
from fusion_poly_ros.core.tracker import FusionPolyTracker
from fusion_poly_ros.core.types import CLASS_INDEX, Detections2D, Detections3D, Tick, UpdateKind
from scene import cameras_at, sync_tick

CFG = default_config()
P = CFG.classes
CAR, PED, TRUCK = CLASS_INDEX["car"], CLASS_INDEX["pedestrian"], CLASS_INDEX["truck"]
A = np.array([15.0, 0.0, 0.8, 1.95, 4.6, 1.7, 0.0])        # ahead (CAM_FRONT)
B = np.array([15.0, 2.2, 0.8, 1.95, 4.6, 1.7, 0.0])        # beside A, 2.2 m to the left
C = np.array([-12.0, 0.0, 0.8, 1.95, 4.6, 1.7, 0.0])       # behind (CAM_BACK)


def _kinds(out) -> dict:
    return {int(i): UpdateKind(int(k)) for i, k in zip(out.id, out.update_kind)}


def _born(trk, boxes, labels):
    out = trk.step(sync_tick(0.0, boxes, labels, cams=False))
    assert len(out) == len(boxes) and set(_kinds(out).values()) == {UpdateKind.BIRTH}
    return out


def _tick_with(stamp, boxes3d, labels3d, boxes2d, labels2d, visible=None):
    """A sync tick whose 3D detections and camera detections are given separately."""
    cams = cameras_at(stamp, np.asarray(boxes2d).reshape(-1, 7), np.asarray(labels2d), visible)
    boxes3d = np.asarray(boxes3d, float).reshape(-1, 7)
    dets = Detections3D(boxes3d, None, np.full(len(boxes3d), 0.8), np.asarray(labels3d))
    return Tick(stamp, True, dets, cams)


# ------------------------------------------------------------------ the gated cost

def test_gated_cost_kernel_equals_the_dense_numpy_reference():
    """gated_cost_3d (compiled) against numpy's dense A-gIoU in 3D or BEV per class, class gate and strict
    centre-distance gate (height counts), on crowded random boxes with pairs exactly at the gate."""
    rng = np.random.default_rng(3)
    n, m = 80, 120
    a = np.c_[rng.uniform(-8, 8, (n, 2)), rng.uniform(-1, 1, n), rng.uniform(0.5, 5, (n, 3)), rng.uniform(-4, 4, n)]
    b = np.c_[rng.uniform(-8, 8, (m, 2)), rng.uniform(-1, 1, m), rng.uniform(0.5, 5, (m, 3)), rng.uniform(-4, 4, m)]
    b[0, :3] = a[0, :3] + [0.0, 3.0, 4.0]                      # exactly 5 m apart: gated out
    la, lb = rng.integers(0, 7, n), rng.integers(0, 7, m)
    la[0] = lb[0]
    metric = P.metric
    bev = np.array([metric[c] == "agiou_bev" for c in la])
    want = 1.0 - np.where(bev[:, None], agiou_bev(a, b), agiou_3d(a, b))
    want[(la[:, None] != lb[None, :]) | ~(center_distance(a, b) < 5.0)] = np.inf
    got = gated_cost_3d(a, la, b, lb, metric, 5.0)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert np.isinf(got[0, 0]) and 100 < np.isfinite(got).sum() < n * m / 4 and bev.any() and not bev.all()
    assert gated_cost_3d(a[:0], la[:0], b, lb, metric, 5.0).shape == (0, m)


# ------------------------------------------------------------------ each stage is needed

def test_each_stage_matches_its_group():
    trk = FusionPolyTracker(CFG)
    _born(trk, np.stack([A, B, C]), [CAR, CAR, CAR])         # ids 0 (A), 1 (B), 2 (C)
    # A: 3D + 2D (mix); between A and B a pure-3D box that prefers A (1.0 m off) over B (1.2 m off);
    # C: only its 2D box
    pure = A.copy()
    pure[1] = 1.0
    tick = _tick_with(0.5, np.stack([A, pure]), [CAR, CAR], np.stack([A, C]), [CAR, CAR])
    out = trk.step(tick)
    assert _kinds(out) == {0: UpdateKind.MIX, 1: UpdateKind.LIDAR, 2: UpdateKind.CAMERA_SYNC}
    assert trk.next_id == 3                                   # nothing left over to give birth
    # B's filtered position moved towards the pure-3D box it was given
    b = out.boxes[out.id == 1][0]
    assert 1.0 < b[1] < 2.2


def test_stage_2_alone_would_take_the_nearer_track():
    trk = FusionPolyTracker(CFG)
    _born(trk, np.stack([A, B]), [CAR, CAR])
    pure = A.copy()
    pure[1] = 1.0
    out = trk.step(_tick_with(0.5, pure, [CAR], np.zeros((0, 7)), []))
    assert _kinds(out) == {0: UpdateKind.LIDAR, 1: UpdateKind.PREDICTED}


def test_mix_detection_without_track_is_born_and_2d_never_gives_birth():
    trk = FusionPolyTracker(CFG)
    out = trk.step(_tick_with(0.0, A, [CAR], np.stack([A, C]), [CAR, CAR]))   # C exists only in 2D
    assert len(out) == 1 and out.update_kind[0] == UpdateKind.BIRTH
    np.testing.assert_allclose(out.boxes[0, :2], A[:2], atol=1e-6)


# ------------------------------------------------------------------ async stage uses theta_async

def _without_camera_update():
    """The shipped config with the camera motion update off: the narrowed boxes below probe the association
    limits, and the update (its own matches, IoU >= 0.3) would move the tracks towards them."""
    raw = CFG.raw
    raw["fate"]["camera_motion_update"] = False
    return from_dict(raw)


def _shrunk_cameras(stamp, box, label, iou):
    """Cameras whose only 2D box is the projection of `box` narrowed to IoU `iou` with it."""
    cams = cameras_at(stamp, box[None], np.array([label]))
    out = []
    for cam in cams:
        d = cam.dets
        if len(d):
            b = d.boxes.copy()
            b[:, 2] = b[:, 0] + iou * (b[:, 2] - b[:, 0])
            d = Detections2D(b, d.score, d.label)
        out.append(replace(cam, dets=d))
    return tuple(out)


def test_async_tick_matches_with_theta_async_and_sync_stage_3_with_theta_tm():
    # pedestrian: async needs IoU >= 0.2 (theta_async 0.8), sync stage 3 needs IoU >= 0.7 (theta_tm 0.3)
    assert (P.theta_async[PED], P.theta_tm[PED]) == (0.8, 0.3)
    ped = np.array([10.0, 0.0, 0.9, 0.7, 0.7, 1.75, 0.0])
    trk = FusionPolyTracker(_without_camera_update())
    _born(trk, ped[None], [PED])
    out = trk.step(Tick(0.25, False, cameras=_shrunk_cameras(0.25, ped, PED, 0.5)))
    assert _kinds(out) == {0: UpdateKind.CAMERA_ASYNC}
    out = trk.step(Tick(0.5, True, cameras=_shrunk_cameras(0.5, ped, PED, 0.5)))
    assert _kinds(out) == {0: UpdateKind.PREDICTED}
    out = trk.step(Tick(1.0, True, cameras=_shrunk_cameras(1.0, ped, PED, 0.8)))
    assert _kinds(out) == {0: UpdateKind.CAMERA_SYNC}


def test_async_limit_is_per_class():
    # car: theta_async 0.1 -> IoU 0.5 is not enough at an async tick
    trk = FusionPolyTracker(_without_camera_update())
    _born(trk, A[None], [CAR])
    out = trk.step(Tick(0.25, False, cameras=_shrunk_cameras(0.25, A, CAR, 0.5)))
    assert _kinds(out) == {0: UpdateKind.PREDICTED}
    out = trk.step(Tick(0.5, False, cameras=_shrunk_cameras(0.5, A, CAR, 0.95)))
    assert _kinds(out) == {0: UpdateKind.CAMERA_ASYNC}


def test_match_2d_one_detection_per_track_and_camera():
    cams = cameras_at(0.0, np.stack([A, C]), np.array([CAR, CAR]))
    m = match_2d(np.stack([A, C, B]), np.array([CAR, CAR, CAR]), np.zeros((3, 2)), cams,
                 tuple(c.dets for c in cams), 0.0, P.theta_tm, time_shift=False, integer=False)
    assert sorted(m.track.tolist()) == [0, 1]                # B has no 2D box (IoU with A's < 0.9)
    assert [cams[c].name for c in m.camera[np.argsort(m.track)]] == ["CAM_FRONT", "CAM_BACK"]
    np.testing.assert_allclose(m.best_score(3), [0.9, 0.9, 0.0])


# ------------------------------------------------------------------ gates

@pytest.mark.parametrize("shift, matched", [(2.9, True), (3.1, False)])
def test_centre_gate_of_stages_1_and_2(shift, matched):
    det = A.copy()
    det[0] += shift
    rows, cols = match_3d(Detections3D(det[None], None, [0.8], [CAR]), A[None], np.array([CAR]), P.theta_sm,
                          P.metric, CFG.association.center_gate)
    assert (len(rows) == 1) is matched


def test_centre_gate_counts_height():
    det = A.copy()
    det[2] += 3.05                                               # same footprint, 3.05 m higher
    rows, _ = match_3d(Detections3D(det[None], None, [0.8], [CAR]), A[None], np.array([CAR]), np.full(7, 10.0),
                       P.metric, 3.0)
    assert len(rows) == 0


def test_class_gate_of_stages_1_and_2():
    dets = Detections3D(A[None], None, [0.8], [TRUCK])
    rows, _ = match_3d(dets, A[None], np.array([CAR]), P.theta_fm, P.metric, 3.0)
    assert len(rows) == 0
    rows, cols = match_3d(dets, np.stack([A, A]), np.array([CAR, TRUCK]), P.theta_fm, P.metric, 3.0)
    assert rows.tolist() == [0] and cols.tolist() == [1]


def test_class_gate_through_the_tracker_gives_a_new_track():
    trk = FusionPolyTracker(CFG)
    _born(trk, A[None], [CAR])
    out = trk.step(sync_tick(0.5, A[None], [TRUCK], cams=False))
    assert _kinds(out) == {0: UpdateKind.PREDICTED, 1: UpdateKind.BIRTH}
    assert out.label[out.id == 1].tolist() == [TRUCK]


# ------------------------------------------------------------------ facm off

def test_facm_off_is_one_stage_over_all_3d_detections():
    cfg = CFG.with_switches(facm=False)
    trk = FusionPolyTracker(cfg)
    _born(trk, np.stack([A, B, C]), [CAR, CAR, CAR])
    pure = A.copy()
    pure[1] = 1.0
    out = trk.step(_tick_with(0.5, np.stack([A, pure]), [CAR, CAR], np.stack([A, C]), [CAR, CAR]))
    # both 3D boxes go through one LAP (A -> A, the pure box -> B); C's 2D box is unused
    assert _kinds(out) == {0: UpdateKind.LIDAR, 1: UpdateKind.LIDAR, 2: UpdateKind.PREDICTED}
    out = trk.step(Tick(0.75, False, cameras=cameras_at(0.75, np.stack([A, C]), np.array([CAR, CAR]))))
    assert set(_kinds(out).values()) == {UpdateKind.PREDICTED}   # no camera-only matching without FACM


@pytest.mark.parametrize("facm", [True, False])
def test_cascade_priority_versus_one_global_stage(facm):
    # mix box M 1.0 m from A (1.2 m from B); pure box Q 0.1 m from A. The cascade gives M its best track A
    # first and Q gets B; one global LAP maximises the total instead: Q -> A, M -> B.
    trk = FusionPolyTracker(CFG.with_switches(facm=facm))
    _born(trk, np.stack([A, B]), [CAR, CAR])
    m, q = A.copy(), A.copy()
    m[1], q[1] = 1.0, 0.1
    out = trk.step(_tick_with(0.5, np.stack([m, q]), [CAR, CAR], m[None], [CAR]))
    y = {int(i): b[1] for i, b in zip(out.id, out.boxes)}
    if facm:
        assert _kinds(out) == {0: UpdateKind.MIX, 1: UpdateKind.LIDAR}
        assert 0.3 < y[0] < 1.0 and 0.1 < y[1] < 1.0
    else:
        assert _kinds(out) == {0: UpdateKind.LIDAR, 1: UpdateKind.LIDAR}
        assert 0.0 < y[0] < 0.1 and 1.0 < y[1] < 1.8
