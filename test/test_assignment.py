"""LAP with lapjv cost-limit semantics (maximum weight matching on limit - cost) and the cost gates."""
import numpy as np
import pytest

from collections import Counter

from fusion_poly_ros.core import assignment
from fusion_poly_ros.core.assignment import assign, gated_cost


def _best_weight(cost: np.ndarray, limit: np.ndarray) -> float:
    """Brute force: the best sum(limit - cost) over partial matchings using only pairs with cost < limit."""
    r, m = cost.shape

    def rec(i: int, used: frozenset) -> float:
        if i == r:
            return 0.0
        best = rec(i + 1, used)                     # row i unmatched
        for j in range(m):
            if j not in used and cost[i, j] < limit[i, j]:
                best = max(best, limit[i, j] - cost[i, j] + rec(i + 1, used | {j}))
        return best

    return rec(0, frozenset())


def _check_matching(rows, cols, cost, limit):
    assert len(set(rows.tolist())) == len(rows) and len(set(cols.tolist())) == len(cols)
    assert np.all(np.isfinite(cost[rows, cols]))
    assert np.all(cost[rows, cols] <= limit[rows, cols])
    return float(np.sum(limit[rows, cols] - cost[rows, cols]))


def test_reference_example_prefers_two_medium_pairs():
    rows, cols = assign(np.array([[0.30, 0.40], [0.35, 0.90]]), 0.5)
    assert sorted(zip(rows.tolist(), cols.tolist())) == [(0, 1), (1, 0)]


def test_cost_limit_semantics_differ_from_hungarian_then_threshold():
    # min total cost picks the cross pairs (0.8 < 0.9), both below the limit; but with L = 0.5 they are worth
    # 0.1 + 0.1, while the excellent pair (0, 0) alone is worth 0.5 (its partner (1, 1) is above the limit)
    rows, cols = assign(np.array([[0.0, 0.4], [0.4, 0.9]]), 0.5)
    assert list(zip(rows.tolist(), cols.tolist())) == [(0, 0)]


def test_pairs_above_the_limit_are_never_matched():
    cost = np.array([[0.6, 0.7], [0.51, np.inf]])
    rows, cols = assign(cost, 0.5)
    assert len(rows) == 0 and len(cols) == 0
    rows, cols = assign(np.array([[0.6, 0.49]]), 0.5)
    assert rows.tolist() == [0] and cols.tolist() == [1]


@pytest.mark.parametrize("seed", range(60))
def test_assign_equals_brute_force_with_inf_and_class_limits(seed):
    rng = np.random.default_rng(seed)
    r, m = rng.integers(0, 6), rng.integers(0, 6)
    class_limit = np.array([0.5, 1.1, 1.8])
    row_cls, col_cls = rng.integers(0, 3, r), rng.integers(0, 3, m)
    cost = rng.uniform(0.0, 2.0, (r, m))
    cost[rng.random((r, m)) < 0.25] = np.inf
    cost[row_cls[:, None] != col_cls[None, :]] = np.inf          # one solve over several class slices
    limit = np.minimum(class_limit[row_cls][:, None], class_limit[col_cls][None, :])
    rows, cols = assign(cost, class_limit[row_cls], class_limit[col_cls])
    got = _check_matching(rows, cols, cost, limit)
    assert got == pytest.approx(_best_weight(cost, limit), abs=1e-12)


@pytest.mark.parametrize("seed", range(20))
def test_assign_equals_brute_force_with_scalar_limit(seed):
    rng = np.random.default_rng(1000 + seed)
    cost = rng.uniform(0.0, 1.0, (rng.integers(1, 6), rng.integers(1, 6)))
    cost[rng.random(cost.shape) < 0.2] = np.inf
    L = float(rng.uniform(0.2, 0.9))
    rows, cols = assign(cost, L)
    limit = np.full(cost.shape, L)
    assert _check_matching(rows, cols, cost, limit) == pytest.approx(_best_weight(cost, limit), abs=1e-12)


