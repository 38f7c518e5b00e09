"""Camera health: recovering a known rotation error from a synthetic stream, coarse matching at large errors,
no correction from the noise of a well-calibrated camera that sees few tracks, exclusion of a camera that
matches nothing and its return once its calibration is fixed."""
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion_poly_ros.core import camera_health
from fusion_poly_ros.core.camera_health import (CORRECTING, EXCLUDED, OK, CameraHealth, PaddedDets, coarse_offsets,
                                                 corrected_view, fit_rotation, fit_rotations, offset_votes,
                                                 rotation_angle)
from fusion_poly_ros.core.config import default_config
from fusion_poly_ros.core.projection import project_boxes
from fusion_poly_ros.core.types import CameraView, Detections2D
from scene import load_rig

CAR = 2
SETTINGS = replace(default_config().camera_health, enabled=True)      # the shipped thresholds, switched on


def _front():
    cam = next(c for c in load_rig() if c["name"] == "CAM_FRONT")
    return cam, np.linalg.inv(cam["cam2ego"])          # ego at the world origin: world_to_cam = ego_to_cam


def _stream(error_rotvec, ticks, seed=0, stated_fixed_after=None, n=15, near=10.0, far=50.0, rel_noise=0.0,
            cars=None):
    """Per tick: (stated camera view carrying detections from the true camera, track boxes, labels, track ids).
    Box noise: 1.5 px plus `rel_noise` per px of box size (as a detector's); `cars`: that many cars kept for
    the whole stream (the same track ids), else `n` new cars at every tick."""
    rng = np.random.default_rng(seed)
    cam, true_w2c = _front()
    E = np.eye(4)
    E[:3, :3] = Rotation.from_rotvec(error_rotvec).as_matrix()
    kept = _cars(rng, cars, near, far, traffic=True) if cars else None
    for k in range(ticks):
        boxes = kept if cars else _cars(rng, n, near, far)
        ids = np.arange(len(boxes)) if cars else 1000 * k + np.arange(len(boxes))
        box2d, valid = project_boxes(boxes, cam["K"], true_w2c, cam["width"], cam["height"])
        size = np.abs(box2d[valid][:, 2:] - box2d[valid][:, :2])
        sigma = np.tile(1.5 + rel_noise * size, 2)
        det = box2d[valid] + rng.normal(0, 1, (int(valid.sum()), 4)) * sigma
        fp = rng.uniform(0, 1400, (3, 2))
        det = np.vstack([det, np.column_stack([fp, fp + rng.uniform(30, 150, (3, 2))])])   # false positives
        fixed = stated_fixed_after is not None and k >= stated_fixed_after
        stated = true_w2c if fixed else E.T @ true_w2c           # true = E stated
        dets = Detections2D(det, np.full(len(det), 0.9), np.full(len(det), CAR))
        view = CameraView("CAM_FRONT", 0.5 * k, cam["K"], stated, cam["width"], cam["height"], dets)
        yield view, boxes, np.full(len(boxes), CAR), ids


def _cars(rng, n, near, far, traffic=False):
    """n cars ahead at near..far m: anywhere in view, or with `traffic` in three lanes, heading along them."""
    x = rng.uniform(near, far, n)
    y = rng.choice([-3.5, 0.0, 3.5], n) + rng.normal(0, 0.3, n) if traffic else rng.uniform(-0.5, 0.5, n) * x
    yaw = rng.normal(0, 0.1, n) if traffic else rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([x, y, np.full(n, 0.8), np.full(n, 1.9), np.full(n, 4.5), np.full(n, 1.6), yaw])


def _run(health, stream):
    states = []
    for view, boxes, labels, ids in stream:
        health.observe((view,), boxes, labels, np.zeros((len(boxes), 2)), view.stamp, ids)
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


def _irls_reference(u, v, scale, R, iterations=6):
    """The IRLS of fit_rotations in numpy, C sets of one size: u, v (C, n, 3), scale (C, n), R (C, 3, 3)."""
    scale2, vt = scale ** 2, np.swapaxes(v, 1, 2)
    for _ in range(iterations):
        r = np.linalg.norm(u @ np.swapaxes(R, 1, 2) - v, axis=2) / scale
        U, _, Vt = np.linalg.svd((vt * (1.0 / (scale2 * (1.0 + r ** 2)))[:, None, :]) @ u)
        U[:, :, 2] *= (np.linalg.det(U) * np.linalg.det(Vt))[:, None]
        R = U @ Vt
    return R


