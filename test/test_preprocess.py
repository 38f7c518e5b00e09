"""Keyframe pre-processing: validation with counted drops, 3D-2D fusion, score filter and scale-NMS."""
from collections import Counter
from dataclasses import replace

import numpy as np

from msg_adapters.decoded import finish_3d

from fusion_poly_ros.core.config import default_config
from fusion_poly_ros.core.geometry import agiou_bev, center_distance, iou_bev
from fusion_poly_ros.core.preprocess import (fuse, invalid_rows_2d, invalid_rows_3d, rows_valid_2d, rows_valid_3d,
                                             scale_nms, scale_nms_index, score_filter, validate_2d, validate_3d)
from fusion_poly_ros.core.types import CLASS_INDEX, Detections2D, Detections3D
from scene import cameras_at

P = default_config().classes
CAR, PED, BUS, TRAILER, TRUCK, BICYCLE = (CLASS_INDEX[c] for c in
                                          ("car", "pedestrian", "bus", "trailer", "truck", "bicycle"))


def _box(bearing_deg, dist, size=(1.95, 4.6, 1.7), yaw=0.3, z=0.8):
    a = np.radians(bearing_deg)
    return np.r_[dist * np.cos(a), dist * np.sin(a), z, size, yaw]


def _dets(boxes, labels, scores=None):
    boxes = np.asarray(boxes, float).reshape(-1, 7)
    scores = np.full(len(boxes), 0.8) if scores is None else np.asarray(scores, float)
    return Detections3D(boxes, None, scores, np.asarray(labels))


def _cam(cams, name):
    return next(i for i, c in enumerate(cams) if c.name == name)


# ------------------------------------------------------------------ validation

def test_validate_3d_drops_and_counts_each_reason():
    good = _box(0, 10)
    rows = np.stack([good] * 8)
    rows[1, 0] = np.nan
    rows[2, 4] = -1.0
    rows[3, 3] = 0.0
    labels = np.array([CAR, CAR, CAR, CAR, 7, -1, CAR, CAR])
    scores = np.array([0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 1.5, -0.1])
    vel = np.zeros((8, 2))
    dets = Detections3D(rows, vel, scores, labels)
    drops = Counter()
    out = validate_3d(dets, drops)
    assert len(out) == 1
    np.testing.assert_array_equal(out.boxes[0], good)
    assert drops == Counter({"3d_non_finite": 1, "3d_non_positive_size": 2, "3d_unknown_class": 2,
                            "3d_score_out_of_range": 2})
    # NaN in velocity or score is non-finite as well; clean input comes back unchanged and uncounted
    vel[0, 1] = np.inf
    scores[0] = 0.5
    drops = Counter()
    out = validate_3d(Detections3D(np.stack([good, good]), vel[:2], [0.5, np.nan], [CAR, CAR]), drops)
    assert len(out) == 0 and drops == Counter({"3d_non_finite": 2})
    clean = _dets([good], [CAR])
    drops = Counter()
    assert validate_3d(clean, drops) is clean and not drops


def test_rows_valid_agrees_with_the_numpy_checks_for_every_single_fault():
    """The compiled all-rows-valid check against invalid_rows_3d / _2d: clean tables, then one bad value per
    table at every field and kind (NaN, inf, zero or negative size, empty or inverted box, class and score
    bounds, the bounds themselves valid), and tables of inconsistent shapes (False: the numpy path decides)."""
    rng = np.random.default_rng(5)
    b3 = np.c_[rng.normal(size=(6, 3)), rng.uniform(0.1, 5, (6, 3)), rng.uniform(-3, 3, 6)]
    x1, y1 = rng.uniform(0, 500, 6), rng.uniform(0, 500, 6)
    b2 = np.c_[x1, y1, x1 + rng.uniform(1, 50, 6), y1 + rng.uniform(1, 50, 6)]
    vel, score, label = rng.normal(size=(6, 2)), np.r_[0.0, 1.0, rng.uniform(0, 1, 4)], np.r_[0, 6, 1, 2, 3, 4]
    assert rows_valid_3d(b3, vel, score, label) and rows_valid_2d(b2, score, label)
    assert rows_valid_3d(b3[:0], vel[:0], score[:0], label[:0]) and rows_valid_2d(b2[:0], score[:0], label[:0])
    faults = [("box", j, v) for j in range(7) for v in (np.nan, np.inf, 0.0, -1.0)] + \
        [("vel", j, v) for j in range(2) for v in (np.nan, -np.inf)] + \
        [("score", 0, v) for v in (np.nan, -1e-9, 1 + 1e-9, 0.0, 1.0)] + [("label", 0, v) for v in (-1, 7, 6, 0)]
    for field, j, value in faults:
        for image in (False, True):
            if image and field == "vel":
                continue
            arrays = {"box": (b2 if image else b3).copy(), "vel": vel.copy(), "score": score.copy(),
                      "label": label.copy()}
            r = rng.integers(6)
            if field in ("box", "vel"):
                if image and j > 3:
                    continue
                arrays[field][r, j] = value
            else:
                arrays[field][r] = value
            if image:
                checks = invalid_rows_2d(arrays["box"], arrays["score"], arrays["label"])
                got = rows_valid_2d(arrays["box"], arrays["score"], arrays["label"])
            else:
                checks = invalid_rows_3d(arrays["box"], arrays["vel"], arrays["score"], arrays["label"])
                got = rows_valid_3d(arrays["box"], arrays["vel"], arrays["score"], arrays["label"])
            assert got == (not any(c.any() for c in checks.values())), (field, j, value, image)
    assert not rows_valid_3d(b3, vel[:5], score, label) and not rows_valid_3d(b3[:, :6], vel, score, label)
    assert not rows_valid_2d(b2, score[:5], label) and not rows_valid_2d(b3, score, label)