@pytest.mark.parametrize("seed", range(40))
def test_sparse_solver_equals_brute_force(seed, monkeypatch):
    monkeypatch.setattr(assignment, "DENSE_MAX", 0)              # every problem on the sparse graph
    rng = np.random.default_rng(2000 + seed)
    r, m = rng.integers(1, 6), rng.integers(1, 6)
    class_limit = np.array([0.5, 1.1, 1.8])
    row_cls, col_cls = rng.integers(0, 3, r), rng.integers(0, 3, m)
    cost = rng.uniform(0.0, 2.0, (r, m))
    cost[rng.random((r, m)) < 0.25] = np.inf
    cost[row_cls[:, None] != col_cls[None, :]] = np.inf
    limit = np.minimum(class_limit[row_cls][:, None], class_limit[col_cls][None, :])
    rows, cols = assign(cost, class_limit[row_cls], class_limit[col_cls])
    assert _check_matching(rows, cols, cost, limit) == pytest.approx(_best_weight(cost, limit), abs=1e-12)


def test_sparse_and_dense_solvers_agree_on_a_large_sparse_problem(monkeypatch):
    rng = np.random.default_rng(7)
    cost = np.full((400, 300), np.inf)
    i, j = rng.integers(0, 400, 900), rng.integers(0, 300, 900)
    cost[i, j] = rng.uniform(0.0, 1.0, 900)
    limit = np.full(cost.shape, 0.8)
    sparse = _check_matching(*assign(cost, 0.8), cost, limit)          # 400 + 300 > DENSE_MAX
    monkeypatch.setattr(assignment, "DENSE_MAX", 10 ** 6)
    dense = _check_matching(*assign(cost, 0.8), cost, limit)
    assert sparse == pytest.approx(dense, abs=1e-9) and sparse > 0


def test_pairs_over_the_cap_are_cut_cheapest_kept_and_counted():
    cost = np.array([[0.1, 0.2], [0.3, 0.9]])
    rows, cols = assign(cost, 1.0)
    assert sorted(zip(rows.tolist(), cols.tolist())) == [(0, 1), (1, 0)]      # 0.8 + 0.7 > 0.9 + 0.1
    stats = Counter()
    rows, cols = assign(cost, 1.0, max_pairs=2, stats=stats)                 # only (0, 0) and (0, 1) stay
    assert list(zip(rows.tolist(), cols.tolist())) == [(0, 0)]
    assert stats["assign_pairs_over_cap"] == 2


def test_empty_and_all_inf():
    for shape in [(0, 0), (0, 3), (3, 0)]:
        rows, cols = assign(np.zeros(shape), 0.5)
        assert rows.shape == (0,) and cols.shape == (0,)
    rows, cols = assign(np.full((3, 2), np.inf), 0.5)
    assert len(rows) == 0


def test_per_row_limit_needs_column_limit():
    with pytest.raises(ValueError, match="col_limit"):
        assign(np.zeros((2, 2)), np.array([0.5, 0.5]))


# ------------------------------------------------------------------ gated_cost

def test_gated_cost_class_gate():
    sim = np.array([[0.9, 0.2], [0.4, 0.7]])
    cost = gated_cost(sim, np.array([2, 4]), np.array([2, 2]))
    np.testing.assert_allclose(cost, [[0.1, 0.8], [np.inf, np.inf]])


def test_gated_cost_distance_gate_is_strict():
    sim = np.zeros((1, 3))
    dist = np.array([[2.999, 3.0, 10.0]])
    cost = gated_cost(sim, np.zeros(1, int), np.zeros(3, int), dist, 3.0)
    np.testing.assert_array_equal(cost, [[1.0, np.inf, np.inf]])
    # NaN distances are gated out as well; without max_distance there is no distance gate
    cost = gated_cost(sim, np.zeros(1, int), np.zeros(3, int), np.array([[np.nan, 1.0, 1.0]]), 3.0)
    assert np.isinf(cost[0, 0])
    np.testing.assert_array_equal(gated_cost(sim, np.zeros(1, int), np.zeros(3, int), dist, None), [[1, 1, 1]])


def test_gated_cost_feeds_assign():
    # (0, 0) is beyond the gate and column 1 is another class: only (1, 0) is legal
    sim = np.array([[0.95, 0.6], [0.2, 0.9]])
    dist = np.array([[5.0, 1.0], [0.5, 0.5]])
    cost = gated_cost(sim, np.array([0, 0]), np.array([0, 1]), dist, 3.0)
    rows, cols = assign(cost, 1.0)
    assert list(zip(rows.tolist(), cols.tolist())) == [(1, 0)]