def test_a_batched_fit_recovers_each_rotation_and_equals_the_fit_of_each_set_alone():
    """Sets of different sizes in one call: each recovers its rotation, equals its fit alone bit for bit and
    numpy's IRLS to rounding, outliers and a start away from the identity included."""
    rng = np.random.default_rng(12)
    sizes = [40, 7, 40, 120]
    rotvecs = rng.normal(0.0, 0.03, (4, 3))
    u = [rng.normal(size=(n, 3)) for n in sizes]
    u = [x / np.linalg.norm(x, axis=1, keepdims=True) for x in u]
    v = [x @ Rotation.from_rotvec(r).as_matrix().T for x, r in zip(u, rotvecs)]
    v[3][:10] = rng.normal(size=(10, 3))
    v[3] /= np.linalg.norm(v[3], axis=1, keepdims=True)
    scale = [rng.uniform(1e-3, 5e-3, n) for n in sizes]
    start = Rotation.from_rotvec(rng.normal(0.0, 0.01, (4, 3))).as_matrix()
    R = fit_rotations(u, v, scale, start)
    for c in range(4):
        assert rotation_angle(R[c].T @ Rotation.from_rotvec(rotvecs[c]).as_matrix()) < 1e-6
        assert np.array_equal(R[c], fit_rotation(u[c], v[c], scale[c], start[c]))
        want = _irls_reference(u[c][None], v[c][None], scale[c][None], start[c][None])[0]
        np.testing.assert_allclose(R[c], want, rtol=0, atol=1e-12)
    assert np.isnan(fit_rotation(u[0], v[0] * np.nan, 1e-3, np.eye(3))).all()


def test_cameras_observed_together_decide_as_each_camera_alone():
    """Four cameras in one observation (two with as many pairs as each other, so fitted in one batch) reach
    the same states and corrections, bit for bit, as each camera observed by a health of its own."""
    errors = {"A": [0.0, 0.05, 0.0], "B": [0.0, 0.05, 0.0], "C": [0.02, 0.0, -0.01], "D": [0.0, 0.0, 0.0]}
    seeds = {"A": 2, "B": 2, "C": 3, "D": 4}
    streams = {k: list(_stream(np.array(e), 6, seed=seeds[k])) for k, e in errors.items()}
    together, alone = CameraHealth(SETTINGS), {k: CameraHealth(SETTINGS) for k in errors}
    for t in range(6):
        views = tuple(replace(streams[k][t][0], name=k) for k in errors)
        view, boxes, labels, ids = streams["A"][t]
        boxes, labels, ids = (np.vstack([streams[k][t][1] for k in errors]), np.concatenate(
            [streams[k][t][2] for k in errors]), np.concatenate([streams[k][t][3] + 10**6 * i for i, k in
                                                                enumerate(errors)]))
        together.observe(views, boxes, labels, np.zeros((len(boxes), 2)), view.stamp, ids)
        for v in views:
            alone[v.name].observe((v,), boxes, labels, np.zeros((len(boxes), 2)), view.stamp, ids)
    assert {k: together.cameras[k].state for k in errors} == {"A": CORRECTING, "B": CORRECTING, "C": CORRECTING,
                                                              "D": OK}
    for k in errors:
        assert together.cameras[k].state == alone[k].cameras[k].state
        assert np.array_equal(together.cameras[k].correction, alone[k].cameras[k].correction)
        assert np.array_equal(together.cameras[k].candidate, alone[k].cameras[k].candidate)


def test_a_fit_too_small_to_apply_is_kept_as_candidate_without_the_held_out_checks(monkeypatch):
    calls = []
    held_out = camera_health._held_out_gain
    monkeypatch.setattr(camera_health, "_held_out_gain", lambda *a: calls.append(1) or held_out(*a))
    health = CameraHealth(SETTINGS)
    assert set(_run(health, _stream(np.zeros(3), 6, seed=7))) == {OK} and not calls
    st = health.cameras["CAM_FRONT"]
    assert 0.0 < np.degrees(rotation_angle(st.candidate)) < SETTINGS.min_correction_deg and st.correction_deg == 0.0
    _run(CameraHealth(SETTINGS), _stream(np.array([0.0, 0.05, 0.0]), 2, seed=2))
    assert calls                                             # a first correction is checked on held-out tracks


