"""Behaviour of the vectorised motion models and the batched Kalman filter."""
import numpy as np
import pytest

from fusion_poly_ros.core import motion
from fusion_poly_ros.core.kalman import kf_predict_cov, kf_update, wrap_angle
from fusion_poly_ros.core.motion import (
    MEAS_DIM, MODELS, STATE_DIM, YAW_INDEX, init_state, measure, noise, predict, to_output)

BOX = np.array([[10.0, -5.0, 1.0, 2.0, 4.5, 1.6, 0.3]])


def _run(model, X, dt, steps):
    for _ in range(steps):
        X, _ = predict(model, X, dt)
    return X


def _fd_jacobian(fun, X, yaw_out, eps=1e-6):
    """Central differences of fun (N, d) -> (N, k); the yaw output column is differenced modulo 2 pi."""
    n, d = X.shape
    cols = []
    for j in range(d):
        dx = np.zeros(d)
        dx[j] = eps
        diff = fun(X + dx) - fun(X - dx)
        diff[:, yaw_out] = wrap_angle(diff[:, yaw_out])
        cols.append(diff / (2 * eps))
    return np.stack(cols, axis=2)


def _random_states(model, n, rng, turn):
    """States with sizes > 0, moderate speed, and a turn rate / steering in the chosen branch."""
    X = np.zeros((n, STATE_DIM[model]))
    X[:, :3] = rng.uniform(-50, 50, (n, 3))
    X[:, 3:6] = rng.uniform(1, 5, (n, 3))
    X[:, YAW_INDEX[model]] = rng.uniform(-3.0, 3.0, n)
    if model in ("CV", "CA"):
        X[:, 6:9] = rng.uniform(-8, 8, (n, 3))
        if model == "CA":
            X[:, 9:12] = rng.uniform(-2, 2, (n, 3))
        return X
    X[:, 6] = rng.uniform(-10, 10, n)
    if model in ("CTRA", "BICYCLE"):
        X[:, 7] = rng.uniform(-2, 2, n)
    sign = rng.choice([-1.0, 1.0], n)
    if model == "BICYCLE":
        X[:, 9] = sign * (rng.uniform(0.05, 0.5, n) if turn else rng.uniform(0, 1e-4, n))
    else:
        X[:, -1] = sign * (rng.uniform(0.05, 1.0, n) if turn else rng.uniform(0, 5e-4, n))
    return X


# ------------------------------------------------------------------ wrap_angle

def test_wrap_angle_range_and_values():
    # -pi - 4e-16: np.mod rounds the shifted angle up to exactly 2 pi; the result must still be < pi
    a = np.array([np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 0.5, 2 * np.pi + 0.5, -np.pi - 4e-16,
                  np.nextafter(np.pi, 0)])
    w = wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(w[:7], [-np.pi, -np.pi, -np.pi, -np.pi, 0.5, 0.5, -np.pi], atol=1e-12)
    assert w[7] == np.nextafter(np.pi, 0)
    assert isinstance(wrap_angle(4.0), float)
    assert wrap_angle(-np.pi - 1e-12) == pytest.approx(np.pi - 1e-12, abs=1e-15)


# ------------------------------------------------------------------ init / layout

def test_public_constants():
    assert MODELS == ("CV", "CA", "CTRV", "CTRA", "BICYCLE")
    assert STATE_DIM == {"CV": 10, "CA": 13, "CTRV": 9, "CTRA": 10, "BICYCLE": 10}
    assert YAW_INDEX == {"CV": 9, "CA": 12, "CTRV": 7, "CTRA": 8, "BICYCLE": 8}
    assert MEAS_DIM == 9


def test_init_state_layouts():
    vel = np.array([[3.0, 4.0]])
    np.testing.assert_allclose(init_state("CV", BOX, vel), [[10, -5, 1, 2, 4.5, 1.6, 3, 4, 0, 0.3]])
    np.testing.assert_allclose(init_state("CA", BOX, vel), [[10, -5, 1, 2, 4.5, 1.6, 3, 4, 0, 0, 0, 0, 0.3]])
    np.testing.assert_allclose(init_state("CTRV", BOX, vel), [[10, -5, 1, 2, 4.5, 1.6, 5, 0.3, 0]])
    np.testing.assert_allclose(init_state("CTRA", BOX, vel), [[10, -5, 1, 2, 4.5, 1.6, 5, 0, 0.3, 0]])
    np.testing.assert_allclose(init_state("BICYCLE", BOX, vel), [[10, -5, 1, 2, 4.5, 1.6, 5, 0, 0.3, 0]])


