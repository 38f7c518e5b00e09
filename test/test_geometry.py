"""Box geometry: corner order, footprints, A-gIoU test vectors, rotated BEV/3D IoU, 2D IoU, shapes."""
import numpy as np
import pytest
import shapely

from fusion_poly_ros.core.association_kernels import bev_intersection_kernel
from fusion_poly_ros.core.geometry import (
    agiou_3d, agiou_bev, center_distance, corners, footprint, footprint_aabb, iou_2d, iou_2d_pairs, iou_3d_pairs,
    iou_bev, iou_bev_pairs)

CAR = np.array([0.0, 0.0, 0.0, 1.95, 4.6, 1.73, 0.0])      # w, l, h of the reference test vectors


def _moved(dx=0.0, dz=0.0, yaw=0.0, box=CAR):
    b = box.copy()
    b[0] += dx
    b[2] += dz
    b[6] = yaw
    return b


def _pair(fn, a, b):
    return fn(a[None], b[None])[0, 0]


# ------------------------------------------------------------------ corners and footprints

def test_corner_order_matches_the_reference_convention():
    # centre (1, 2, 3), w=2 (y), l=4 (x), h=6 (z), yaw 0: signs per reference §3.2
    c = corners(np.array([[1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0]]))[0]
    signs = np.array([[1, 1, 1], [1, -1, 1], [1, -1, -1], [1, 1, -1],
                      [-1, 1, 1], [-1, -1, 1], [-1, -1, -1], [-1, 1, -1]])
    np.testing.assert_allclose(c, np.array([1, 2, 3]) + signs * np.array([2, 1, 3]))


def test_corners_rotate_about_the_centre():
    # yaw 90 deg: the box x axis (length) points along world +y
    c = corners(np.array([[10.0, 0.0, 0.0, 2.0, 4.0, 2.0, np.pi / 2]]))[0]
    np.testing.assert_allclose(c[0], [10.0 - 1.0, 2.0, 1.0], atol=1e-12)   # front (+l/2) left (+w/2) top
    np.testing.assert_allclose(c[6], [10.0 + 1.0, -2.0, -1.0], atol=1e-12)


def test_footprint_is_front_right_front_left_rear_left_rear_right():
    fp = footprint(np.array([[0.0, 0.0, 0.0, 2.0, 4.0, 1.0, 0.0]]))[0]
    np.testing.assert_allclose(fp, [[2, -1], [2, 1], [-2, 1], [-2, -1]])


def test_footprint_aabb_of_rotated_box():
    b = np.array([[5.0, -3.0, 0.0, 2.0, 4.0, 1.0, np.pi / 4],
                  [0.0, 0.0, 0.0, 2.0, 4.0, 1.0, np.pi / 2],
                  [0.0, 0.0, 0.0, 2.0, 4.0, 1.0, -np.pi]])
    half45 = 3.0 / np.sqrt(2.0)        # (l + w) / 2 * cos 45
    np.testing.assert_allclose(footprint_aabb(b), [
        [5 - half45, -3 - half45, 5 + half45, -3 + half45],
        [-1, -2, 1, 2],
        [-2, -1, 2, 1]], atol=1e-12)
    fp = footprint(b)
    np.testing.assert_allclose(footprint_aabb(b), np.c_[fp.min(1), fp.max(1)], atol=1e-12)


# ------------------------------------------------------------------ A-gIoU: reference test vectors §6.1

@pytest.mark.parametrize("other, bev, iou3d", [
    (_moved(dx=1.0), 0.6429, 0.6429),
    (_moved(yaw=np.pi / 4), 0.4182, 0.4182),
    (_moved(yaw=np.pi / 2), -0.0629, -0.0629),
    (_moved(dz=0.5), 1.0000, 0.5516),
    (_moved(dx=6.0), -0.1321, -0.1321),
])
def test_agiou_reference_vectors(other, bev, iou3d):
    assert _pair(agiou_bev, CAR, other) == pytest.approx(bev, abs=5e-5)
    assert _pair(agiou_3d, CAR, other) == pytest.approx(iou3d, abs=5e-5)
    assert 1.0 - _pair(agiou_3d, CAR, other) == pytest.approx(1.0 - iou3d, abs=5e-5)


