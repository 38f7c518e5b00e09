"""Image-plane EKF update: a hand-computed case, frozen columns, gate, border bounds, Jacobian, the compiled EKF
step against numpy, several motion models in one batch."""
import numpy as np
import pytest

from fusion_poly_ros.core import kernels, motion
from fusion_poly_ros.core.camera_update import (CameraUpdateSettings, RowViews, _gate_table, image_update,
                                                image_update_rows, measured_bounds, predicted_bounds)
from fusion_poly_ros.core.types import CameraView

F, CX, CY = 1000.0, 800.0, 450.0
# camera looking along world +x: camera x = -world y, camera y = -world z, depth = world x
W2C = np.eye(4)
W2C[:3, :3] = [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]
CAM = CameraView("CAM_TEST", 0.0, [[F, 0, CX], [0, F, CY], [0, 0, 1]], W2C, 1600, 900)
DEPTH, L, W, H = 20.0, 4.0, 2.0, 1.5


def _settings(pixel_std=2.0, rel=0.0, gate=0.999):
    return CameraUpdateSettings(pixel_std, np.full(7, rel), gate)


def _cv_track(p=1.0, y=0.0, shape_var=0.0):
    """A CV track: position variance p, velocity 0.5, size and yaw `shape_var` (0: known exactly)."""
    X = np.zeros((1, 10))
    X[0, :6] = [DEPTH, y, 0.0, W, L, H]
    P = np.diag(np.r_[np.full(3, p), np.full(3, shape_var), np.full(3, 0.5), shape_var])[None].copy()
    return X, P


def _exact_bounds(y=0.0):
    near = DEPTH - L / 2
    return np.array([[CX + F * (y - W / 2) / near, CY - F * (H / 2) / near,
                      CX + F * (y + W / 2) / near, CY + F * (H / 2) / near]])


def test_predicted_bounds_and_jacobian_match_the_pinhole_formulas():
    X, _ = _cv_track()
    box, valid, J = predicted_bounds("CV", X, CAM, 0.0)
    assert valid[0].all()
    np.testing.assert_allclose(box, _exact_bounds(), atol=1e-9)
    near = DEPTH - L / 2
    a, b, c = F / near, F * (W / 2) / near ** 2, F * (H / 2) / near ** 2
    # world (x = depth, y = -camera x, z = -camera y)
    expect = np.array([[b, -a, 0], [c, 0, -a], [-b, -a, 0], [-c, 0, -a]])
    np.testing.assert_allclose(J[0, :, :3], expect, rtol=1e-9)
    # the near face's bounds by width (x bounds, -+ a / 2), height (y bounds) and length (the face moves closer)
    np.testing.assert_allclose(J[0, :, 3], [-a / 2, 0, a / 2, 0], rtol=1e-9)
    np.testing.assert_allclose(J[0, :, 5], [0, -a / 2, 0, a / 2], rtol=1e-9)
    np.testing.assert_allclose(J[0, :, 4], -0.5 * expect[:, 0], rtol=1e-9)


def test_a_pixel_residual_moves_the_position_by_the_hand_computed_gain():
    """Detection 10 px right of the prediction: y = (10, 0, 10, 0). H^T H is diagonal here, so with P = p I and
    R = r I the posterior shift is p H^T y / (p H^T H + r): only world y moves, by -20 a p / (2 a^2 p + r)."""
    p, r = 1.0, 4.0
    X, P = _cv_track(p)
    det = _exact_bounds() + [10.0, 0.0, 10.0, 0.0]
    out = image_update("CV", X, P, np.array([2]), det, CAM, 0.0, _settings(np.sqrt(r)))
    a = F / (DEPTH - L / 2)
    assert out.updated[0]
    np.testing.assert_allclose(out.X[0, :3], [DEPTH, -20 * a * p / (2 * a * a * p + r), 0.0], atol=1e-9)
    np.testing.assert_allclose(out.P[0, 1, 1], p * r / (2 * a * a * p + r), rtol=1e-9)
    # a vertical residual (detection 20 px lower) lifts nothing but z, downwards
    det = _exact_bounds() + [0.0, 20.0, 0.0, 20.0]
    out = image_update("CV", X, P, np.array([2]), det, CAM, 0.0, _settings(np.sqrt(r)))
    np.testing.assert_allclose(out.X[0, :3], [DEPTH, 0.0, -40 * a * p / (2 * a * a * p + r)], atol=1e-9)