def test_validate_2d_drops_and_counts_each_reason():
    boxes = np.array([[0, 0, 10, 10], [np.nan, 0, 10, 10], [5, 0, 5, 10], [0, 8, 10, 2],
                      [0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]], dtype=float)
    scores = np.array([0.5, 0.5, 0.5, 0.5, 1.01, 0.5, np.nan])
    labels = np.array([CAR, CAR, CAR, CAR, CAR, 9, CAR])
    drops = Counter()
    out = validate_2d(Detections2D(boxes, scores, labels), drops)
    assert len(out) == 1 and out.boxes[0].tolist() == [0, 0, 10, 10]
    assert drops == Counter({"2d_non_finite": 2, "2d_empty_box": 2, "2d_score_out_of_range": 1,
                            "2d_unknown_class": 1})


def test_the_decoders_drop_the_same_rows_under_the_same_reasons_as_the_core():
    good = _box(0, 10)
    rows = np.stack([good] * 5)
    rows[1, 5] = np.inf
    rows[2, 3] = -1.0
    labels = np.array([CAR, CAR, CAR, -1, -1])
    scores = np.array([0.5, 0.5, 2.0, 0.5, 2.0])      # rows 2 and 4 fail two checks: the first one counts
    drops = Counter()
    kept = validate_3d(Detections3D(rows, np.zeros((5, 2)), scores, labels), drops)
    decoded = finish_3d(rows, np.zeros((5, 2)), scores, labels, 1.0, "map")
    assert decoded.dropped == {"non_finite": 1, "non_positive_size": 1, "unknown_class": 2}
    assert drops == Counter({f"3d_{k}": v for k, v in decoded.dropped.items()})
    np.testing.assert_array_equal(decoded.dets.boxes, kept.boxes)


# ------------------------------------------------------------------ fusion

def _shrink(box, iou):
    """A box inside `box` with the same height whose IoU with it is `iou`."""
    x1, y1, x2, y2 = box
    return np.array([x1, y1, x1 + iou * (x2 - x1), y2])