def test_image_cost_kernel_equals_gated_numpy_iou_bit_for_bit():
    """The compiled class-gated 1 - IoU equals gated_cost(iou_2d) exactly, with invalid rows, zero-area and
    NaN boxes, and a hand-computed pair: [0, 0, 2, 2] vs [1, 1, 3, 3] overlap 1 of 7, cost 6/7."""
    from fusion_poly_ros.core.geometry import iou_2d
    from fusion_poly_ros.core.kernels import image_cost_kernel
    rng = np.random.default_rng(3)
    a = np.sort(rng.uniform(0, 50, (40, 2, 2)), axis=1).reshape(40, 4)[:, [0, 2, 1, 3]]
    b = np.sort(rng.uniform(0, 50, (30, 2, 2)), axis=1).reshape(30, 4)[:, [0, 2, 1, 3]]
    a[0], b[0] = [0, 0, 2, 2], [1, 1, 3, 3]
    a[1, 2], b[1, 3] = a[1, 0], b[1, 1]           # zero-area boxes
    a[2, 1], b[2, 0] = np.nan, np.nan
    a[3], b[3] = [5, 5, 6, 6], [5, 5, 6, 6]       # equal boxes, IoU 1
    valid = rng.random(40) > 0.2
    valid[:4] = True
    la, lb = rng.integers(0, 3, 40), rng.integers(0, 3, 30)
    la[:4], lb[:4] = 0, 0
    want = gated_cost(iou_2d(a, b, valid), la, lb)
    got = image_cost_kernel(a, b, valid, la, lb)
    assert got[0, 0] == pytest.approx(6 / 7) and got[3, 3] == 0.0
    assert np.isinf(got[la[:, None] != lb[None, :]]).all()
    np.testing.assert_array_equal(got.view(np.int64), want.view(np.int64))


def test_square_lap_kernel_solves_a_hand_case_and_reports_infeasible():
    """[[4, 1, 3], [2, 0, 5], [3, 2, 2]]: the optimum 1 + 2 + 2 = 5 is rows -> columns (1, 0, 2); a matrix whose
    row 1 is all +inf has no perfect matching."""
    from fusion_poly_ros.core.kernels import square_lap_kernel
    cols, feasible = square_lap_kernel(np.array([[4.0, 1, 3], [2, 0, 5], [3, 2, 2]]))
    assert feasible and cols.tolist() == [1, 0, 2]
    _, feasible = square_lap_kernel(np.array([[1.0, 2.0], [np.inf, np.inf]]))
    assert not feasible


@pytest.mark.parametrize("kind", ["uniform", "ties", "sparse_ties", "mostly_inf"])
def test_square_lap_kernel_equals_scipy_including_ties(kind):
    """The compiled solver returns scipy.optimize.linear_sum_assignment's matching itself (not only one of equal
    cost) on 1500 random feasible matrices: integer costs with many ties, and up to 80 % forbidden (+inf) pairs."""
    from scipy.optimize import linear_sum_assignment
    from fusion_poly_ros.core.kernels import square_lap_kernel
    rng = np.random.default_rng(["uniform", "ties", "sparse_ties", "mostly_inf"].index(kind))
    for _ in range(1500):
        n = int(rng.integers(1, 30))
        cost = {"uniform": lambda: rng.random((n, n)),
                "ties": lambda: rng.integers(0, 4, (n, n)).astype(float),
                "sparse_ties": lambda: np.where(rng.random((n, n)) < 0.6, np.inf, rng.integers(0, 3, (n, n)) / 2),
                "mostly_inf": lambda: np.where(rng.random((n, n)) < 0.8, np.inf, np.round(rng.random((n, n)), 2)),
                }[kind]()
        cost[np.arange(n), rng.permutation(n)] = rng.integers(0, 3, n) / 2     # one finite perfect matching
        cols, feasible = square_lap_kernel(cost)
        assert feasible
        np.testing.assert_array_equal(cols, linear_sum_assignment(cost)[1])


