"""GAAM: displaced boxes move toward the box whose projection is the 2D target; batching; rejections."""
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

from fusion_poly_ros.core.config import default_config
from fusion_poly_ros.core import gaam
from fusion_poly_ros.core.gaam import refine
from fusion_poly_ros.core.projection import project_boxes
from fusion_poly_ros.core.types import CLASS_INDEX, Detections3D
from scene import cameras_at

CAR = CLASS_INDEX["car"]
SHIPPED = default_config().gaam    # config/nuscenes.yaml: the only source of GAAM settings
# With the shipped prior (2 m against a unit-weight 1 - IoU residual) a 0.4 m error of a box at 15 m shrinks by
# 35-85 % across the image plane. The convergence tests use a prior of 5 m, where the 2D box dominates.
WEAK_PRIOR = 5.0
# max_nfev buys max_nfev // (d + 1) LM iterations: the shipped 40 are 10 for the centre-only state but 5 for
# the full state. The convergence test gives both states 10.
TEN_ITERATIONS = {"xyz": 10 * 4, "full": 10 * 8}


def _settings(**changes):
    """The shipped GAAM settings with some fields changed."""
    return replace(SHIPPED, **changes)


def _truth(n, rng, bearing=(-25, 25), dist=(8, 35)):
    a = np.radians(rng.uniform(*bearing, n))
    d = rng.uniform(*dist, n)
    return np.c_[d * np.cos(a), d * np.sin(a), rng.uniform(0.5, 1.0, n), rng.uniform(1.7, 2.1, n),
                 rng.uniform(4.0, 5.0, n), rng.uniform(1.5, 1.9, n), rng.uniform(-3, 3, n)]


def _targets(truth):
    """Cameras, and per box the camera index and 2D box of its exact projection (largest-area camera)."""
    cams = cameras_at(0.0, truth, np.full(len(truth), CAR))
    cam_index, box2d = np.full(len(truth), -1), np.zeros((len(truth), 4))
    best = np.zeros(len(truth))
    for c, cam in enumerate(cams):
        b, valid = project_boxes(truth, cam.K, cam.world_to_cam, cam.width, cam.height)
        area = np.where(valid, (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]), 0.0)
        take = area > best
        best[take], cam_index[take], box2d[take] = area[take], c, b[take]
    assert (cam_index >= 0).all()
    return cams, cam_index, box2d


def _camera_centre(cams, c):
    return np.linalg.inv(cams[c].world_to_cam)[:3, 3]


def _split(err, truth, cams, cam_index):
    """Error components perpendicular to (image-observable) and along the viewing ray."""
    centres = np.stack([_camera_centre(cams, c) for c in cam_index])
    ray = truth[:, :3] - centres
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    along = (err * ray).sum(1)
    return np.linalg.norm(err - along[:, None] * ray, axis=1), np.abs(along)


def _dets(boxes):
    return Detections3D(boxes, None, np.full(len(boxes), 0.8), np.full(len(boxes), CAR))


@pytest.mark.parametrize("solver", ["lm", "trf"])
@pytest.mark.parametrize("state", ["xyz", "full"])
def test_displaced_box_moves_toward_the_truth(solver, state):
    truth = np.array([[15.0, 1.0, 0.8, 1.95, 4.6, 1.7, 0.4]])
    cams, cam_index, box2d = _targets(truth)
    for offset in ([0.0, 0.4, 0.2], [0.3, -0.35, -0.15], [0.0, 0.0, 0.3]):
        start = truth.copy()
        start[0, :3] += offset
        stats = Counter()
        out = refine(_dets(start), box2d, cam_index, cams,
                     _settings(solver=solver, state=state, prior_sigma_position=WEAK_PRIOR,
                               max_nfev=TEN_ITERATIONS[state]), stats)
        perp0, along0 = _split(start[:, :3] - truth[:, :3], truth, cams, cam_index)
        perp1, along1 = _split(out.boxes[:, :3] - truth[:, :3], truth, cams, cam_index)
        assert perp1[0] < 0.6 * perp0[0], offset
        assert along1[0] < along0[0] + 0.1
        assert stats == Counter({"gaam_refined": 1, "gaam_rejected": 0})
        np.testing.assert_array_equal(out.score, [0.8])
        if state == "xyz":
            np.testing.assert_array_equal(out.boxes[:, 3:], start[:, 3:])
        else:
            assert np.abs(out.boxes[0, 3:6] / start[0, 3:6] - 1).max() < 0.1
            assert abs(out.boxes[0, 6] - start[0, 6]) < 0.1