def test_velocity_moves_through_the_covariance_while_size_and_yaw_stay():
    det = _exact_bounds() + [10.0, 0.0, 10.0, 0.0]
    X, P = _cv_track(shape_var=0.05)
    P[0, 1, 7] = P[0, 7, 1] = 0.4            # y - vy
    out = image_update("CV", X, P, np.array([2]), det, CAM, 0.0, _settings())
    dy = out.X[0, 1] - X[0, 1]
    assert dy < -0.05
    np.testing.assert_allclose(out.X[0, 7], 0.4 * dy, rtol=1e-6)   # K_vy = (P_vy,y / P_y,y) K_y
    P[0, 1, 9] = P[0, 9, 1] = 0.03           # y - yaw
    P[0, 1, 3] = P[0, 3, 1] = 0.02           # y - w
    out = image_update("CV", X, P, np.array([2]), det, CAM, 0.0, _settings())
    assert out.X[0, 1] < -0.05 and out.X[0, 7] < 0
    np.testing.assert_array_equal(out.X[0, 3:6], X[0, 3:6])
    assert out.X[0, 9] == X[0, 9]
    assert np.all(np.linalg.eigvalsh(out.P[0]) > -1e-12)
    assert out.P[0, 1, 1] < P[0, 1, 1]
    np.testing.assert_allclose(out.P[0, 3:6, 3:6], P[0, 3:6, 3:6], atol=1e-12)   # nothing learnt about size


def test_heading_models_change_speed_not_yaw():
    X = np.array([[DEPTH, 0.0, 0.0, W, L, H, 3.0, 0.0, 0.1]])           # CTRV moving away from the camera
    P = np.eye(9)[None].copy()
    P[0, 0, 6] = P[0, 6, 0] = 0.5
    P[0, 1, 7] = P[0, 7, 1] = 0.5
    det = _exact_bounds()
    det[0, [0, 2]] -= 8.0                                               # 8 px left
    det[0] = [CX + (det[0, 0] - CX) * 0.95, CY + (det[0, 1] - CY) * 0.95,
              CX + (det[0, 2] - CX) * 0.95, CY + (det[0, 3] - CY) * 0.95]  # and smaller: farther away
    out = image_update("CTRV", X, P, np.array([2]), det, CAM, 0.0, _settings())
    assert out.updated[0]
    assert out.X[0, 0] > DEPTH and out.X[0, 6] > 3.0                    # farther, hence faster
    assert out.X[0, 7] == 0.0 and out.X[0, 8] == 0.1


def test_a_wild_detection_is_gated_and_the_state_kept():
    X, P = _cv_track()
    det = _exact_bounds() + [300.0, 0.0, 300.0, 0.0]
    out = image_update("CV", X, P, np.array([2]), det, CAM, 0.0, _settings())
    assert out.gated[0] and not out.updated[0]
    np.testing.assert_array_equal(out.X, X)
    np.testing.assert_array_equal(out.P, P)


def test_bounds_on_the_image_border_are_not_measured():
    X, P = _cv_track(y=14.8)                     # box reaching past the left border (u1 < 0)
    box, valid, _ = predicted_bounds("CV", X, CAM, 0.0)
    assert valid[0].tolist() == [False, True, True, True] and box[0, 0] == 0.0
    det = box + [0.0, 0.0, 10.0, 0.0]
    use = measured_bounds(box, det, CAM, 1.0)
    np.testing.assert_array_equal(use[0], [False, True, True, True])
    # the residual sits on x2 only; the cut x1 bound adds nothing
    out = image_update("CV", X, P, np.array([2]), det, CAM, 0.0, _settings())
    assert out.updated[0] and out.X[0, 1] < 14.8
    out_all_cut = image_update("CV", X, P, np.array([2]), np.array([[0.0, 0.0, 1600.0, 900.0]]), CAM, 0.0,
                               _settings())
    assert out_all_cut.unmeasured[0] and not out_all_cut.updated[0]


@pytest.mark.parametrize("model,y", [("CV", 0.0), ("CV", 14.8), ("CTRV", 5.0), ("BICYCLE", -14.0)])
def test_jacobian_matches_finite_differences_including_the_time_shift(model, y):
    rng = np.random.default_rng(3)
    d = motion.STATE_DIM[model]
    boxes = np.array([[DEPTH, y, 0.3, W, L, H, 0.4]])
    X = motion.init_state(model, boxes, np.array([[2.0, 1.0]]))
    X[:, 6] += rng.uniform(0.5, 1.0)
    dt = 0.04
    box, measurable, J = predicted_bounds(model, X, CAM, dt)
    assert measurable[0].sum() == 4 if abs(y) < 10 else measurable[0].any()
    eps = 1e-6
    cols = [0, 1, 2, 3, 4, 5, 6, motion.YAW_INDEX[model]]
    num = np.stack([(predicted_bounds(model, X + eps * np.eye(d)[c], CAM, dt)[0]
                     - predicted_bounds(model, X - eps * np.eye(d)[c], CAM, dt)[0])[0] / (2 * eps) for c in cols],
                   axis=1)
    m = measurable[0]
    np.testing.assert_allclose(J[0][m][:, cols], num[m], rtol=1e-5, atol=1e-5)