def test_offset_votes_pair_valid_projections_with_detections_of_their_class_and_height_within_the_search():
    proj = np.array([[[100.0, 100.0, 200.0, 200.0], [500.0, 500.0, 520.0, 540.0]]])       # one camera, 2 tracks
    det = np.array([[130.0, 90.0, 230.0, 190.0],       # same class, same height: the vote (30, -10)
                    [100.0, 100.0, 200.0, 300.0],      # twice the height
                    [600.0, 100.0, 700.0, 200.0],      # 500 px away (search 450)
                    [110.0, 100.0, 210.0, 200.0],      # another class
                    [0.0, 100.0, 100.0, 200.0]])       # touches the image border
    labels = np.array([CAR, CAR, CAR, 1, CAR])
    cam, _ = _front()
    view = CameraView("CAM_FRONT", 0.0, cam["K"], np.eye(4), cam["width"], cam["height"],
                      Detections2D(det, np.ones(5), labels))
    dets = PaddedDets.of([view, replace(view, dets=Detections2D.empty())], np.array([[1600.0, 900.0]] * 2))
    votes, voter = offset_votes(np.repeat(proj, 2, axis=0), np.array([[True, False], [True, True]]),
                                np.array([CAR, CAR]), dets, SETTINGS)
    np.testing.assert_array_equal(votes, [[30.0, -10.0]])
    np.testing.assert_array_equal(voter, [0])


def test_offset_votes_keep_every_vote_when_there_are_more_than_its_first_buffer_holds():
    proj = np.array([[[400.0, 400.0, 500.0, 500.0]]])                  # one camera, one track
    shift = np.arange(40.0)                                           # 40 votes against a first buffer of 16
    det = np.stack([400.0 + shift, 400.0 - shift, 500.0 + shift, 500.0 - shift], axis=1)
    cam, _ = _front()
    view = CameraView("CAM_FRONT", 0.0, cam["K"], np.eye(4), cam["width"], cam["height"],
                      Detections2D(det, np.ones(40), np.full(40, CAR)))
    dets = PaddedDets.of([view], np.array([[1600.0, 900.0]]))
    votes, voter = offset_votes(proj, np.array([[True]]), np.array([CAR]), dets, SETTINGS)
    np.testing.assert_array_equal(votes, np.stack([shift, -shift], axis=1))
    np.testing.assert_array_equal(voter, np.zeros(40))