@pytest.mark.parametrize("solver", ["lm", "trf"])
def test_many_boxes_shrink_on_average_even_with_the_shipped_prior(solver):
    rng = np.random.default_rng(3)
    truth = _truth(30, rng)
    cams, cam_index, box2d = _targets(truth)
    start = truth.copy()
    start[:, :3] += rng.normal(0, 0.3, (30, 3))
    perp0, _ = _split(start[:, :3] - truth[:, :3], truth, cams, cam_index)
    weak = refine(_dets(start), box2d, cam_index, cams, _settings(solver=solver, prior_sigma_position=WEAK_PRIOR),
                  Counter())
    shipped = refine(_dets(start), box2d, cam_index, cams, _settings(solver=solver), Counter())
    perp_weak, _ = _split(weak.boxes[:, :3] - truth[:, :3], truth, cams, cam_index)
    perp_shipped, _ = _split(shipped.boxes[:, :3] - truth[:, :3], truth, cams, cam_index)
    assert perp_weak.mean() < 0.6 * perp0.mean()
    assert perp_weak.mean() < perp_shipped.mean() < perp0.mean()


def test_batch_in_several_cameras_equals_each_box_alone():
    rng = np.random.default_rng(5)
    truth = np.vstack([_truth(8, rng, (-20, 20)), _truth(6, rng, (160, 200)), _truth(6, rng, (40, 70)),
                       _truth(6, rng, (-70, -40))])
    cams, cam_index, box2d = _targets(truth)
    assert len(np.unique(cam_index)) >= 4
    start = truth.copy()
    start[:, :3] += rng.normal(0, 0.3, (len(truth), 3))
    perp0, _ = _split(start[:, :3] - truth[:, :3], truth, cams, cam_index)
    for solver in ("lm", "trf"):
        settings = _settings(solver=solver, prior_sigma_position=WEAK_PRIOR)
        stats = Counter()
        batch = refine(_dets(start), box2d, cam_index, cams, settings, stats)
        alone = np.vstack([refine(_dets(start[i:i + 1]), box2d[i:i + 1], cam_index[i:i + 1], cams, settings,
                                  Counter()).boxes for i in range(len(truth))])
        assert stats["gaam_refined"] == len(truth)
        perp_batch, _ = _split(batch.boxes[:, :3] - truth[:, :3], truth, cams, cam_index)
        perp_alone, _ = _split(alone[:, :3] - truth[:, :3], truth, cams, cam_index)
        assert perp_batch.mean() < 0.5 * perp0.mean()
        if solver == "lm":          # independent per-box damping: the same solution
            np.testing.assert_allclose(batch.boxes, alone, atol=1e-4)
        else:                       # one trust region and one stopping test for the whole batch
            assert perp_batch.mean() < perp_alone.mean() + 0.03