def test_fusion_groups_mix_pure3d_pure2d():
    boxes = np.stack([_box(180, 12), _box(28, 12), _box(-90, 8)])   # back only; front + front-left; right
    labels = np.array([CAR, CAR, CAR])
    dets = _dets(boxes, labels, [0.15, 0.7, 0.6])                    # a low score does not stop fusion
    cams = cameras_at(0.0, boxes, labels, visible=np.array([True, True, False]))
    front, front_left, back = (_cam(cams, n) for n in ("CAM_FRONT", "CAM_FRONT_LEFT", "CAM_BACK"))
    # the two partners of box 1 get different scores; CAM_BACK gets an extra 2D box matching nothing
    cams = list(cams)
    cams[front] = replace(cams[front], dets=replace(cams[front].dets, score=np.array([0.95])))
    cams[front_left] = replace(cams[front_left], dets=replace(cams[front_left].dets, score=np.array([0.6])))
    d = cams[back].dets
    cams[back] = replace(cams[back], dets=Detections2D(np.vstack([d.boxes, [100, 100, 200, 200]]),
                                                       np.r_[d.score, 0.3], np.r_[d.label, CAR]))
    cams = tuple(cams)
    area = {c: np.prod(cams[c].dets.boxes[0, 2:] - cams[c].dets.boxes[0, :2]) for c in (front, front_left)}
    assert area[front_left] > area[front]

    out = fuse(dets, cams, P, integer_projection=False)
    # mix rows: camera order of first match; box 1 is first seen in CAM_FRONT (index 1), box 0 in CAM_BACK
    assert sorted(out.mix.boxes[:, 1].tolist()) == sorted(boxes[:2, 1].tolist())
    k1 = int(np.flatnonzero(np.isclose(out.mix.boxes[:, 1], boxes[1, 1]))[0])
    k0 = 1 - k1
    assert k1 == 0 and front < back                          # CAM_FRONT comes before CAM_BACK in this rig
    assert out.mix_s2d[k1] == 0.95                          # max over both partners
    assert out.mix_camera[k1] == front_left                 # the largest-area partner drives GAAM
    np.testing.assert_allclose(out.mix_box2d[k1], cams[front_left].dets.boxes[0])
    assert out.mix_camera[k0] == back and out.mix_s2d[k0] == 0.9
    assert out.mix.score[k0] == 0.15
    # pure 3D: the box with no 2D partner; pure 2D: only the stray CAM_BACK box, matched ones are consumed
    np.testing.assert_array_equal(out.pure3d.boxes, boxes[2:3])
    assert [len(p) for p in out.pure2d] == [1 if i == back else 0 for i in range(len(cams))]
    np.testing.assert_array_equal(out.pure2d[back].boxes, [[100, 100, 200, 200]])


def test_fusion_per_class_threshold():
    # pedestrians need IoU >= 0.9 (cost limit 0.1), cars IoU >= 0.4 (0.6)
    ped = (0.7, 0.7, 1.75)
    boxes = np.stack([_box(-10, 10, ped), _box(10, 10, ped), _box(-5, 25), _box(5, 25)])
    labels = np.array([PED, PED, CAR, CAR])
    cams = cameras_at(0.0, boxes, labels)
    f = _cam(cams, "CAM_FRONT")
    d = cams[f].dets
    assert len(d) == 4
    wanted = [0.95, 0.85, 0.5, 0.35]
    shrunk = np.stack([_shrink(b, q) for b, q in zip(d.boxes, wanted)])
    cams = tuple(replace(c, dets=Detections2D(shrunk, d.score, d.label) if i == f else Detections2D.empty())
                 for i, c in enumerate(cams))
    out = fuse(_dets(boxes, labels), cams, P, integer_projection=False)
    fused = {tuple(np.round(b[:2], 6)) for b in out.mix.boxes}
    expect = {tuple(np.round(boxes[i, :2], 6)) for i in (0, 2)}
    assert fused == expect
    assert len(out.pure3d) == 2 and len(out.pure2d[f]) == 2
    np.testing.assert_allclose(np.sort(out.pure2d[f].boxes[:, 2] - out.pure2d[f].boxes[:, 0]),
                               np.sort((shrunk[[1, 3], 2] - shrunk[[1, 3], 0])))


def test_fusion_respects_classes_and_handles_empty_sides():
    boxes = np.stack([_box(0, 15)])
    cams = cameras_at(0.0, boxes, np.array([TRUCK]))           # 2D says truck, 3D says car
    out = fuse(_dets(boxes, [CAR]), cams, P, integer_projection=False)
    assert len(out.mix) == 0 and len(out.pure3d) == 1 and sum(len(p) for p in out.pure2d) == 1
    out = fuse(Detections3D.empty(), cams, P, integer_projection=False)
    assert len(out.mix) == 0 and len(out.pure3d) == 0 and sum(len(p) for p in out.pure2d) == 1
    out = fuse(_dets(boxes, [CAR]), (), P, integer_projection=False)
    assert len(out.mix) == 0 and len(out.pure3d) == 1 and out.pure2d == ()


# ------------------------------------------------------------------ score filter

def test_score_filter_is_strict():
    thr = P.sf_thre_3d[CAR]                                     # 0.2
    dets = _dets(np.stack([_box(0, 10 + i) for i in range(4)]), [CAR, CAR, TRAILER, BICYCLE],
                 [thr, thr + 1e-6, 0.0, 0.85])
    out = score_filter(dets, P)
    assert out.score.tolist() == [thr + 1e-6]                   # trailer 0.0 and bicycle 0.85 are at the threshold


# ------------------------------------------------------------------ scale-NMS

def _nms(boxes, labels, scores):
    return scale_nms(_dets(boxes, labels, scores), P, gate=5.0)