def test_agiou_identical_boxes_is_one():
    assert _pair(agiou_bev, CAR, CAR) == pytest.approx(1.0)
    assert _pair(agiou_3d, CAR, CAR) == pytest.approx(1.0)


def test_agiou_hand_computed_values():
    a = 4.6 * 1.95
    # 1 m shift: I = 3.6 * 1.95, U = 2a - I, C = 5.6 * 1.95 = U -> I/U exactly
    i = 3.6 * 1.95
    assert _pair(agiou_bev, CAR, _moved(dx=1.0)) == pytest.approx(i / (2 * a - i), rel=1e-12)
    # 90 deg: I = 1.95^2, C = 4.6^2
    i, c = 1.95 ** 2, 4.6 ** 2
    u = 2 * a - i
    assert _pair(agiou_bev, CAR, _moved(yaw=np.pi / 2)) == pytest.approx(i / u - (c - u) / c, rel=1e-12)
    # disjoint 6 m: I = 0, C = 10.6 * 1.95
    c = 10.6 * 1.95
    assert _pair(agiou_bev, CAR, _moved(dx=6.0)) == pytest.approx(-(c - 2 * a) / c, rel=1e-12)
    # z offset: the height overlap 1.23 of a union span 2.23, footprints identical
    assert _pair(agiou_3d, CAR, _moved(dz=0.5)) == pytest.approx(1.23 / 2.23, rel=1e-12)
    # z offset with disjoint heights: I_v = 0, U_v = 2 a h, C_v = a * 3.46 + gap
    far = _moved(dz=2.0)
    uv, cv = 2 * a * 1.73, a * (2.0 + 1.73)
    assert _pair(agiou_3d, CAR, far) == pytest.approx(-(cv - uv) / cv, rel=1e-12)


def test_agiou_is_symmetric_and_bounded():
    rng = np.random.default_rng(0)
    a = np.c_[rng.uniform(-5, 5, (20, 3)), rng.uniform(0.5, 5, (20, 3)), rng.uniform(-np.pi, np.pi, 20)]
    b = np.c_[rng.uniform(-5, 5, (15, 3)), rng.uniform(0.5, 5, (15, 3)), rng.uniform(-np.pi, np.pi, 15)]
    for fn in (agiou_bev, agiou_3d):
        s = fn(a, b)
        assert s.shape == (20, 15)
        np.testing.assert_allclose(s, fn(b, a).T, atol=1e-12)
        assert np.all(s > -1) and np.all(s <= 1 + 1e-12)


# ------------------------------------------------------------------ rotated BEV and 3D IoU

def test_rotated_bev_iou_square_rotated_45_degrees():
    sq = np.array([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0])
    rot = _moved(yaw=np.pi / 4, box=sq)
    inter = 8 * np.sqrt(2) - 8           # octagon: 4 - 4 * (2 - sqrt 2)^2 / 2
    assert _pair(iou_bev, sq, rot) == pytest.approx(inter / (8 - inter), rel=1e-9)
    assert _pair(iou_bev, rot, rot) == pytest.approx(1.0, rel=1e-12)


def test_rotated_bev_iou_half_overlap_is_one_third():
    for yaw in (0.0, 0.5, -2.0):
        a = np.array([1.0, 2.0, 0.0, 2.0, 4.0, 1.0, yaw])
        b = a.copy()
        b[:2] += 2.0 * np.array([np.cos(yaw), np.sin(yaw)])   # half a length along the heading
        assert _pair(iou_bev, a, b) == pytest.approx(1 / 3, rel=1e-9)