def test_compiled_lm_equals_the_numpy_loop_also_at_the_border_and_behind_the_camera():
    """kernels.gaam_lm_kernel (the analytic problems' solver) against `_lm_iterations`, the same loop in numpy:
    boxes inside the image, clipped by its border, moved behind the camera and disjoint from their targets."""
    rng = np.random.default_rng(11)
    truth = np.vstack([_truth(20, rng), _truth(10, rng, (25, 33), (6, 12))])    # the last ones cross the border
    cams, cam_index, box2d = _targets(truth)
    start = truth.copy()
    start[:, :3] += rng.normal(0, 0.4, (len(truth), 3))
    box2d[5] += 400.0                                                  # disjoint from its projection
    start[6, :3] = _camera_centre(cams, cam_index[6]) - [0.5, 0.0, 0.0]     # straddling the camera: invalid
    for sigma in (WEAK_PRIOR, SHIPPED.prior_sigma_position):
        settings = _settings(prior_sigma_position=sigma)
        prob = gaam._Problem(start, box2d, cam_index, cams, settings, False)
        assert prob.analytic
        x, (iou0, iou1) = gaam._solve_lm(prob, len(start), 3, settings.max_nfev)
        with np.errstate(divide="ignore", invalid="ignore"):
            ref_x, ref_r0, ref_r = gaam._lm_iterations(prob, len(start), 3, settings.max_nfev // 4)
        np.testing.assert_allclose(x.reshape(-1, 3), ref_x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(iou0, 1.0 - ref_r0, rtol=0, atol=1e-12)
        np.testing.assert_allclose(iou1, 1.0 - ref_r, rtol=0, atol=1e-9)
        assert np.abs(ref_x).max(1)[:5].min() > 1e-3                  # the boxes did move
        assert iou0[6] == -1.0 and np.all(x.reshape(-1, 3)[6] == 0.0)  # the invalid box stays
        crossing = (prob.iou2d(start)[20:] > 0) & ((box2d[20:, 0] <= 0) | (box2d[20:, 2] >= 1600))
        assert crossing.sum() >= 3


def test_diverging_solution_is_rejected_and_counted():
    # target: the projection of a box 2.5 m to the side (IoU 0.09); with no prior both solvers chase it
    # beyond max_shift (2 m) -> the original box is kept
    truth = np.array([[15.0, 1.0, 0.8, 1.95, 4.6, 1.7, 0.4]])
    side = truth.copy()
    side[0, 1] += 2.5
    cams, cam_index, box2d = _targets(side)
    for solver in ("lm", "trf"):
        stats = Counter()
        out = refine(_dets(truth), box2d, cam_index, cams, _settings(solver=solver, prior_sigma_position=1e3),
                     stats)
        np.testing.assert_array_equal(out.boxes, truth)
        assert stats == Counter({"gaam_refined": 0, "gaam_rejected": 1}), solver
        moved = refine(_dets(truth), box2d, cam_index, cams,
                       _settings(solver=solver, prior_sigma_position=1e3, max_shift=100.0), Counter())
        assert np.linalg.norm(moved.boxes[0, :3] - truth[0, :3]) > 2.0


def test_invalid_or_disjoint_projection_keeps_the_box_and_is_counted():
    truth = np.array([[15.0, 1.0, 0.8, 1.95, 4.6, 1.7, 0.4], [15.0, 1.0, 0.8, 1.95, 4.6, 1.7, 0.4]])
    cams, cam_index, box2d = _targets(truth)
    back = next(i for i, c in enumerate(cams) if c.name == "CAM_BACK")
    far = box2d.copy()
    far[1] = [1400, 50, 1500, 120]                                # nowhere near the projection
    for solver in ("lm", "trf"):
        stats = Counter()
        out = refine(_dets(truth), far, np.array([back, cam_index[1]]), cams, _settings(solver=solver), stats)
        np.testing.assert_array_equal(out.boxes, truth)
        assert stats == Counter({"gaam_refined": 0, "gaam_rejected": 2}), solver


def test_integer_pixels_leave_boxes_unchanged():
    rng = np.random.default_rng(9)
    truth = _truth(30, rng)
    cams, cam_index, box2d = _targets(truth)
    start = truth.copy()
    start[:, :3] += rng.normal(0, 0.3, (30, 3))
    for solver in ("lm", "trf"):
        settings = _settings(solver=solver, prior_sigma_position=WEAK_PRIOR)
        out = refine(_dets(start), np.floor(box2d), cam_index, cams, settings, Counter(), integer_pixels=True)
        shift = np.linalg.norm(out.boxes[:, :3] - start[:, :3], axis=1)
        assert np.mean(shift < 1e-3) >= 0.9 and shift.max() < 0.2
        float_out = refine(_dets(start), box2d, cam_index, cams, settings, Counter(), integer_pixels=False)
        assert np.linalg.norm(float_out.boxes[:, :3] - start[:, :3], axis=1).mean() > 0.05


def test_empty_input():
    stats = Counter()
    out = refine(Detections3D.empty(), np.zeros((0, 4)), np.zeros(0, int), (), _settings(), stats)
    assert len(out) == 0 and not stats