def test_nms_suppresses_a_duplicate_within_the_gate():
    a = _box(0, 10)
    dup = a.copy()
    dup[0] += 0.5
    out = _nms(np.stack([dup, a]), [CAR, CAR], [0.6, 0.9])
    assert out.score.tolist() == [0.9]


def test_nms_greedy_chain_keeps_the_third_box():
    # A overlaps B and B overlaps C, but A and C are disjoint: B goes, C stays
    a = np.array([0.0, 0.0, 0.0, 1.95, 4.6, 1.7, 0.0])
    b, c = a.copy(), a.copy()
    b[0], c[0] = 2.0, 4.0
    out = _nms(np.stack([c, b, a]), [CAR] * 3, [0.5, 0.7, 0.9])
    assert out.score.tolist() == [0.9, 0.5]


def test_nms_gate_is_a_3d_centre_distance():
    # a trailer 20 m long scaled by 0.7: a copy 6 m along its axis still overlaps (IoU 0.4) but is beyond 5 m
    t = np.array([0.0, 0.0, 0.0, 2.5, 20.0, 3.5, 0.0])
    far = t.copy()
    far[0] = 6.0
    near = t.copy()
    near[0] = 4.0
    assert len(_nms(np.stack([t, far]), [TRAILER] * 2, [0.9, 0.8])) == 2
    assert len(_nms(np.stack([t, near]), [TRAILER] * 2, [0.9, 0.8])) == 1
    # buses (A-gIoU BEV) stacked in z: identical footprints, kept only when the centres are >= 5 m apart
    bus = np.array([0.0, 0.0, 1.0, 3.0, 12.0, 3.5, 0.0])
    up = bus.copy()
    up[2] += 5.5
    assert len(_nms(np.stack([bus, up]), [BUS] * 2, [0.9, 0.8])) == 2
    up[2] = bus[2] + 4.9
    assert len(_nms(np.stack([bus, up]), [BUS] * 2, [0.9, 0.8])) == 1


def test_nms_never_suppresses_across_classes_and_orders_rows():
    a = _box(0, 10)
    boxes = np.stack([a, a, _box(90, 30), _box(180, 30), a])
    labels = [TRUCK, CAR, CAR, BICYCLE, PED]
    out = _nms(boxes, labels, [0.5, 0.6, 0.9, 0.95, 0.3])
    assert out.label.tolist() == [BICYCLE, CAR, CAR, PED, TRUCK]       # class order
    assert out.score.tolist() == [0.95, 0.9, 0.6, 0.3, 0.5]            # then descending score
    assert len(_nms(np.zeros((0, 7)), [], [])) == 0


def _nms_reference(dets, gate: float) -> np.ndarray:
    """scale_nms_index in numpy: dense centre distances and similarities (geometry.py), then the greedy loop."""
    order = np.lexsort((-dets.score, dets.label))
    boxes, label = dets.boxes[order], dets.label[order]
    boxes[:, 3:6] *= P.nms_scale[label][:, None]
    exact = np.array([m == "iou_bev" for m in P.nms_metric])[label]
    sim = np.where(exact[:, None], iou_bev(boxes, boxes), agiou_bev(boxes, boxes))
    drops = ((center_distance(boxes, boxes) < gate) & (label[:, None] == label[None, :])
             & (sim > P.nms_thre[label][:, None]))
    alive = np.ones(len(order), bool)
    for i in range(len(order)):
        if alive[i]:
            alive[i + 1:] &= ~drops[i, i + 1:]
    return order[alive]


def test_nms_kernel_equals_the_numpy_reference_on_crowded_random_scenes():
    """The compiled scale-NMS keeps the rows of the dense numpy reference, in its order, on scenes crowded
    enough that chains, exact-IoU and A-gIoU classes and the 3D gate all decide (exact duplicates included)."""
    rng = np.random.default_rng(4)
    for trial in range(5):
        n = 150
        label = rng.integers(0, 7, n)
        boxes = np.column_stack([rng.uniform(-6, 6, (n, 2)), rng.uniform(-1, 1, n), rng.uniform(0.5, 5, (n, 3)),
                                 rng.uniform(-3, 3, n)])
        boxes[1] = boxes[0]                                  # an exact duplicate
        boxes[3, :3] = boxes[2, :3] + [3.0, 4.0, 0.0]       # exactly at the gate: never suppressed
        label[:4] = CAR
        dets = _dets(boxes, label, rng.uniform(0, 1, n))
        want = _nms_reference(dets, 5.0)
        got = scale_nms_index(dets, P, 5.0)
        np.testing.assert_array_equal(got, want)
        assert 20 < len(got) < n - 20
    assert len(scale_nms_index(Detections3D.empty(), P, 5.0)) == 0
