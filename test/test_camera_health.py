"""Camera health: recovering a known rotation error from a synthetic stream, coarse matching at large errors,
exclusion of a camera that matches nothing and its return once its calibration is fixed."""
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion_poly_ros.core.camera_health import (CORRECTING, EXCLUDED, OK, CameraHealth, corrected_view,
                                                 fit_rotation, rotation_angle)
from fusion_poly_ros.core.config import default_config
from fusion_poly_ros.core.projection import project_boxes
from fusion_poly_ros.core.types import CameraView, Detections2D
from scene import load_rig

CAR = 2
SETTINGS = replace(default_config().camera_health, enabled=True)      # the shipped thresholds, switched on


def _front():
    cam = next(c for c in load_rig() if c["name"] == "CAM_FRONT")
    return cam, np.linalg.inv(cam["cam2ego"])          # ego at the world origin: world_to_cam = ego_to_cam


def _stream(error_rotvec, ticks, seed=0, stated_fixed_after=None):
    """Per tick: (stated camera view carrying detections from the true camera, track boxes, labels)."""
    rng = np.random.default_rng(seed)
    cam, true_w2c = _front()
    E = np.eye(4)
    E[:3, :3] = Rotation.from_rotvec(error_rotvec).as_matrix()
    for k in range(ticks):
        n = 15
        x, y = rng.uniform(10, 50, n), rng.uniform(-0.5, 0.5, n) * rng.uniform(10, 50, n)
        boxes = np.column_stack([x, y, np.full(n, 0.8), np.full(n, 1.9), np.full(n, 4.5), np.full(n, 1.6),
                                 rng.uniform(-np.pi, np.pi, n)])
        box2d, valid = project_boxes(boxes, cam["K"], true_w2c, cam["width"], cam["height"])
        det = box2d[valid] + rng.normal(0, 1.5, (int(valid.sum()), 4))
        fp = rng.uniform(0, 1400, (3, 2))
        det = np.vstack([det, np.column_stack([fp, fp + rng.uniform(30, 150, (3, 2))])])   # false positives
        fixed = stated_fixed_after is not None and k >= stated_fixed_after
        stated = true_w2c if fixed else E.T @ true_w2c           # true = E stated
        dets = Detections2D(det, np.full(len(det), 0.9), np.full(len(det), CAR))
        view = CameraView("CAM_FRONT", 0.5 * k, cam["K"], stated, cam["width"], cam["height"], dets)
        yield view, boxes, np.full(n, CAR)


def _run(health, stream):
    states = []
    for view, boxes, labels in stream:
        health.observe((view,), boxes, labels, np.zeros((len(boxes), 2)), view.stamp)
        states.append(health.cameras["CAM_FRONT"].state)
    return states


def _error_deg(health, rotvec):
    R = health.cameras["CAM_FRONT"].correction
    return np.degrees(rotation_angle(R.T @ Rotation.from_rotvec(rotvec).as_matrix()))


def test_fit_rotation_solves_the_wahba_problem_with_outliers():
    rng = np.random.default_rng(1)
    u = rng.normal(size=(50, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    R = Rotation.from_rotvec([0.02, -0.03, 0.01]).as_matrix()
    v = u @ R.T
    v[:5] = rng.normal(size=(5, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    assert rotation_angle(fit_rotation(u, v, 1e-3, np.eye(3)).T @ R) < 1e-6


def test_a_known_small_rotation_error_is_recovered_within_0_2_degrees():
    rotvec = np.radians([0.8, -1.2, 0.6])
    health = CameraHealth(SETTINGS)
    states = _run(health, _stream(rotvec, 12))
    assert states[-1] == CORRECTING
    assert _error_deg(health, rotvec) < 0.2
    rep = health.report()["CAM_FRONT"]
    assert rep["reprojection_px"] < 4.0 and rep["correction_deg"] == pytest.approx(
        np.degrees(np.linalg.norm(rotvec)), abs=0.2)


def test_a_0_1_rad_error_is_excluded_first_then_corrected():
    rotvec = np.array([0.03, 0.09, -0.03])                   # 0.1 rad: about 125 px at the image centre
    health = CameraHealth(SETTINGS)
    states = _run(health, _stream(rotvec, 12, seed=2))
    assert states[0] == EXCLUDED and states[-1] == CORRECTING
    assert _error_deg(health, rotvec) < 0.2
    view = next(_stream(rotvec, 1, seed=3))[0]
    fixed = health.apply((view,))[0]
    np.testing.assert_allclose(fixed.world_to_cam, corrected_view(view, health.cameras["CAM_FRONT"].correction)
                               .world_to_cam)
    assert list(health.changes) == [("CAM_FRONT", OK, EXCLUDED), ("CAM_FRONT", EXCLUDED, CORRECTING)]


def test_a_camera_that_matches_nothing_is_excluded_and_comes_back_when_fixed():
    health = CameraHealth(SETTINGS)
    rotvec = np.array([0.0, 0.5, 0.0])                       # far beyond the search: nothing matches
    states = _run(health, _stream(rotvec, 14, seed=4, stated_fixed_after=6))
    assert states[2:6] == [EXCLUDED] * 4
    view = next(_stream(rotvec, 1, seed=5))[0]
    assert states[-1] == OK and health.cameras["CAM_FRONT"].correction_deg == 0.0
    excluded = CameraHealth(SETTINGS)
    _run(excluded, _stream(rotvec, 4, seed=6))
    assert excluded.apply((view,)) == ()                     # left out of the tick while excluded


def test_a_correct_camera_stays_ok_and_untouched():
    health = CameraHealth(SETTINGS)
    states = _run(health, _stream(np.zeros(3), 10, seed=7))
    assert set(states) == {OK}
    view = next(_stream(np.zeros(3), 1))[0]
    assert health.apply((view,))[0] is view