def test_rows_behind_the_camera_are_unmeasured_and_untouched():
    X, P = _cv_track()
    X[0, 0] = -20.0
    out = image_update("CV", X, P, np.array([2]), _exact_bounds(), CAM, 0.0, _settings())
    assert out.unmeasured[0] and not out.updated[0]
    np.testing.assert_array_equal(out.X, X)


def test_size_and_yaw_uncertainty_weaken_the_update():
    det = _exact_bounds() + [10.0, 0.0, 10.0, 0.0]
    known = image_update("CV", *_cv_track(), np.array([2]), det, CAM, 0.0, _settings())
    vague = image_update("CV", *_cv_track(shape_var=1.0), np.array([2]), det, CAM, 0.0, _settings())
    assert vague.updated[0] and 0 < -vague.X[0, 1] < -known.X[0, 1]


def test_a_batch_of_rows_in_different_cameras_equals_each_row_alone():
    """image_update_rows: every row in its own camera and time shift, as if updated one by one."""
    left = np.eye(4)                                      # a second camera looking along world +y
    left[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
    cam_b = CameraView("CAM_B", 0.05, [[900.0, 0, 700.0], [0, 900.0, 400.0], [0, 0, 1]], left, 1400, 800)
    X0, P0 = _cv_track()
    X1 = X0.copy()
    X1[0, :2] = [1.0, DEPTH]                              # in front of cam_b
    X, P = np.vstack([X0, X1]), np.vstack([P0, P0])
    X[:, 6:8] = [0.5, -0.3]
    det = np.vstack([_exact_bounds() + [8.0, 1.0, 8.0, 1.0],
                     predicted_bounds("CV", X1, cam_b, 0.03)[0] + [-6.0, 2.0, -6.0, 2.0]])
    views = RowViews.stack((CAM, cam_b), np.array([0, 1]), np.array([0.0, 0.03]))
    both = image_update_rows("CV", X, P, np.array([2, 2]), det, views, _settings())
    one = image_update("CV", X[:1], P[:1], np.array([2]), det[:1], CAM, 0.0, _settings())
    two = image_update("CV", X[1:], P[1:], np.array([2]), det[1:], cam_b, 0.03, _settings())
    assert both.updated.all()
    np.testing.assert_allclose(both.X, np.vstack([one.X, two.X]), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(both.P, np.vstack([one.P, two.P]), rtol=1e-12, atol=1e-12)
    assert not np.allclose(both.X, X)


def test_gate_table_is_the_chi_square_quantile():
    # written without scipy (scipy.special / scipy.stats cost the node start 0.3 / 1.4 s): it must equal
    # chi2.ppf to rounding, the textbook value (3.841 for one bound at 95 %) and the closed form of 2 dof included
    from scipy.stats import chi2
    from fusion_poly_ros.core.camera_update import _gate_table, chi2_quantile
    assert _gate_table(0.95)[1] == pytest.approx(3.841458820694124, abs=1e-12)
    for p in (0.1, 0.5, 0.95, 0.99, 0.9973, 1 - 1e-12):
        np.testing.assert_allclose(_gate_table(p)[1:], chi2.ppf(p, np.arange(1, 5)), rtol=1e-13, err_msg=str(p))
        assert chi2_quantile(p, 2) == pytest.approx(-2 * np.log1p(-p), rel=1e-14)
    assert _gate_table(0.0).tolist() == [np.inf, 0.0, 0.0, 0.0, 0.0]
    assert _gate_table(1.0).tolist() == [np.inf] * 5
    with pytest.raises(ValueError, match="degrees of freedom"):
        chi2_quantile(0.5, 5)


def _numpy_ekf(X, P, H, y, R, count, gate, free):
    """The gated Joseph-form step written in numpy (S^-1 by np.linalg.solve), the reference of the kernel."""
    S = H @ P @ np.swapaxes(H, 1, 2) + R[:, :, None] * np.eye(4)
    K = np.swapaxes(np.linalg.solve(S, H @ P), 1, 2) * free[:, :, None]
    dist2 = np.einsum("ni,ni->n", y, np.linalg.solve(S, y[..., None])[..., 0])
    ok = (count > 0) & (dist2 <= gate[count])
    IKH = np.eye(X.shape[1]) - K @ H
    P_post = IKH @ P @ np.swapaxes(IKH, 1, 2) + K @ (R[:, :, None] * np.swapaxes(K, 1, 2))
    P_post = 0.5 * (P_post + np.swapaxes(P_post, 1, 2))
    return (np.where(ok[:, None], X + np.einsum("nij,nj->ni", K, y), X), np.where(ok[:, None, None], P_post, P),
            ok)


def test_ekf_kernel_equals_the_numpy_formulas():
    """Random SPD covariances and Jacobians with some bounds unmeasured, some rows gated and some with no bound:
    the kernel's update equals np.linalg.solve and the Joseph products to rounding."""
    rng = np.random.default_rng(7)
    n, d = 200, 10
    X = rng.normal(size=(n, d)) * 5
    A = rng.normal(size=(n, d, d))
    P = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(d)
    use = rng.random((n, 4)) < 0.8
    use[:5] = False                                              # no bound measured: untouched
    H = np.where(use[..., None], rng.normal(size=(n, 4, d)) * 30, 0.0)
    R = np.where(use, rng.uniform(1.0, 100.0, (n, 4)), 1.0)
    spread = np.sqrt(np.einsum("nbi,nij,nbj->nb", H, P, H) + R)                 # innovation std per bound
    y = np.where(use, rng.normal(size=(n, 4)) * spread * rng.uniform(0.2, 4.0, (n, 1)), 0.0)   # some gated
    count = use.sum(axis=1)
    gate = _gate_table(0.99)
    free = np.zeros((n, d), dtype=bool)
    free[:, [0, 1, 2, 6, 7]] = True
    free[::3, 8] = True
    X_post, P_post, ok = kernels.image_ekf_kernel(X, P, H, y, R, count, gate, free)
    X_ref, P_ref, ok_ref = _numpy_ekf(X, P, H, y, R, count, gate, free)
    assert ok.tolist() == ok_ref.tolist() and 50 < ok.sum() < n - 50
    np.testing.assert_allclose(X_post, X_ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(P_post, P_ref, rtol=1e-10, atol=1e-9)
    np.testing.assert_array_equal(X_post[~ok], X[~ok])
    np.testing.assert_array_equal(P_post[~ok], P[~ok])
    np.testing.assert_array_equal(np.where(free, X, X_post), X)   # only the free columns take gain


def test_rows_of_several_motion_models_in_one_batch_equal_each_model_alone():
    """image_update_rows with one model per row (states zero-padded to the largest) equals one call per model."""
    boxes = np.array([[DEPTH, 1.0, 0.0, W, L, H, 0.3], [DEPTH, -2.0, 0.2, W, L, H, -0.2],
                      [DEPTH + 5, 3.0, 0.0, W, L, H, 0.1]])
    vel = np.array([[1.0, 0.5], [2.0, -1.0], [0.5, 0.5]])
    models = np.array(["CV", "CTRV", "BICYCLE"])
    dmax = max(motion.STATE_DIM.values())
    X, P = np.zeros((3, dmax)), np.zeros((3, dmax, dmax))
    for i, m in enumerate(models):
        d = motion.STATE_DIM[m]
        X[i, :d] = motion.init_state(m, boxes[i:i + 1], vel[i:i + 1])[0]
        P[i, :d, :d] = np.diag(np.r_[np.full(6, 0.5), np.full(d - 6, 0.3)])
    det = np.vstack([predicted_bounds(m, X[i:i + 1, :motion.STATE_DIM[m]], CAM, 0.02)[0]
                     for i, m in enumerate(models)]) + [5.0, -3.0, 6.0, -2.0]
    label = np.array([2, 2, 0])
    mixed = image_update_rows(models, X, P, label, det, RowViews.of(CAM, 3, 0.02), _settings())
    assert mixed.updated.all()
    for i, m in enumerate(models):
        d = motion.STATE_DIM[m]
        alone = image_update(m, X[i:i + 1, :d], P[i:i + 1, :d, :d], label[i:i + 1], det[i:i + 1], CAM, 0.02,
                             _settings())
        np.testing.assert_allclose(mixed.X[i, :d], alone.X[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(mixed.P[i, :d, :d], alone.P[0], rtol=1e-12, atol=1e-12)
        assert not mixed.X[i, d:].any() and not mixed.P[i, d:].any() and not mixed.P[i, :, d:].any()
        assert not np.allclose(mixed.X[i, :2], X[i, :2])