def test_rotated_bev_iou_matches_shapely_on_random_pairs():
    rng = np.random.default_rng(1)
    a = np.c_[rng.uniform(-2, 2, (30, 3)), rng.uniform(0.5, 4, (30, 3)), rng.uniform(-np.pi, np.pi, 30)]
    b = np.c_[rng.uniform(-2, 2, (30, 3)), rng.uniform(0.5, 4, (30, 3)), rng.uniform(-np.pi, np.pi, 30)]
    want = []
    for p, q in zip(footprint(a), footprint(b)):
        pp, qq = shapely.Polygon(p), shapely.Polygon(q)
        want.append(pp.intersection(qq).area / pp.union(qq).area)
    np.testing.assert_allclose(iou_bev_pairs(a, b), want, atol=1e-9)
    np.testing.assert_allclose(np.diag(iou_bev(a, b)), want, atol=1e-9)


def _shapely_intersection(a, b) -> np.ndarray:
    return np.array([shapely.Polygon(p).intersection(shapely.Polygon(q)).area
                     for p, q in zip(footprint(a), footprint(b))])


def test_exact_intersection_hand_cases():
    """bev_intersection_kernel (through iou_bev_pairs) on hand-computed cases: identical, nested, touching along
    a whole and a part of an edge, disjoint, a 90 degree cross, a sliver, degenerate (zero-width) boxes and boxes
    10 km from the origin."""
    box = np.array([0.0, 0.0, 0.0, 2.0, 4.0, 1.0, 0.3])         # 2 x 4 = 8 m^2
    inner = box.copy()
    inner[3:5] = [1.0, 1.0]
    edge = box.copy()
    edge[:2] += 4.0 * np.array([np.cos(0.3), np.sin(0.3)])     # touches along the front edge
    corner = np.array([3.0, 1.0, 0.0, 2.0, 2.0, 1.0, 0.0])
    square = np.array([1.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0])     # [0, 2] x [-1, 1]
    cross_a = np.array([0.0, 0.0, 0.0, 1.0, 6.0, 1.0, 0.0])
    cross_b = cross_a.copy()
    cross_b[6] = np.pi / 2                                      # a 1 x 1 square in common
    sliver = box.copy()
    sliver[:2] += 0.999 * 2.0 * np.array([-np.sin(0.3), np.cos(0.3)])   # 0.002 m of the width overlaps
    flat = box.copy()
    flat[3] = 0.0                                               # a segment: no area
    far_a, far_b = box.copy(), box.copy()
    far_a[:2] = far_b[:2] = [1e4, -1e4]
    far_b[:2] += 2.0 * np.array([np.cos(0.3), np.sin(0.3)])    # half a length along the heading: 4 m^2
    a = np.stack([box, box, box, corner, box, cross_a, box, box, box, far_a])
    b = np.stack([box, inner, edge, square, _moved(dx=50.0, box=box), cross_b, sliver, flat, box, far_b])
    a[8, 6] += 2 * np.pi                                        # the same box, yaw one turn on
    inter = bev_intersection_kernel(a, b)
    want = [8.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.002 * 4.0, 0.0, 8.0, 4.0]
    np.testing.assert_allclose(inter, want, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(inter, _shapely_intersection(a, b), rtol=1e-9, atol=1e-9)


def test_exact_intersection_equals_shapely_on_many_random_pairs():
    """Random sizes and yaws, centres overlapping or apart, some pairs sharing a yaw (parallel edges) or a
    centre (nested or crossing): the kernel's areas equal shapely's."""
    rng = np.random.default_rng(7)
    n = 3000
    a = np.c_[rng.uniform(-3, 3, (n, 3)), rng.uniform(0.1, 6, (n, 3)), rng.uniform(-4, 4, n)]
    b = np.c_[rng.uniform(-3, 3, (n, 3)), rng.uniform(0.1, 6, (n, 3)), rng.uniform(-4, 4, n)]
    b[::3, 6] = a[::3, 6] + rng.integers(-2, 3, len(b[::3])) * np.pi / 2
    b[1::3, :2] = a[1::3, :2]
    inter = bev_intersection_kernel(a, b)
    np.testing.assert_allclose(inter, _shapely_intersection(a, b), rtol=1e-9, atol=1e-9)
    assert (inter > 0).mean() > 0.5 and (inter == 0).any()


def test_iou_3d_pairs_hand_cases():
    box = np.array([0.0, 0.0, 0.0, 2.0, 4.0, 2.0, 0.3])
    half_up = box.copy()
    half_up[2] += 1.0                                # half the height overlaps
    np.testing.assert_allclose(iou_3d_pairs(np.stack([box, box]), np.stack([box, half_up])), [1.0, 1 / 3])
    apart = box.copy()
    apart[2] += 3.0
    assert iou_3d_pairs(box[None], apart[None])[0] == 0.0


# ------------------------------------------------------------------ 2D IoU

def test_iou_2d_hand_cases():
    a = np.array([[0, 0, 2, 2], [0, 0, 0, 0], [10, 10, 12, 12]], dtype=float)
    b = np.array([[1, 1, 3, 3], [0, 0, 2, 2], [0, 0, 0, 0]], dtype=float)
    iou = iou_2d(a, b)
    assert iou.shape == (3, 3)
    assert iou[0, 0] == pytest.approx(1 / 7)         # inter 1, union 4 + 4 - 1
    assert iou[0, 1] == pytest.approx(1.0)
    assert iou[1, 2] == 0.0                          # zero-area boxes, zero union: 0, not NaN
    assert iou[1, 1] == 0.0 and iou[0, 2] == 0.0     # zero-area against a real box
    assert iou[2, 0] == 0.0 and iou[2, 1] == 0.0     # disjoint
    assert not np.isnan(iou).any()
    np.testing.assert_allclose(iou_2d_pairs(a, b), [1 / 7, 0.0, 0.0])


def test_iou_2d_invalid_rows_are_zero():
    a = np.array([[0, 0, 2, 2], [-1, -1, -1, -1]], dtype=float)
    b = np.array([[0, 0, 2, 2]], dtype=float)
    np.testing.assert_allclose(iou_2d(a, b, valid_a=np.array([False, False])), [[0.0], [0.0]])
    np.testing.assert_allclose(iou_2d(a, b, valid_a=np.array([True, False])), [[1.0], [0.0]])


# ------------------------------------------------------------------ centre distance and shapes

def test_center_distance():
    a = np.array([[0.0, 0, 0, 1, 1, 1, 0], [1, 2, 2, 1, 1, 1, 0]])
    b = np.array([[3.0, 4, 0, 1, 1, 1, 2], [1, 2, 2, 5, 5, 5, 1], [0, 0, 12, 1, 1, 1, 0]])
    np.testing.assert_allclose(center_distance(a, b), [[5, 3, 12], [np.sqrt(4 + 4 + 4), 0, np.sqrt(1 + 4 + 100)]])


@pytest.mark.parametrize("fn", [agiou_bev, agiou_3d, iou_bev, center_distance])
@pytest.mark.parametrize("n, m", [(0, 3), (4, 0), (0, 0), (4, 3)])
def test_pairwise_shapes_including_empty(fn, n, m):
    rng = np.random.default_rng(n * 10 + m)
    a = np.c_[rng.uniform(-3, 3, (n, 3)), rng.uniform(1, 3, (n, 3)), rng.uniform(-3, 3, n)]
    b = np.c_[rng.uniform(-3, 3, (m, 3)), rng.uniform(1, 3, (m, 3)), rng.uniform(-3, 3, m)]
    out = fn(a, b)
    assert out.shape == (n, m)
    if n and m:       # each entry agrees with the 1 x 1 evaluation
        np.testing.assert_allclose(out[2, 1], fn(a[2:3], b[1:2])[0, 0])


def test_empty_inputs_of_pair_functions():
    assert iou_bev_pairs(np.zeros((0, 7)), np.zeros((0, 7))).shape == (0,)
    assert iou_3d_pairs(np.zeros((0, 7)), np.zeros((0, 7))).shape == (0,)
    assert iou_2d(np.zeros((0, 4)), np.zeros((3, 4))).shape == (0, 3)
    assert iou_2d(np.zeros((2, 4)), np.zeros((0, 4))).shape == (2, 0)
    assert corners(np.zeros((0, 7))).shape == (0, 8, 3)
    assert footprint_aabb(np.zeros((0, 7))).shape == (0, 4)