@pytest.mark.parametrize("seed", range(3))
def test_assign_by_components_equals_one_square_solve(seed):
    """assign solves each connected component of the eligible pairs on its own: on crowded sparse problems
    (~40 x 60, class and distance-like gates, many components, some chains) it returns the matching of the
    single (R+C)-square solve of every eligible row and column (the solver before the split)."""
    from fusion_poly_ros.core.kernels import dense_square, eligible_pairs, square_lap_kernel
    rng = np.random.default_rng(seed)
    for _ in range(50):
        r, m = int(rng.integers(20, 60)), int(rng.integers(20, 80))
        cost = rng.uniform(0.0, 1.6, (r, m))
        near = np.abs(rng.uniform(0, 30, r)[:, None] - rng.uniform(0, 30, m)[None, :]) < 1.0
        cost[~near] = np.inf
        row_limit, col_limit = rng.choice([0.5, 1.1, 1.8], r), rng.choice([0.5, 1.1, 1.8], m)
        eligible, _ = eligible_pairs(cost, row_limit, col_limit)
        rows, cols = np.flatnonzero(eligible.any(1)), np.flatnonzero(eligible.any(0))
        want_r, want_c = np.zeros(0, np.int64), np.zeros(0, np.int64)
        if len(rows):
            col_of, _ = square_lap_kernel(dense_square(cost, eligible, rows, cols, row_limit, col_limit))
            real = col_of[:len(rows)] < len(cols)
            want_r, want_c = rows[real], cols[col_of[:len(rows)][real]]
        got_r, got_c = assign(cost, row_limit, col_limit, components=True)
        np.testing.assert_array_equal(assign(cost, row_limit, col_limit)[0], want_r)
        np.testing.assert_array_equal(got_r, want_r)
        np.testing.assert_array_equal(got_c, want_c)


def test_single_pair_rule_equals_the_square_solve_including_ties():
    """kernels._pair_matched (a component of one eligible pair) decides as square_lap_kernel on
    [[c, a], [b, 0]], on random and tied values: c equal to a, c - a equal to b, zero dummies."""
    from fusion_poly_ros.core.kernels import _pair_matched, square_lap_kernel
    rng = np.random.default_rng(5)
    cases = [(c, a, b) for c, a, b in rng.choice([0.0, 0.25, 0.5, 0.55, 0.75, 0.9, 1.0], (400, 3))]
    cases += [tuple(v) for v in rng.uniform(0, 1, (400, 3))]
    cases += [(0.3, 0.1, 0.2), (0.7, 0.35, 0.35), (0.5, 0.5, 0.0), (0.0, 0.0, 0.0), (0.1 + 0.2, 0.1, 0.2)]
    for c, a, b in cases:
        cols, _ = square_lap_kernel(np.array([[c, a], [b, 0.0]]))
        assert _pair_matched(c, a, b) == (cols[0] == 0), (c, a, b)


def _image_case(rng, cameras: int, n: int, m_max: int):
    """Random projections (C, n, 4) with validity, labels of 3 classes, and per camera 0..m_max detections that
    overlap them (some cameras empty)."""
    from fusion_poly_ros.core.types import Detections2D
    centre = rng.uniform(0, 200, (cameras, n, 2))
    half = rng.uniform(5, 30, (cameras, n, 2))
    box2d = np.concatenate([centre - half, centre + half], axis=2)
    valid = rng.random((cameras, n)) > 0.2
    label = rng.integers(0, 3, n)
    dets = []
    for c in range(cameras):
        m = int(rng.integers(0, m_max + 1)) if c else 0
        src = rng.integers(0, n, m)
        b = box2d[c, src] + rng.normal(0, 6, (m, 4))
        boxes = np.column_stack([np.minimum(b[:, 0], b[:, 2]), np.minimum(b[:, 1], b[:, 3]),
                                 np.maximum(b[:, 0], b[:, 2]), np.maximum(b[:, 1], b[:, 3])])
        lab = np.where(rng.random(m) < 0.8, label[src], rng.integers(0, 3, m))
        dets.append(Detections2D(boxes, rng.random(m), lab))
    return box2d, valid, label, dets


def _per_camera_reference(box2d, valid, label, row_limit, dets, col_limit_of):
    """The matching of each camera alone: assign on gated_cost(iou_2d), concatenated as (rows, cols, cameras)."""
    from fusion_poly_ros.core.geometry import iou_2d
    parts = [(np.zeros(0, np.int64),) * 3]
    for c, d in enumerate(dets):
        if not len(d):
            continue
        cost = gated_cost(iou_2d(box2d[c], d.boxes, valid[c]), label, d.label)
        r, k = assign(cost, row_limit, col_limit_of(d), assignment.MAX_PAIRS)
        parts.append((r, k, np.full(len(r), c)))
    return tuple(np.concatenate(p) for p in zip(*parts))