def test_coarse_offsets_are_the_mean_vote_of_each_cameras_best_block_of_bins():
    cluster = np.array([[40.1, -20.3], [41.0, -19.0], [39.5, -21.0]])
    far = np.array([[200.0, 200.0], [-300.0, 10.0]])
    votes = [[cluster[:2], np.vstack([far, cluster[2:]])],   # the block's votes in two observations
             [cluster[:2]],                                  # fewer than 3 votes
             [np.vstack([cluster[:1], far])],                # 3 votes, no 3 of them in one block
             []]
    out = coarse_offsets(votes, SETTINGS)
    np.testing.assert_allclose(out[0], cluster.mean(axis=0), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(out[1:], np.zeros((3, 2)))


def test_a_known_1_5_degree_error_is_recovered_within_0_2_degrees():
    rotvec = np.radians([0.8, -1.2, 0.6])
    health = CameraHealth(SETTINGS)
    states = _run(health, _stream(rotvec, 12))
    assert states[-1] == CORRECTING
    assert _error_deg(health, rotvec) < 0.2
    rep = health.report()["CAM_FRONT"]
    assert rep["reprojection_px"] < 4.0 and rep["correction_deg"] == pytest.approx(
        np.degrees(np.linalg.norm(rotvec)), abs=0.2)


def test_a_0_1_rad_error_is_corrected_from_the_first_tick():
    rotvec = np.array([0.03, 0.09, -0.03])                   # 0.1 rad: about 125 px at the image centre
    health = CameraHealth(SETTINGS)
    states = _run(health, _stream(rotvec, 12, seed=2))
    assert states == [CORRECTING] * 12                       # 12 pairs of 12 cars at the first tick
    assert _error_deg(health, rotvec) < 0.2
    view = next(_stream(rotvec, 1, seed=3))[0]
    fixed = health.apply((view,))[0]
    np.testing.assert_allclose(fixed.world_to_cam, corrected_view(view, health.cameras["CAM_FRONT"].correction)
                               .world_to_cam)
    assert list(health.changes) == [("CAM_FRONT", OK, CORRECTING)]


def test_a_known_3_degree_error_is_recovered_within_0_2_degrees_from_noisy_near_and_far_cars():
    rotvec = np.radians([1.5, -2.0, 1.5])                    # 2.9 degrees: about 65 px
    health = CameraHealth(SETTINGS)
    states = _run(health, _stream(rotvec, 20, seed=8, n=8, near=4.0, far=60.0, rel_noise=0.05))
    assert states == [EXCLUDED] + [CORRECTING] * 19          # 7 pairs at the first tick: judged, not fitted
    assert _error_deg(health, rotvec) < 0.2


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


def test_a_correct_camera_that_sees_few_tracks_stays_ok_and_uncorrected():
    """Five cars for 30 ticks, 8 to 25 m ahead, box noise growing with the box (a detector's): a rotation
    fitted to their noise (half a degree here) barely beats the true extrinsic, so it is not applied."""
    health = CameraHealth(SETTINGS)
    states = _run(health, _stream(np.zeros(3), 30, seed=9, near=8.0, far=25.0, rel_noise=0.06, cars=5))
    rep = health.report()["CAM_FRONT"]
    assert rep["pairs"] >= 100 and rep["reprojection_px"] > 5.0
    assert set(states) == {OK} and rep["correction_deg"] == 0.0


def test_a_rotation_error_seen_by_few_tracks_is_not_fitted_but_excluded():
    """Three cars for 20 ticks, 3 degrees off: too few tracks to trust a fit, enough to judge the extrinsic
    (without fit_excluded)."""
    health = CameraHealth(replace(SETTINGS, fit_excluded=False))
    states = _run(health, _stream(np.radians([0.0, 3.0, 0.0]), 20, seed=10, near=20.0, far=40.0, cars=3))
    assert states[-1] == EXCLUDED and health.cameras["CAM_FRONT"].correction_deg == 0.0


def test_with_fit_excluded_a_judged_error_seen_by_few_tracks_is_corrected():
    """The same three cars with fit_excluded (shipped): the excluded camera is fitted on its pairs and corrected
    within 0.3 degrees (else lost to fusion); a correct camera seeing them is never excluded, so it stays ok and
    uncorrected."""
    assert SETTINGS.fit_excluded
    error = np.radians([0.0, 3.0, 0.0])
    health = CameraHealth(SETTINGS)
    states = _run(health, _stream(error, 20, seed=10, near=20.0, far=40.0, cars=3))
    assert EXCLUDED in states and states[-1] == CORRECTING
    assert _error_deg(health, error) < 0.3
    health = CameraHealth(SETTINGS)
    states = _run(health, _stream(np.zeros(3), 20, seed=10, near=20.0, far=40.0, cars=3))
    assert set(states) == {OK} and health.cameras["CAM_FRONT"].correction_deg == 0.0


def _observed_per_tick(rate_hz, ticks):
    """Six cameras seeing five cars; per sync tick at `rate_hz`, the cameras observed at that tick."""
    cam, w2c = _front()
    boxes = _cars(np.random.default_rng(11), 5, 10.0, 40.0)
    health, names, out = CameraHealth(SETTINGS), [f"CAM_{k}" for k in range(6)], []
    for k in range(ticks):
        t = k / rate_hz
        views = tuple(CameraView(n, t, cam["K"], w2c, cam["width"], cam["height"], Detections2D.empty())
                      for n in names)
        health.observe(views, boxes, np.full(5, CAR), np.zeros((5, 2)), t, np.arange(5))
        out.append([n for n in names if health.cameras.get(n) and health.cameras[n].observed == t])
    return out


def test_every_camera_is_observed_at_every_2_hz_keyframe():
    assert all(len(seen) == 6 for seen in _observed_per_tick(2.0, 6))


def test_a_20_hz_lidar_spreads_the_cameras_one_per_tick_each_every_interval():
    per_tick = _observed_per_tick(20.0, 60)
    assert len(per_tick[0]) == 6 and max(len(s) for s in per_tick[1:]) == 1
    stamps = {n: [k / 20.0 for k, seen in enumerate(per_tick) if n in seen] for n in per_tick[0]}
    for n, t in stamps.items():
        gaps = np.diff(t)
        assert gaps.min() >= SETTINGS.interval - 1e-9 and gaps[1:].max() <= SETTINGS.interval + 1e-9, (n, gaps)


def test_edge_points_take_per_axis_the_centre_or_the_bound_the_border_cuts_in_neither_box():
    size = np.array([1600.0, 900.0])
    a = np.array([[0.0, 100.0, 300.0, 400.0],           # cut on the left (in a): x2, centre in y
                  [500.0, 600.0, 700.0, 895.0],         # b cut at the bottom: y1, centre in x
                  [1.0, 100.0, 1599.0, 500.0],          # cut on both x sides
                  [1500.0, 0.0, 1600.0, 200.0]])        # cut on the right and the top: x1, y2
    b = np.array([[10.0, 110.0, 310.0, 390.0],
                  [505.0, 610.0, 705.0, 900.0],
                  [0.0, 100.0, 1600.0, 500.0],
                  [1490.0, 5.0, 1598.0, 210.0]])
    pa, pb, ok = camera_health.edge_points(a, b, size)
    np.testing.assert_array_equal(ok, [True, True, False, True])
    np.testing.assert_array_equal(pa[ok], [[300.0, 250.0], [600.0, 600.0], [1500.0, 200.0]])
    np.testing.assert_array_equal(pb[ok], [[310.0, 250.0], [605.0, 610.0], [1490.0, 210.0]])


def _border_stream(error_rotvec, ticks, seed=0):
    """Per tick: CAM_FRONT's stated view (detections from the true camera, 1.5 px + 5 % box noise) of six cars
    that straddle the left and right image borders at 8 to 30 m, each moving 1 m along its lane per tick:
    every box is cut by the border."""
    rng = np.random.default_rng(seed)
    cam, true_w2c = _front()
    E = np.eye(4)
    E[:3, :3] = Rotation.from_rotvec(error_rotvec).as_matrix()
    x0 = np.array([8.0, 12.0, 18.0, 10.0, 15.0, 24.0])
    side = np.array([1.0, 1.0, 1.0, -1.0, -1.0, -1.0])
    for k in range(ticks):
        x = x0 + (k % 5)
        boxes = np.column_stack([x, side * 0.63 * x0, np.full(6, 0.8), np.full(6, 1.9), np.full(6, 4.5),
                                 np.full(6, 1.6), np.zeros(6)])
        box2d, valid = project_boxes(boxes, cam["K"], true_w2c, cam["width"], cam["height"])
        size = np.abs(box2d[valid][:, 2:] - box2d[valid][:, :2])
        det = box2d[valid] + rng.normal(0, 1, (int(valid.sum()), 4)) * np.tile(1.5 + 0.05 * size, 2)
        limit = np.array([0.0, 0.0, cam["width"], cam["height"]])
        det = np.where(np.abs(box2d[valid] - limit) < 1e-6, limit, det)          # cut bounds stay on the border
        dets = Detections2D(det, np.full(len(det), 0.9), np.full(len(det), CAR))
        view = CameraView("CAM_FRONT", 0.5 * k, cam["K"], E.T @ true_w2c, cam["width"], cam["height"], dets)
        yield view, boxes, np.full(6, CAR), np.arange(6)


def test_with_border_pairs_a_camera_that_sees_only_boxes_cut_by_the_border_is_corrected():
    """Six cars cut by the image border, 3 degrees of yaw off: without border pairs the camera pairs none of
    them (it stays `ok` with the wrong extrinsic); with them it pairs them through their uncut edges and is
    corrected within 0.2 degrees. A correct camera seeing the same cars stays ok and uncorrected."""
    error = np.radians([0.0, 3.0, 0.0])
    health = CameraHealth(replace(SETTINGS, border_pairs=False))
    assert set(_run(health, _border_stream(error, 12))) == {OK}
    assert health.report()["CAM_FRONT"]["pairs"] == 0
    assert SETTINGS.border_pairs                                            # shipped
    health = CameraHealth(SETTINGS)
    states = _run(health, _border_stream(error, 12))
    assert states[-1] == CORRECTING and health.report()["CAM_FRONT"]["pairs"] > 30
    assert _error_deg(health, error) < 0.2
    health = CameraHealth(SETTINGS)
    assert set(_run(health, _border_stream(np.zeros(3), 12))) == {OK}
    assert health.report()["CAM_FRONT"]["pairs"] > 30 and health.cameras["CAM_FRONT"].correction_deg == 0.0


def test_a_camera_is_verified_once_its_pairs_back_its_extrinsic():
    """Not before its first pair, nor while excluded, nor while its pairs are off by more than exclude_sigma;
    verified when correcting or ok with fitting pairs; every camera with camera health off."""
    health = CameraHealth(SETTINGS)
    assert not health.verified("CAM_FRONT")
    _run(health, _stream(np.zeros(3), 1, seed=10, near=20.0, far=40.0, cars=3))
    assert health.cameras["CAM_FRONT"].state == OK and health.verified("CAM_FRONT")
    health, verified = CameraHealth(SETTINGS), []
    for tick in _stream(np.radians([0.0, 3.0, 0.0]), 3, seed=10, near=20.0, far=40.0, cars=3):
        verified.append((_run(health, [tick])[0], health.verified("CAM_FRONT")))
    assert verified == [(OK, False), (EXCLUDED, False), (CORRECTING, True)]
    assert CameraHealth(replace(SETTINGS, enabled=False)).verified("CAM_FRONT")


def _matched_rays_reference(b, det, cam, K, T):
    """The numpy expressions the compiled pair rays replace: the centre of each box's unclipped projection with
    the stated extrinsic, the detection's centre, both as unit rays; the all-corners-in-front check."""
    from fusion_poly_ros.core.geometry import corners
    R, t = T[cam, :3, :3], T[cam, :3, 3]
    pc = corners(b) @ np.swapaxes(R, 1, 2) + t[:, None, :]
    pix = pc @ np.swapaxes(K[cam], 1, 2)
    uv = pix[..., :2] / np.maximum(pix[..., 2:], 1e-6)
    centre = (uv.min(axis=1) + uv.max(axis=1)) / 2
    det_centre = np.stack([det[:, 0] + det[:, 2], det[:, 1] + det[:, 3]], axis=1) / 2
    Kinv = np.linalg.inv(K)[cam]

    def rays(p):
        r = np.einsum("nij,nj->ni", Kinv, np.column_stack([p, np.ones(len(p))]))
        return r / np.linalg.norm(r, axis=1, keepdims=True)

    return rays(centre), rays(det_centre), (pc[..., 2] > 0.1).all(axis=1)


def test_matched_rays_kernel_equals_the_numpy_expressions_on_the_rig():
    """Boxes around the rig's cameras (some partly behind a camera): the compiled rays equal numpy's to 1e-12,
    the in-front flags exactly; noise is (px + rel sqrt(area)) / fx, by hand for a 40 x 10 px box."""
    from fusion_poly_ros.core.kernels import matched_rays_kernel
    rig = load_rig()
    K = np.array([c["K"] for c in rig], dtype=float)
    T = np.array([np.linalg.inv(c["cam2ego"]) for c in rig])       # ego at the world origin
    rng = np.random.default_rng(5)
    M = 200
    b = np.column_stack([rng.uniform(-40, 40, (M, 2)), rng.uniform(-1, 1, M), rng.uniform(0.5, 3, (M, 3)),
                         rng.uniform(-np.pi, np.pi, M)])
    det = np.column_stack([rng.uniform(0, 1500, (M, 2)), np.zeros((M, 2))])
    det[:, 2:] = det[:, :2] + rng.uniform(5, 200, (M, 2))
    det[0] = [100, 100, 140, 110]
    cam = rng.integers(0, len(rig), M)
    u, v, noise, ok = matched_rays_kernel(b, np.cos(b[:, 6]), np.sin(b[:, 6]), det, cam, K, T, np.linalg.inv(K),
                                          2.0, 0.05)
    want_u, want_v, want_ok = _matched_rays_reference(b, det, cam, K, T)
    assert 0 < ok.sum() < M
    np.testing.assert_array_equal(ok, want_ok)
    np.testing.assert_allclose(u, want_u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v, want_v, rtol=0, atol=1e-12)
    assert noise[0] == pytest.approx((2.0 + 0.05 * 20.0) / K[cam[0], 0, 0], rel=1e-15)
