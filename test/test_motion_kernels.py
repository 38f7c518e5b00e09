"""The compiled Kalman kernels against the numpy reference (motion.py, kalman.py) and hand-computed cases."""
import numpy as np
import pytest

from fusion_poly_ros.core import motion
from fusion_poly_ros.core.kalman import kf_predict_cov, kf_update
from fusion_poly_ros.core.motion import MODELS, STATE_DIM, YAW_INDEX
from fusion_poly_ros.core.motion_kernels import (MOVED_ROWS, N_MOVED, _sandwich, output_kernel, predict_kernel,
                                                 update_kernel)
from test_motion import _random_states

D = max(STATE_DIM.values())
PAD = 7.25                                   # padding columns must come back untouched
CLASS_MODEL = np.arange(len(MODELS))         # class c uses model c


def _stack(model, n, rng):
    """n tracks of `model`, half turning, half straight; padded states, SPD covariances, labels."""
    d = STATE_DIM[model]
    X = np.full((n, D), PAD)
    X[:, :d] = np.concatenate([_random_states(model, n // 2, rng, True),
                               _random_states(model, n - n // 2, rng, False)])
    A = rng.normal(size=(n, d, d))
    P = np.full((n, D, D), PAD)
    P[:, :d, :d] = A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(d)
    return X, P, np.full(n, MODELS.index(model), dtype=np.int64)


def _all_models(n, rng):
    parts = [_stack(m, n, rng) for m in MODELS]
    return tuple(np.concatenate(p) for p in zip(*parts))


def _q_table(rng):
    return rng.uniform(0.1, 2.0, (len(MODELS), D))


@pytest.mark.parametrize("grow", [True, False])
def test_predict_kernel_matches_numpy_for_every_model(grow):
    rng = np.random.default_rng(3)
    X, P, label = _all_models(40, rng)
    q, dt, q_scale = _q_table(rng), 0.37, 0.74
    Xk, Pk = X.copy(), P.copy()
    predict_kernel(Xk, Pk, label, CLASS_MODEL, q, dt, q_scale, grow)
    for c, model in enumerate(MODELS):
        sel, d = label == c, STATE_DIM[model]
        Xr, F = motion.predict(model, X[sel, :d], dt)
        Pr = kf_predict_cov(P[sel, :d, :d], F, q[c, :d] * q_scale) if grow else P[sel, :d, :d]
        np.testing.assert_allclose(Xk[sel, :d], Xr, rtol=1e-12, atol=1e-12, err_msg=model)
        np.testing.assert_allclose(Pk[sel, :d, :d], Pr, rtol=1e-11, atol=1e-11, err_msg=model)
        assert np.all(Xk[sel, d:] == PAD) and np.all(Pk[sel, d:, :] == PAD) and np.all(Pk[sel, :, d:] == PAD)


def test_predict_kernel_cv_hand_computed():
    """dt 0.5: x += 0.5 vx, vz reset; P = I gives P_xx = 1 + dt^2 + q, P_x,vx = dt, P_vz = q."""
    X = np.zeros((1, D))
    X[0, :10] = [1.0, 2.0, 0.5, 2, 4, 1.5, 2.0, -4.0, 3.0, 0.3]
    P = np.broadcast_to(np.eye(D), (1, D, D)).copy()
    predict_kernel(X, P, np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), np.full((1, D), 0.1), 0.5,
                   1.0, True)
    np.testing.assert_allclose(X[0, :10], [2.0, 0.0, 0.5, 2, 4, 1.5, 2.0, -4.0, 0.0, 0.3])
    assert P[0, 0, 0] == pytest.approx(1.35) and P[0, 0, 6] == P[0, 6, 0] == pytest.approx(0.5)
    assert P[0, 8, 8] == pytest.approx(0.1) and P[0, 0, 1] == 0.0


def test_predict_kernel_ctrv_quarter_turn():
    """omega = pi/2 over 1 s at speed pi/2 from yaw 0: a quarter circle of radius 1, to (1, 1), yaw pi/2."""
    X = np.zeros((1, D))
    X[0, :9] = [0, 0, 0, 2, 4, 1.5, np.pi / 2, 0.0, np.pi / 2]
    predict_kernel(X, np.zeros((1, D, D)), np.zeros(1, dtype=np.int64), np.array([MODELS.index("CTRV")]),
                   np.zeros((1, D)), 1.0, 1.0, False)
    np.testing.assert_allclose(X[0, [0, 1, 7]], [1.0, 1.0, np.pi / 2], atol=1e-12)


@pytest.mark.parametrize("model", MODELS)
def test_jacobian_rows_outside_the_moved_rows_are_identity_rows(model):
    """predict_kernel recomputes only MOVED_ROWS of F P F': every other row of every model's F (turning and
    straight) must be the identity's."""
    rng, d, m = np.random.default_rng(11), STATE_DIM[model], MODELS.index(model)
    X = np.concatenate([_random_states(model, 20, rng, True), _random_states(model, 20, rng, False)])
    _, F = motion.predict(model, X, 0.37)
    still = np.setdiff1d(np.arange(d), MOVED_ROWS[m, :N_MOVED[m]])
    assert np.all(F[:, still, :] == np.eye(d)[still])
    assert np.all(np.diff(MOVED_ROWS[m, :N_MOVED[m]]) > 0)


def _sandwich_reference(F, P):
    """The dense F P F' summed over F's nonzero terms in column order (the kernel's previous loops)."""
    d = len(F)
    A, out = np.zeros((d, d)), np.zeros((d, d))
    for i in range(d):
        for j in range(d):
            A[i, j] = sum((F[i, k] * P[k, j] for k in range(d) if F[i, k] != 0.0), 0.0)
    for i in range(d):
        for j in range(d):
            out[i, j] = sum((A[i, k] * F[j, k] for k in range(d) if F[j, k] != 0.0), 0.0)
    return out


def _scratch():
    return np.empty((D, D)), np.empty((D, D), dtype=np.int64), np.empty(D, dtype=np.int64)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sandwich_over_moved_rows_equals_the_full_sum(seed):
    """Identity but for rows 0, 1 (dense-ish, some exact zeros), 6 (1 on the diagonal and an off-diagonal term)
    and 8 (a zero row, as the straight bicycle's acceleration row): bit for bit the previous full loops."""
    rng, d = np.random.default_rng(seed), 10
    F = np.eye(D)
    F[[0, 1], :d] = rng.normal(size=(2, d)) * (rng.uniform(size=(2, d)) > 0.3)
    F[6, 7], F[8, 8] = rng.normal(), 0.0
    A = rng.normal(size=(D, D))
    P = A @ A.T
    expect = P.copy()
    expect[:d, :d] = _sandwich_reference(F[:d, :d], P[:d, :d])
    got = P.copy()
    _sandwich(F, got, d, np.array([0, 1, 6, 8]), *_scratch())
    assert np.array_equal(got, expect)
    same = P.copy()                                         # an identity row among the moved ones: no change
    _sandwich(F, same, d, np.array([0, 1, 3, 6, 8]), *_scratch())
    assert np.array_equal(same, expect)
    untouched = P.copy()                                    # nothing moved: F = I leaves P as it is
    _sandwich(np.eye(D), untouched, d, np.zeros(0, dtype=np.int64), *_scratch())
    assert np.array_equal(untouched, P)


def test_output_kernel_matches_to_output_rows():
    """Every model, turning and straight, chosen rows in any order (repeats allowed), and no rows."""
    rng = np.random.default_rng(9)
    X, _, label = _all_models(30, rng)
    models = CLASS_MODEL[label]
    for rows in (rng.permutation(len(X)), rng.integers(0, len(X), 17), np.zeros(0, dtype=np.int64)):
        boxes, vel = output_kernel(X, rows, models[rows], motion.bicycle_slip(models[rows], X[rows]))
        ref_boxes, ref_vel = motion.to_output_rows(models[rows], X[rows])
        assert boxes.shape == (len(rows), 7) and vel.shape == (len(rows), 2)
        assert np.array_equal(boxes, ref_boxes)
        np.testing.assert_allclose(vel, ref_vel, rtol=1e-12, atol=1e-12)


def test_bicycle_slip_only_on_bicycle_rows():
    rng = np.random.default_rng(4)
    X, _, label = _all_models(6, rng)
    slip = motion.bicycle_slip(CLASS_MODEL[label], X)
    bicycle = label == MODELS.index("BICYCLE")
    assert np.all(slip[~bicycle] == 0.0) and np.all(slip[bicycle] != 0.0)
    np.testing.assert_allclose(slip[bicycle], np.arctan(motion.SLIP_RATIO * np.tan(X[bicycle, 9])), rtol=1e-15)
    assert motion.bicycle_slip(np.zeros(0, dtype=np.int64), np.zeros((0, D))).shape == (0,)


def _measurements(X, label, rng):
    z = np.empty((len(X), 9))
    for c, model in enumerate(MODELS):
        sel = label == c
        z_hat, _ = motion.measure(model, X[sel, :STATE_DIM[model]])
        z[sel] = z_hat + rng.normal(scale=0.3, size=z_hat.shape)
    z[::5, 8] = np.where(z[::5, 8] > 0, z[::5, 8] - 2 * np.pi, z[::5, 8] + 2 * np.pi)   # yaw residual wraps
    return z


def test_update_kernel_matches_numpy_for_every_model():
    rng = np.random.default_rng(5)
    X, P, label = _all_models(30, rng)
    z = _measurements(X, label, rng)
    R = rng.uniform(0.2, 3.0, (len(MODELS), 9))
    rows = rng.permutation(len(X))[: 2 * len(X) // 3]
    Xk, Pk = X.copy(), P.copy()
    update_kernel(Xk, Pk, rows, z[rows], label, CLASS_MODEL, R)
    other = np.setdiff1d(np.arange(len(X)), rows)
    assert np.array_equal(Xk[other], X[other]) and np.array_equal(Pk[other], P[other])
    for c, model in enumerate(MODELS):
        r, d = rows[label[rows] == c], STATE_DIM[model]
        z_hat, H = motion.measure(model, X[r, :d])
        Xr, Pr = kf_update(X[r, :d], P[r, :d, :d], z[r], z_hat, H, R[label[r]], YAW_INDEX[model])
        np.testing.assert_allclose(Xk[r, :d], Xr, rtol=1e-10, atol=1e-10, err_msg=model)
        np.testing.assert_allclose(Pk[r, :d, :d], Pr, rtol=1e-9, atol=1e-10, err_msg=model)
        assert np.all(Xk[r, d:] == PAD) and np.all(Pk[r, d:, :] == PAD) and np.all(Pk[r, :, d:] == PAD)
        assert np.all((Xk[r, YAW_INDEX[model]] >= -np.pi) & (Xk[r, YAW_INDEX[model]] < np.pi))


def test_update_kernel_cv_hand_computed():
    """P = 4 I, R = 1: the gain of every measured column is 4 / 5, its variance 4 / 5; vz keeps 4; the yaw
    residual -pi + 0.1 - (pi - 0.1) wraps to 0.2."""
    X = np.zeros((1, D))
    X[0, :10] = [1.0, 2.0, 0.0, 2.0, 4.0, 1.5, 1.0, 0.0, 0.0, np.pi - 0.1]
    P = 4.0 * np.broadcast_to(np.eye(D), (1, D, D)).copy()
    z = np.array([[6.0, 2.0, 0.0, 2.0, 4.0, 1.5, 1.0, 5.0, -np.pi + 0.1]])
    update_kernel(X, P, np.zeros(1, dtype=np.int64), z, np.zeros(1, dtype=np.int64),
                  np.zeros(1, dtype=np.int64), np.ones((1, 9)))
    np.testing.assert_allclose(X[0, [0, 1, 7, 8]], [5.0, 2.0, 4.0, 0.0], atol=1e-12)
    assert X[0, 9] == pytest.approx(-np.pi + 0.06)        # pi - 0.1 + 0.8 * 0.2, wrapped
    np.testing.assert_allclose(np.diag(P[0])[:10], [0.8] * 8 + [4.0, 0.8], atol=1e-12)
    assert np.count_nonzero(P[0, :10, :10] - np.diag(np.diag(P[0, :10, :10]))) == 0


def test_update_kernel_rows_are_independent():
    """One call over two disjoint row groups (the tracker's stages 1 and 2) equals a call per group."""
    rng = np.random.default_rng(6)
    X, P, label = _all_models(12, rng)
    z = _measurements(X, label, rng)
    R = rng.uniform(0.2, 3.0, (len(MODELS), 9))
    rows = rng.permutation(len(X))[:40]
    X1, P1, X2, P2 = X.copy(), P.copy(), X.copy(), P.copy()
    update_kernel(X1, P1, rows, z[rows], label, CLASS_MODEL, R)
    for part in (rows[:15], rows[15:]):
        update_kernel(X2, P2, part, z[part], label, CLASS_MODEL, R)
    assert np.array_equal(X1, X2) and np.array_equal(P1, P2)