@pytest.mark.parametrize("seed", range(6))
def test_match_image_boxes_of_all_cameras_equals_each_camera_alone(seed):
    """One call over 6 cameras (one without detections, labels gating, invalid rows, per-class limits, some
    limits of 1 where invalid rows at IoU 0 may match) gives each camera's own assign matching."""
    from fusion_poly_ros.core.assignment import concat_dets, match_image_boxes
    rng = np.random.default_rng(seed)
    box2d, valid, label, dets = _image_case(rng, 6, int(rng.integers(1, 40)), 30)
    limits = np.array([0.5, 0.8, 1.0 if seed % 2 else 0.7])
    d2 = concat_dets(dets)
    got = match_image_boxes(box2d, valid, label, limits[label], d2, limits[d2.label])
    want = _per_camera_reference(box2d, valid, label, limits[label], dets, lambda d: limits[d.label])
    assert len(want[0]) > 0
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)


def test_match_image_boxes_leaves_cameras_beyond_the_dense_size_to_assign(monkeypatch):
    """A camera with more eligible rows + columns than DENSE_MAX (here lowered to 12) or more eligible pairs
    than MAX_PAIRS is solved by assign (sparse solver, pair cap counted); the others by the kernel; the
    result is each camera's own matching in camera order."""
    from fusion_poly_ros.core.assignment import concat_dets, match_image_boxes
    rng = np.random.default_rng(11)
    box2d, valid, label, dets = _image_case(rng, 4, 30, 25)
    d2 = concat_dets(dets)
    limits = np.full(3, 0.9)
    solved, left_to_assign = assignment._with_assign, []
    monkeypatch.setattr(assignment, "_with_assign", lambda *a: left_to_assign.append(a[3]) or solved(*a))
    monkeypatch.setattr(assignment, "DENSE_MAX", 12)
    want = _per_camera_reference(box2d, valid, label, limits[label], dets, lambda d: limits[d.label])
    got = match_image_boxes(box2d, valid, label, limits[label], d2, limits[d2.label])
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    monkeypatch.setattr(assignment, "MAX_PAIRS", 3)
    stats = Counter()
    want = _per_camera_reference(box2d, valid, label, limits[label], dets, lambda d: limits[d.label])
    got = match_image_boxes(box2d, valid, label, limits[label], d2, limits[d2.label], stats)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    assert stats["assign_pairs_over_cap"] > 0
    assert 0 < len(left_to_assign[0]) < sum(len(d) > 0 for d in dets) and len(left_to_assign[1])


def test_match_image_boxes_hand_case_and_empty_inputs():
    """Camera 0 has no detections; in camera 1, track 0 [0, 0, 10, 10] overlaps detection 1 [0, 0, 10, 8]
    (IoU 0.8) and detection 0 [5, 0, 15, 10] (IoU 1/3), track 1 is invalid: (row 0, col 1, camera 1) only.
    No tracks, or no cameras, give no matches."""
    from fusion_poly_ros.core.assignment import concat_dets, match_image_boxes
    from fusion_poly_ros.core.types import Detections2D
    box2d = np.array([[[0, 0, 10, 10], [0, 0, 10, 8]]] * 2, dtype=float)
    valid = np.array([[True, False], [True, False]])
    dets = [Detections2D.empty(), Detections2D(np.array([[5.0, 0, 15, 10], [0, 0, 10, 8]]), np.ones(2), [0, 0])]
    d2 = concat_dets(dets)
    rows, cols, cam = match_image_boxes(box2d, valid, np.zeros(2, np.int64), np.full(2, 0.7), d2,
                                        np.full(2, 0.7))
    assert (rows.tolist(), cols.tolist(), cam.tolist()) == ([0], [1], [1])
    rows, _, _ = match_image_boxes(np.zeros((2, 0, 4)), np.zeros((2, 0), bool), np.zeros(0, np.int64), np.zeros(0),
                                   d2, np.full(2, 0.7))
    assert len(rows) == 0
    d0 = concat_dets([])
    rows, _, _ = match_image_boxes(np.zeros((0, 2, 4)), np.zeros((0, 2), bool), np.zeros(2, np.int64),
                                   np.full(2, 0.7), d0, np.zeros(0))
    assert len(rows) == 0