def test_init_rows_equals_init_state_per_model_bit_for_bit():
    """Rows of every model mixed (yaws beyond pi to wrap), padded to 13 columns with zeros; and no rows."""
    rng = np.random.default_rng(4)
    models = rng.permutation(np.repeat(np.arange(len(MODELS)), 4))
    boxes = np.c_[rng.normal(0, 20, (len(models), 6)), rng.uniform(-9, 9, len(models))]
    vel = rng.normal(0, 5, (len(models), 2))
    X = motion.init_rows(models, boxes, vel, 13)
    for m, name in enumerate(MODELS):
        sel = models == m
        d = STATE_DIM[name]
        np.testing.assert_array_equal(X[sel, :d], init_state(name, boxes[sel], vel[sel]))
        assert not X[sel, d:].any()
    assert motion.init_rows(np.zeros(0, np.int64), np.zeros((0, 7)), np.zeros((0, 2)), 13).shape == (0, 13)


def test_init_state_empty_and_bad_input():
    for model in MODELS:
        assert init_state(model, np.zeros((0, 7)), np.zeros((0, 2))).shape == (0, STATE_DIM[model])
        X, F = predict(model, np.zeros((0, STATE_DIM[model])), 0.5)
        assert X.shape == (0, STATE_DIM[model]) and F.shape == (0, STATE_DIM[model], STATE_DIM[model])
    with pytest.raises(ValueError, match="boxes"):
        init_state("CV", np.zeros((2, 6)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="velocity"):
        init_state("CV", np.zeros((2, 7)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="unknown motion model"):
        predict("CTRX", np.zeros((1, 9)), 0.5)
    with pytest.raises(ValueError, match="X: CTRV"):
        predict("CTRV", np.zeros((1, 10)), 0.5)
    with pytest.raises(ValueError, match="dt"):
        predict("CTRV", np.zeros((3, 9)), np.ones(2))
    with pytest.raises(ValueError, match="unknown class"):
        noise("CTRV", "tram")


# ------------------------------------------------------------------ known trajectories

def test_cv_straight_line_and_vz_reset():
    X = init_state("CV", BOX, np.array([[2.0, -1.0]]))
    X[0, 8] = 3.0  # vz is not propagated and reset by the step
    out = _run("CV", X, 0.5, 8)
    np.testing.assert_allclose(out[0, :2], [10 + 2 * 4, -5 - 1 * 4])
    assert out[0, 2] == 1.0 and out[0, 8] == 0.0
    np.testing.assert_allclose(out[0, [3, 4, 5, 6, 7, 9]], [2, 4.5, 1.6, 2, -1, 0.3])


def test_ctrv_circle_closed_form():
    v, om, dt, k = 6.0, 0.4, 0.25, 70  # 70 * 0.1 rad = 7 rad: more than a full turn, crosses +-pi
    X = np.array([[10.0, -5.0, 1.0, 2.0, 4.5, 1.6, v, 2.5, om]])
    centre = np.array([10.0 - v / om * np.sin(2.5), -5.0 + v / om * np.cos(2.5)])
    for i in range(1, k + 1):
        X, _ = predict("CTRV", X, dt)
        th = 2.5 + om * dt * i
        np.testing.assert_allclose(X[0, :2], [10 + v / om * (np.sin(th) - np.sin(2.5)),
                                              -5 + v / om * (np.cos(2.5) - np.cos(th))], atol=1e-9)
        assert np.hypot(*(X[0, :2] - centre)) == pytest.approx(v / om, rel=1e-10)
        assert -np.pi <= X[0, 7] < np.pi
        assert X[0, 7] == pytest.approx(wrap_angle(th), abs=1e-9)
    np.testing.assert_allclose(X[0, [2, 3, 4, 5, 6, 8]], [1, 2, 4.5, 1.6, v, om])


def test_ctrv_small_omega_is_straight_line():
    X = np.array([[0.0, 0.0, 0.0, 1, 1, 1, 4.0, np.pi / 3, 5e-4]])
    out, _ = predict("CTRV", X, 0.5)
    np.testing.assert_allclose(out[0, :2], [2.0 * np.cos(np.pi / 3), 2.0 * np.sin(np.pi / 3)])
    assert out[0, 7] == pytest.approx(np.pi / 3 + 2.5e-4)


def test_ca_constant_acceleration():
    X = np.zeros((1, 13))
    X[0, :6] = [1, 2, 3, 2, 4, 1.5]
    X[0, 6:12] = [3, -2, 0.5, 0.8, 0.4, -0.2]
    X[0, 12] = 1.0
    t = 0.2 * 15
    out = _run("CA", X, 0.2, 15)
    np.testing.assert_allclose(out[0, :3], [1 + 3 * t + 0.4 * t**2, 2 - 2 * t + 0.2 * t**2, 3 + 0.5 * t - 0.1 * t**2])
    np.testing.assert_allclose(out[0, 6:9], [3 + 0.8 * t, -2 + 0.4 * t, 0.5 - 0.2 * t])
    np.testing.assert_allclose(out[0, [3, 4, 5, 9, 10, 11, 12]], [2, 4, 1.5, 0.8, 0.4, -0.2, 1.0])


def _integrate_ctra(x, y, v, a, th, om, t, steps=20000):
    """Reference solution of x' = v cos th, y' = v sin th, v' = a, th' = om by the midpoint rule."""
    h = t / steps
    tm = (np.arange(steps) + 0.5) * h
    vel = v + a * tm
    ang = th + om * tm
    return x + h * np.sum(vel * np.cos(ang)), y + h * np.sum(vel * np.sin(ang))


@pytest.mark.parametrize("om", [0.7, -0.3, 0.0005])
def test_ctra_matches_integrated_trajectory(om):
    X = np.array([[1.0, 2.0, 0.0, 1, 1, 1, 3.0, 1.2, -0.4, om]])
    dt, k = 0.5, 6
    out = _run("CTRA", X, dt, k)
    t = dt * k
    if abs(om) < 1e-3:  # straight-line branch: each step moves v dt + a dt^2/2 along that step's start heading
        ti = dt * np.arange(k)
        step = (3.0 + 1.2 * ti) * dt + 0.6 * dt**2
        ang = -0.4 + om * ti
        np.testing.assert_allclose(out[0, :2], [1 + np.sum(step * np.cos(ang)), 2 + np.sum(step * np.sin(ang))])
    else:
        np.testing.assert_allclose(out[0, :2], _integrate_ctra(1.0, 2.0, 3.0, 1.2, -0.4, om, t), atol=1e-6)
    assert out[0, 6] == pytest.approx(3.0 + 1.2 * t)
    assert out[0, 8] == pytest.approx(wrap_angle(-0.4 + om * t))


def test_bicycle_small_beta_constant_acceleration_along_heading():
    X = init_state("BICYCLE", BOX, np.array([[3.0, 4.0]]))
    X[0, 7] = 0.6
    dt, k = 0.5, 10
    out = _run("BICYCLE", X, dt, k)
    t = dt * k
    d = 5 * t + 0.3 * t**2
    np.testing.assert_allclose(out[0, :2], [10 + d * np.cos(0.3), -5 + d * np.sin(0.3)])
    assert out[0, 6] == pytest.approx(5 + 0.6 * t)
    np.testing.assert_allclose(out[0, [2, 3, 4, 5, 7, 8, 9]], [1, 2, 4.5, 1.6, 0.6, 0.3, 0.0])


def test_bicycle_large_beta_turns_on_circle_and_resets_acceleration():
    sigma, v, l, dt = 0.3, 4.0, 2.0, 0.5
    beta = np.arctan(0.5 * np.tan(sigma))
    lr = 0.4 * l
    X = np.array([[0.0, 0.0, 0.0, 1.0, l, 1.0, v, 1.5, 0.2, sigma]])
    radius = lr / np.sin(beta)
    centre = np.array([-radius * np.sin(0.2 + beta), radius * np.cos(0.2 + beta)])
    for i in range(1, 6):
        X, _ = predict("BICYCLE", X, dt)
        assert np.hypot(*(X[0, :2] - centre)) == pytest.approx(radius, rel=1e-10)
        assert X[0, 8] == pytest.approx(wrap_angle(0.2 + i * v / lr * np.sin(beta) * dt))
        assert X[0, 6] == v and X[0, 7] == 0.0


def test_yaw_wraps_when_crossing_pi():
    X = np.array([[0.0, 0, 0, 1, 1, 1, 5.0, 3.1, 0.5]])
    out, _ = predict("CTRV", X, 0.5)
    assert -np.pi <= out[0, 7] < np.pi
    assert out[0, 7] == pytest.approx(3.35 - 2 * np.pi)
    ctra = np.array([[0.0, 0, 0, 1, 1, 1, 5.0, 0.0, -3.1, -0.5]])
    assert predict("CTRA", ctra, 0.5)[0][0, 8] == pytest.approx(2 * np.pi - 3.35)


# ------------------------------------------------------------------ Jacobians

# Columns the reference deliberately leaves out of the analytic Jacobians (l and sigma for BICYCLE).
_IGNORED_F_COLS = {"BICYCLE": [4, 9]}
_IGNORED_H_COLS = {"BICYCLE": [9]}


@pytest.mark.parametrize("model,turn", [("CV", False), ("CA", False), ("CTRV", False), ("CTRV", True),
                                        ("CTRA", False), ("CTRA", True), ("BICYCLE", False),
                                        ("BICYCLE", True)])
def test_transition_jacobian_matches_finite_differences(model, turn):
    rng = np.random.default_rng(3)
    X = _random_states(model, 40, rng, turn)
    dt = rng.uniform(0.1, 0.6, 40)
    _, F = predict(model, X, dt)
    num = _fd_jacobian(lambda S: predict(model, S, dt)[0], X, YAW_INDEX[model])
    keep = [j for j in range(STATE_DIM[model]) if j not in _IGNORED_F_COLS.get(model, [])]
    np.testing.assert_allclose(F[:, :, keep], num[:, :, keep], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("model", MODELS)
def test_measurement_jacobian_matches_finite_differences(model):
    rng = np.random.default_rng(4)
    X = _random_states(model, 40, rng, turn=True)
    _, H = measure(model, X)
    num = _fd_jacobian(lambda S: measure(model, S)[0], X, 8)
    keep = [j for j in range(STATE_DIM[model]) if j not in _IGNORED_H_COLS.get(model, [])]
    np.testing.assert_allclose(H[:, :, keep], num[:, :, keep], atol=1e-6, rtol=1e-6)
    for j in _IGNORED_H_COLS.get(model, []):
        assert np.all(H[:, :, j] == 0.0)


def test_ctrv_small_omega_jacobian_drops_omega_terms():
    X = np.array([[0.0, 0, 0, 1, 1, 1, 4.0, 0.7, 1e-4]])
    _, F = predict("CTRV", X, 0.5)
    assert F[0, 0, 8] == 0.0 and F[0, 1, 8] == 0.0 and F[0, 7, 8] == 0.5


# ------------------------------------------------------------------ per-track dt

@pytest.mark.parametrize("model", MODELS)
def test_per_track_dt_equals_separate_runs(model):
    rng = np.random.default_rng(5)
    X = np.concatenate([_random_states(model, 3, rng, True), _random_states(model, 3, rng, False)])
    dt = np.array([0.1, 0.25, 0.5, 0.45, 0.05, 1.0])
    X0 = X.copy()
    Xb, Fb = predict(model, X, dt)
    np.testing.assert_array_equal(X, X0)  # the input is not modified
    for i in range(len(X)):
        Xi, Fi = predict(model, X[i:i + 1], float(dt[i]))
        np.testing.assert_array_equal(Xb[i], Xi[0])
        np.testing.assert_array_equal(Fb[i], Fi[0])


# ------------------------------------------------------------------ output

def test_to_output_world_velocity():
    ctrv = np.array([[1.0, 2, 3, 4, 5, 6, 2.0, np.pi / 2, 0.1]])
    boxes, vel = to_output("CTRV", ctrv)
    np.testing.assert_allclose(boxes, [[1, 2, 3, 4, 5, 6, np.pi / 2]])
    np.testing.assert_allclose(vel, [[0.0, 2.0]], atol=1e-12)
    bike = np.array([[0.0, 0, 0, 1, 2, 1, 3.0, 0.5, 0.0, 0.4]])
    beta = np.arctan(0.5 * np.tan(0.4))
    np.testing.assert_allclose(to_output("BICYCLE", bike)[1], [[3 * np.cos(beta), 3 * np.sin(beta)]])
    ctra = np.array([[0.0, 0, 0, 1, 1, 1, -2.0, 1.0, np.pi, 0.0]])
    np.testing.assert_allclose(to_output("CTRA", ctra)[1], [[2.0, 0.0]], atol=1e-12)
    cv = init_state("CV", BOX, np.array([[1.5, -0.5]]))
    boxes, vel = to_output("CV", cv)
    np.testing.assert_allclose(boxes, BOX)
    np.testing.assert_allclose(vel, [[1.5, -0.5]])
    ca = init_state("CA", BOX, np.array([[1.5, -0.5]]))
    np.testing.assert_allclose(to_output("CA", ca)[0], BOX)
    np.testing.assert_allclose(to_output("CA", ca)[1], [[1.5, -0.5]])


def test_to_output_rows_equals_to_output_per_model():
    """Mixed models in one padded stack, shuffled: each row's box and velocity as its own model gives them."""
    rng = np.random.default_rng(11)
    stacks = [_random_states(m, 9, rng, turn=i < len(MODELS)) for i, m in enumerate(MODELS * 2)]
    models = np.repeat(np.tile(np.arange(len(MODELS)), 2), 9)
    X = np.full((len(models), max(STATE_DIM.values())), np.nan)     # padding must not leak into the output
    for k, part in enumerate(stacks):
        X[9 * k: 9 * k + 9, : part.shape[1]] = part
    order = rng.permutation(len(X))
    boxes, vel = motion.to_output_rows(models[order], X[order])
    for k, part in enumerate(stacks):
        at = np.argsort(order)[9 * k: 9 * k + 9]
        ref_boxes, ref_vel = to_output(MODELS[models[9 * k]], part)
        np.testing.assert_array_equal(boxes[at], ref_boxes)
        np.testing.assert_array_equal(vel[at], ref_vel)
    assert motion.to_output_rows(np.zeros(0, np.int64), np.zeros((0, 13)))[1].shape == (0, 2)


def test_measure_ctrv_hand_computed():
    X = np.array([[1.0, 2, 3, 4, 5, 6, 2.0, np.pi / 6, 0.3]])
    z, H = measure("CTRV", X)
    np.testing.assert_allclose(z, [[1, 2, 3, 4, 5, 6, np.sqrt(3), 1.0, np.pi / 6]])
    assert H.shape == (1, 9, 9)
    np.testing.assert_allclose(H[0, 6], [0, 0, 0, 0, 0, 0, np.sqrt(3) / 2, -1.0, 0])
    np.testing.assert_allclose(H[0, 7], [0, 0, 0, 0, 0, 0, 0.5, np.sqrt(3), 0])


# ------------------------------------------------------------------ noise tables

def test_noise_official_numbers():
    Q, R, P0 = noise("CTRV", "car")
    np.testing.assert_allclose(Q, 0.49 * np.array([1, 1, 1, 1, 1, 1, 2, 0.5, 1]))
    np.testing.assert_allclose(R, [1, 1, 1, 1, 1, 1, 2, 2, 0.5])
    np.testing.assert_allclose(P0, [4, 4, 4, 4, 4, 4, 1000, 1, 0.1])
    Q, R, P0 = noise("CTRV", "pedestrian")
    np.testing.assert_allclose(Q, [0.36] * 6 + [0.72, 0.18, 0.36])
    Q, R, P0 = noise("CV", "trailer")
    np.testing.assert_allclose(Q, [0.04] * 6 + [0.08, 0.08, 0.04, 0.02])
    np.testing.assert_allclose(R, [0.001] * 6 + [0.002, 0.002, 0.0005])
    np.testing.assert_allclose(P0, [0.01] * 10)
    Q, R, P0 = noise("BICYCLE", "bicycle")
    np.testing.assert_allclose(Q, [0.81] * 6 + [1.62, 0.81, 0.405, 0.81])
    np.testing.assert_allclose(R, [1, 1, 1, 1, 1, 1, 2, 2, 0.5])
    np.testing.assert_allclose(P0, [10] * 6 + [10000, 10, 10, 10])
    Q, R, P0 = noise("BICYCLE", "motorcycle")
    np.testing.assert_allclose(Q, [0.25] * 6 + [0.5, 0.25, 0.125, 0.25])
    np.testing.assert_allclose(P0, [10] * 6 + [1000, 10, 10, 10])
    for model in MODELS:
        Q, R, P0 = noise(model, "truck")
        assert Q.shape == P0.shape == (STATE_DIM[model],) and R.shape == (MEAS_DIM,)


# ------------------------------------------------------------------ Kalman filter

def test_kf_predict_cov_hand_computed():
    P = np.eye(10)[None]
    _, F = predict("CV", np.zeros((1, 10)), 0.5)
    P1 = kf_predict_cov(P, F, np.full(10, 0.1))
    assert P1[0, 0, 0] == pytest.approx(1 + 0.25 + 0.1)
    assert P1[0, 0, 6] == pytest.approx(0.5)
    assert P1[0, 8, 8] == pytest.approx(0.1)   # vz row of F is zero
    np.testing.assert_allclose(kf_predict_cov(P, F[0], np.full(10, 0.1)), P1)
    np.testing.assert_allclose(kf_predict_cov(P, F, np.full((1, 10), 0.1)), P1)
    with pytest.raises(ValueError, match="Q"):
        kf_predict_cov(P, F, np.ones(9))


def test_kf_scalar_update_without_yaw():
    """2-D position measurement of a 3-state filter, hand-computed gain."""
    X = np.array([[1.0, 2.0, 5.0]])
    P = np.diag([4.0, 1.0, 9.0])[None]
    H = np.array([[[1.0, 0, 0], [0, 1.0, 0]]])
    z = np.array([[3.0, 0.0]])
    Xp, Pp = kf_update(X, P, z, X[:, :2], H, np.array([1.0, 1.0]), None)
    np.testing.assert_allclose(Xp, [[1 + 0.8 * 2, 2 - 0.5 * 2, 5.0]])
    np.testing.assert_allclose(Pp, np.diag([0.8, 0.5, 9.0])[None])


def test_kf_update_noise_shapes_agree():
    rng = np.random.default_rng(6)
    X = _random_states("CTRV", 4, rng, True)
    Q, R, P0 = noise("CTRV", "car")
    P = np.broadcast_to(np.diag(P0), (4, 9, 9)).copy()
    z_hat, H = measure("CTRV", X)
    z = z_hat + rng.normal(0, 0.5, z_hat.shape)
    ref = kf_update(X, P, z, z_hat, H, R, YAW_INDEX["CTRV"])
    for r in (np.tile(R, (4, 1)), np.broadcast_to(np.diag(R), (4, 9, 9))):
        got = kf_update(X, P, z, z_hat, H, r, YAW_INDEX["CTRV"])
        np.testing.assert_allclose(got[0], ref[0])
        np.testing.assert_allclose(got[1], ref[1])
    with pytest.raises(ValueError, match="R"):
        kf_update(X, P, z, z_hat, H, np.ones(8), YAW_INDEX["CTRV"])
    with pytest.raises(ValueError, match="H"):
        kf_update(X, P, z, z_hat, H[:, :, :8], R, YAW_INDEX["CTRV"])


def test_kf_update_empty_stack():
    Xp, Pp = kf_update(np.zeros((0, 9)), np.zeros((0, 9, 9)), np.zeros((0, 9)), np.zeros((0, 9)),
                       np.zeros((0, 9, 9)), np.ones(9), YAW_INDEX["CTRV"])
    assert Xp.shape == (0, 9) and Pp.shape == (0, 9, 9)


def test_kf_yaw_residual_wrapped_across_pi():
    X = init_state("CV", np.array([[0, 0, 0, 2, 4, 1.5, 3.1]]), np.zeros((1, 2)))
    Q, R, P0 = noise("CV", "car")
    P = np.diag(np.full(10, 0.5))[None]
    z_hat, H = measure("CV", X)
    z = z_hat.copy()
    z[0, 8] = -3.1
    Xp, _ = kf_update(X, P, z, z_hat, H, R, YAW_INDEX["CV"])
    residual = 2 * np.pi - 6.2
    expected = wrap_angle(3.1 + 0.5 / (0.5 + 0.5) * residual)   # gain 0.5 on the decoupled yaw state
    assert -np.pi <= Xp[0, 9] < np.pi
    assert Xp[0, 9] == pytest.approx(expected)
    assert abs(wrap_angle(Xp[0, 9] - 3.1)) < 0.05


def test_kf_converges_on_noisy_cv_trajectories():
    rng = np.random.default_rng(7)
    n, dt, sigma = 200, 0.5, 0.5
    truth = np.zeros((n, 10))
    truth[:, :2] = rng.uniform(-20, 20, (n, 2))
    truth[:, 3:6] = [2.0, 4.5, 1.6]
    truth[:, 6:8] = rng.uniform(-10, 10, (n, 2))
    truth[:, 9] = rng.uniform(-np.pi, np.pi, n)
    R = np.full(9, sigma**2)
    Q = np.full(10, 1e-6)

    def observe(state):
        z = measure("CV", state)[0] + rng.normal(0, sigma, (n, 9))
        z[:, 8] = wrap_angle(z[:, 8])
        return z

    z0 = observe(truth)
    X = init_state("CV", np.column_stack([z0[:, :6], z0[:, 8]]), z0[:, 6:8])
    P = np.broadcast_to(np.diag(np.full(10, 10.0)), (n, 10, 10)).copy()
    raw_err = []
    for _ in range(20):
        truth, _ = predict("CV", truth, dt)
        X, F = predict("CV", X, dt)
        P = kf_predict_cov(P, F, Q)
        z = observe(truth)
        raw_err.append(z[:, :2] - truth[:, :2])
        z_hat, H = measure("CV", X)
        X, P = kf_update(X, P, z, z_hat, H, R, YAW_INDEX["CV"])
    pos_rms = np.sqrt(np.mean((X[:, :2] - truth[:, :2]) ** 2))
    raw_rms = np.sqrt(np.mean(np.square(raw_err)))
    assert raw_rms == pytest.approx(sigma, rel=0.1)
    assert pos_rms < 0.5 * sigma
    # the filter's own position uncertainty agrees with the real error
    assert pos_rms == pytest.approx(np.sqrt(np.mean(P[:, [0, 1], [0, 1]])), rel=0.15)
    assert np.sqrt(np.mean((X[:, 3:6] - truth[:, 3:6]) ** 2)) < 0.3 * sigma   # static sizes: ~ sigma / sqrt(21)
    assert np.sqrt(np.mean((X[:, 6:8] - truth[:, 6:8]) ** 2)) < 0.15 * sigma
    assert np.sqrt(np.mean(wrap_angle(X[:, 9] - truth[:, 9]) ** 2)) < 0.3 * sigma
    assert np.all((X[:, 9] >= -np.pi) & (X[:, 9] < np.pi))


def test_bicycle_steering_stays_zero_through_filter_cycles():
    """sigma is unobservable (zero H column, no F coupling, diagonal P0/Q): it must stay exactly 0."""
    rng = np.random.default_rng(8)
    X = init_state("BICYCLE", BOX.repeat(5, 0) + rng.normal(0, 0.1, (5, 7)), rng.normal(0, 3, (5, 2)))
    Q, R, P0 = noise("BICYCLE", "bicycle")
    P = np.broadcast_to(np.diag(P0), (5, 10, 10)).copy()
    for _ in range(10):
        X, F = predict("BICYCLE", X, 0.5)
        P = kf_predict_cov(P, F, Q)
        z_hat, H = measure("BICYCLE", X)
        X, P = kf_update(X, P, z_hat + rng.normal(0, 1, z_hat.shape), z_hat, H, R, YAW_INDEX["BICYCLE"])
    assert np.all(X[:, 9] == 0.0)
    assert np.all(P[:, 9, :9] == 0.0)


def test_motion_reexports_kalman_helpers():
    assert motion.kf_update is kf_update and motion.kf_predict_cov is kf_predict_cov
    assert motion.wrap_angle is wrap_angle
