"""Frontend: pose interpolation, ego->world boxes, per-camera world_to_cam on the real nuScenes rig."""
import json
import re
from pathlib import Path

import numpy as np
import pytest
from pyquaternion import Quaternion

import msg_adapters as ma
from fusion_poly_ros.core.types import CLASS_INDEX, Detections2D, Detections3D
from fusion_poly_ros.frontend import CameraRegistry, PoseBuffer, TickBuilder, transform_detections
from fusion_poly_ros.sync import RawTick, TimestampBuffer

RIG = Path("/work/shared/data/nuscenes_camera_rig_sample.json")
# optical frame (z forward, x right, y down) -> ego (x forward, y left, z up), mounted at (1.5, 0, 1.5)
CAM2EGO = np.array([[0.0, 0.0, 1.0, 1.5], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 1.5], [0.0, 0.0, 0.0, 1.0]])
K = np.array([[1000.0, 0.0, 800.0], [0.0, 1000.0, 450.0], [0.0, 0.0, 1.0]])


def pose(yaw=0.0, t=(0.0, 0.0, 0.0)):
    m = np.eye(4)
    m[:3, :3] = Quaternion(axis=[0, 0, 1], angle=yaw).rotation_matrix
    m[:3, 3] = t
    return m


def rotz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def dets3d(boxes, vel, frame="base_link", stamp=0.0):
    d = Detections3D(np.array(boxes, float), np.array(vel, float), np.full(len(boxes), 0.9),
                     np.full(len(boxes), CLASS_INDEX["car"]))
    return ma.Decoded3D(d, stamp, frame)


def dets2d(frame, stamp):
    return ma.Decoded2D(Detections2D([[1.0, 2.0, 30.0, 40.0]], [0.8], [CLASS_INDEX["car"]]), stamp, frame)


# ------------------------------------------------------------------------------------------- quaternions
def test_matrix_to_quat_hand_computed_on_every_branch():
    """Shepperd's four formulas: a small rotation (trace largest) and 180 degrees about x, y and z (one
    diagonal element largest each); w >= 0; the batch shape is kept."""
    h = np.sqrt(0.5)
    cases = [(rotz(np.pi / 2), [0.0, 0.0, h, h]),
             (np.diag([1.0, -1.0, -1.0]), [1.0, 0.0, 0.0, 0.0]),
             (np.diag([-1.0, 1.0, -1.0]), [0.0, 1.0, 0.0, 0.0]),
             (np.diag([-1.0, -1.0, 1.0]), [0.0, 0.0, 1.0, 0.0]),
             (rotz(-3.0), [0.0, 0.0, -np.sin(1.5), np.cos(1.5)])]
    for m, q in cases:
        np.testing.assert_allclose(ma.transforms.matrix_to_quat(m), q, atol=1e-15)
    batch = np.array([m for m, _ in cases]).reshape(5, 1, 3, 3)
    assert ma.transforms.matrix_to_quat(batch).shape == (5, 1, 4)


def test_matrix_to_quat_round_trips_random_rotations():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    np.testing.assert_allclose(ma.transforms.matrix_to_quat(ma.transforms.quat_to_matrix(q)), q, atol=1e-13)


def test_slerp_hand_computed_shorter_arc_and_extrapolation():
    """From identity to 90 degrees about z: halfway is 45 degrees, u = 1.5 is 135 degrees; q1 given with the
    opposite sign is the same rotation and takes the same (shorter) arc; equal ends stay put."""
    T = ma.transforms
    q0 = np.array([[0.0, 0.0, 0.0, 1.0]] * 4)
    q1 = np.array([[0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]] * 4)
    q1[2] *= -1
    q1[3] = q0[3]
    u = np.array([0.5, 1.5, 0.5, 0.7])
    got = T.quat_to_matrix(T.slerp(q0, q1, u))
    for m, angle in zip(got, [np.pi / 4, 3 * np.pi / 4, np.pi / 4, 0.0]):
        np.testing.assert_allclose(m, rotz(angle), atol=1e-15)


# ------------------------------------------------------------------------------------------- PoseBuffer
def test_pose_interpolation_and_extrapolation_hand_computed():
    buf = PoseBuffer(max_extrapolation=0.1)
    buf.add(1.0, pose(np.pi / 2, (2.0, 0.0, 0.0)))      # out of order on purpose
    buf.add(0.0, pose())
    mid = buf.at(0.5)
    np.testing.assert_allclose(mid[:3, 3], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(mid[:3, :3], rotz(np.pi / 4), atol=1e-12)
    after = buf.at(1.05)
    np.testing.assert_allclose(after[:3, 3], [2.1, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(after[:3, :3], rotz(np.pi / 2 * 1.05), atol=1e-12)
    before = buf.at(-0.1)
    np.testing.assert_allclose(before[:3, 3], [-0.2, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(before[:3, :3], rotz(-np.pi / 2 * 0.1), atol=1e-12)
    assert buf.at(1.2) is None
    assert (buf.stats["interpolated"], buf.stats["extrapolated"], buf.stats["no_pose"]) == (1, 2, 1)


def test_pose_slerp_about_a_tilted_axis_and_vectorised_query():
    buf = PoseBuffer()
    q1 = Quaternion(axis=[1, 1, 0], angle=1.2)
    m1 = q1.transformation_matrix
    buf.add(10.0, np.eye(4))
    buf.add(12.0, m1)
    poses, ok = buf.at_many([10.5, 11.0, 20.0, 12.0])
    assert ok.tolist() == [True, True, False, True]
    np.testing.assert_allclose(poses[0][:3, :3], Quaternion(axis=[1, 1, 0], angle=0.3).rotation_matrix, atol=1e-12)
    np.testing.assert_allclose(poses[1][:3, :3], Quaternion(axis=[1, 1, 0], angle=0.6).rotation_matrix, atol=1e-12)
    np.testing.assert_allclose(poses[3], m1, atol=1e-12)
    assert np.isnan(poses[2]).all()
    np.testing.assert_allclose(buf.at(11.0), poses[1], atol=1e-15)


def test_single_pose_is_held_within_extrapolation_and_jump_back_clears():
    buf = PoseBuffer(max_extrapolation=0.1, max_age=5.0)
    buf.add(100.0, pose(0.3, (1, 2, 3)))
    np.testing.assert_allclose(buf.at(100.08), pose(0.3, (1, 2, 3)), atol=1e-12)
    assert buf.at(100.2) is None
    buf.add(10.0, pose())                                   # looped input: older than newest - max_age
    assert len(buf) == 1 and buf.stats["jumps"] == 1
    assert buf.at(100.0) is None
    assert not buf.add(11.0, np.full((4, 4), np.nan)) and buf.stats["rejected"] == 1



def test_queries_among_many_poses_use_the_bracketing_samples_hand_computed():
    """Many samples (a yaw of 0.1 rad per second, x = t): each query, inside, at a sample, before the first
    and after the last, interpolates or extrapolates on its own segment, whatever the other queries are."""
    buf = PoseBuffer(max_extrapolation=0.1)
    for t in [5.0, 0.0, 3.0, 1.0, 2.0, 4.0, 6.0, 7.0, 8.0, 9.0]:          # inserted out of order
        buf.add(t, pose(0.1 * t, (t, 0.0, 0.0)))
    queries = [[2.5], [0.0], [9.0], [-0.05, 4.25], [9.05, 3.0], [6.5, 6.75, 7.0], [12.0, 4.5]]
    for q in queries:
        poses, ok = buf.at_many(q)
        for stamp, m, good in zip(q, poses, ok):
            assert good == (-0.1 <= stamp <= 9.1), stamp
            if good:
                np.testing.assert_allclose(m[:3, 3], [stamp, 0.0, 0.0], atol=1e-12)
                np.testing.assert_allclose(m[:3, :3], rotz(0.1 * stamp), atol=1e-12)
            else:
                assert np.isnan(m).all()


def reference_poses(t, trans, rot, s):
    """The numpy reference of kernels.pose_at_kernel for in-range stamps: transforms' matrix_to_quat, slerp and
    quat_to_matrix on each query's segment."""
    T = ma.transforms
    q = T.matrix_to_quat(rot)
    out = np.zeros((len(s), 4, 4))
    out[:, 3, 3] = 1.0
    if len(t) == 1:
        out[:, :3, :3], out[:, :3, 3] = T.quat_to_matrix(q[[0] * len(s)]), trans[0]
        return out
    i = np.clip(np.searchsorted(t, s, side="right") - 1, 0, len(t) - 2)
    u = (s - t[i]) / (t[i + 1] - t[i])
    out[:, :3, :3] = T.quat_to_matrix(T.slerp(q[i], q[i + 1], u))
    out[:, :3, 3] = trans[i] + u[:, None] * (trans[i + 1] - trans[i])
    return out


def test_pose_kernel_matches_the_numpy_reference_on_random_rotations():
    """Random rotations about random axes (every Shepperd branch, quaternion signs flipping between samples),
    queries inside, at and beyond the samples, and a sample pair almost equal (the small-angle branch)."""
    from fusion_poly_ros.core.kernels import pose_at_kernel
    rng = np.random.default_rng(3)
    for m in (1, 2, 7):
        t = np.sort(rng.uniform(0, 2, m)) if m > 1 else np.array([1.0])
        q = rng.normal(size=(m, 4))
        if m == 7:
            q[4] = q[3] + 1e-15                      # a segment of (almost) no rotation
        rot = ma.transforms.quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))
        trans = rng.normal(size=(m, 3))
        s = np.r_[rng.uniform(t[0] - 0.05, t[-1] + 0.05, 40), t, t[0] - 0.2, t[-1] + 0.3]
        out, ok, counts = np.empty((len(s), 4, 4)), np.zeros(len(s), bool), np.zeros(3, np.int64)
        pose_at_kernel(t, trans, rot, s, 0.1, out, ok, counts)
        outside = np.maximum(t[0] - s, s - t[-1])
        np.testing.assert_array_equal(ok, outside <= 0.1)
        assert counts.tolist() == [(outside <= 0).sum(), ((outside > 0) & ok).sum(), (~ok).sum()]
        assert np.isnan(out[~ok]).all()
        np.testing.assert_allclose(out[ok], reference_poses(t, trans, rot, s[ok]), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out[ok][:, :3, :3] @ np.swapaxes(out[ok][:, :3, :3], 1, 2),
                                   np.broadcast_to(np.eye(3), (ok.sum(), 3, 3)), atol=1e-12)

# ---------------------------------------------------------------------------------------- ego -> world
def test_transform_detections_hand_computed():
    d = Detections3D([[1.0, 0.0, 0.5, 2.0, 4.0, 1.5, 0.2], [0.0, -2.0, 0.0, 1.0, 1.0, 1.0, 3.0]],
                     [[1.0, 0.0], [0.0, 2.0]], [0.5, 0.6], [2, 4])
    w = transform_detections(d, pose(np.pi / 2, (10.0, 5.0, 0.0)))
    np.testing.assert_allclose(w.boxes[0], [10.0, 6.0, 0.5, 2.0, 4.0, 1.5, 0.2 + np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(w.boxes[1], [12.0, 5.0, 0.0, 1.0, 1.0, 1.0, 3.0 + np.pi / 2 - 2 * np.pi], atol=1e-12)
    np.testing.assert_allclose(w.velocity, [[0.0, 1.0], [-2.0, 0.0]], atol=1e-12)
    np.testing.assert_array_equal(w.score, d.score)
    np.testing.assert_array_equal(w.label, d.label)


def test_transform_detections_is_the_plain_formula_bit_for_bit():
    """Against the formula it implements (wrap_angle over every yaw, velocity through a zero z), on random
    boxes with yaws in and far outside [-pi, pi), the range ends and NaN."""
    from fusion_poly_ros.core.kalman import wrap_angle
    rng = np.random.default_rng(3)
    for n in (0, 1, 300):
        yaw = rng.normal(size=n) * 3
        yaw[: min(n, 4)] = [np.pi, -np.pi, np.nan, 40.0][: min(n, 4)]
        boxes = np.column_stack([rng.normal(size=(n, 6)) * 100, yaw])
        d = Detections3D(boxes, rng.normal(size=(n, 2)), rng.random(n), np.full(n, 2))
        for heading in (0.0, 3.0, -2.5):
            m = pose(heading, rng.normal(size=3) * 1000)
            w = transform_detections(d, m)
            r, t = m[:3, :3], m[:3, 3]
            np.testing.assert_array_equal(w.boxes[:, :3], boxes[:, :3] @ r.T + t)
            np.testing.assert_array_equal(w.boxes[:, 6], wrap_angle(boxes[:, 6] + np.arctan2(r[1, 0], r[0, 0])))
            np.testing.assert_array_equal(w.velocity, (np.column_stack([d.velocity, np.zeros(n)]) @ r.T)[:, :2])


def test_views_world_to_cam_is_the_single_pose_inverse_bit_for_bit():
    """The builder inverts every camera's pose in one call: the same bits as inverting each alone."""
    rng = np.random.default_rng(5)
    poses = PoseBuffer()
    for k in range(12):
        q = rng.normal(size=4)
        m = np.eye(4)
        m[:3, :3] = Quaternion(q / np.linalg.norm(q)).rotation_matrix
        m[:3, 3] = rng.normal(size=3) * 500
        poses.add(0.1 * k, m)
    cams = CameraRegistry()
    names = [f"C{k}" for k in range(6)]
    for k, name in enumerate(names):
        cams.set_intrinsics(name, K, 1600, 900, name)
        cams.set_extrinsics(name, pose(k, (k, 0.5, 1.5)) @ CAM2EGO)
    builder = TickBuilder(poses, cams)
    stamps = 0.05 + 0.17 * np.arange(6)
    tick = builder.build(RawTick(stamp=0.6, sync=True, lidar=dets3d([[1, 2, 0, 2, 4, 1.5, 0.1]], [[0, 0]], "map"),
                                 cameras={n: (stamps[k], dets2d(n, stamps[k])) for k, n in enumerate(names)}))
    assert [v.name for v in tick.cameras] == names
    for view in tick.cameras:
        model = cams.get(view.name)
        np.testing.assert_array_equal(view.world_to_cam, model.ego_to_cam @ ma.transforms.invert(poses.at(view.stamp)))


def builder_with_camera(poses, frame="CAM_FRONT", **caps):
    cams = CameraRegistry()
    cams.set_intrinsics("CAM_FRONT", K, 1600, 900, frame)
    cams.set_extrinsics("CAM_FRONT", CAM2EGO)
    return TickBuilder(poses, cams, world_frame="map", ego_frame="base_link", **caps)


def test_sync_tick_moves_ego_detections_to_world_and_uses_each_camera_stamp():
    poses = PoseBuffer()
    poses.add(0.0, pose(0.0, (0.0, 0.0, 0.0)))
    poses.add(1.0, pose(0.0, (10.0, 0.0, 0.0)))            # 10 m/s along world x
    builder = builder_with_camera(poses)
    raw = RawTick(stamp=0.5, sync=True, lidar=dets3d([[2.0, 1.0, 0.0, 2, 4, 1.5, 0.0]], [[1.0, 0.0]]),
                  cameras={"CAM_FRONT": (0.54, dets2d("CAM_FRONT", 0.54))})
    tick = builder.build(raw, token="tok")
    assert tick.sync and tick.stamp == 0.5 and tick.token == "tok"
    np.testing.assert_allclose(tick.dets3d.boxes[0, :3], [7.0, 1.0, 0.0], atol=1e-12)     # pose at 0.5
    (view,) = tick.cameras
    assert (view.name, view.stamp, view.width, view.height) == ("CAM_FRONT", 0.54, 1600, 900)
    # world point (20, 0, 1): ego at x = 5.4 at the camera stamp -> ego (14.6, 0, 1) -> camera (0, 0.5, 13.1)
    p_cam = view.world_to_cam @ [20.0, 0.0, 1.0, 1.0]
    np.testing.assert_allclose(p_cam[:3], [0.0, 0.5, 13.1], atol=1e-12)
    np.testing.assert_array_equal(view.dets.boxes, [[1.0, 2.0, 30.0, 40.0]])


def test_world_frame_detections_pass_through():
    builder = builder_with_camera(PoseBuffer())
    d = dets3d([[100.0, 50.0, 1.0, 2, 4, 1.5, 0.7]], [[0.5, 0.5]], frame="/map")
    tick = builder.build(RawTick(stamp=3.0, sync=True, lidar=d, cameras={}))
    np.testing.assert_array_equal(tick.dets3d.boxes, d.dets.boxes)
    assert tick.cameras == ()


def test_unusable_ticks_and_cameras_are_counted():
    poses = PoseBuffer()
    poses.add(0.0, np.eye(4))
    builder = builder_with_camera(poses)
    assert builder.build(RawTick(stamp=0.0, sync=True, lidar=dets3d([], np.zeros((0, 2)), frame="odom"))) is None
    assert builder.build(RawTick(stamp=5.0, sync=True, lidar=dets3d([], np.zeros((0, 2))))) is None
    tick = builder.build(RawTick(stamp=0.0, sync=True, lidar=dets3d([], np.zeros((0, 2))), cameras={
        "CAM_FRONT": (0.01, dets2d("CAM_FRONT", 0.01)), "CAM_BACK": (0.02, dets2d("CAM_BACK", 0.02))}))
    assert [v.name for v in tick.cameras] == ["CAM_FRONT"]
    assert builder.build(RawTick(stamp=0.3, sync=False, cameras={
        "CAM_FRONT": (0.3, dets2d("CAM_FRONT", 0.3))})) is None                       # no pose at 0.3
    assert builder.build(RawTick(stamp=0.0, sync=False, cameras={
        "CAM_FRONT": (0.0, dets2d("cam_front_optical", 0.0))})) is None               # frame mismatch
    s = builder.stats
    assert (s["unknown_frame"], s["no_pose"], s["empty_async"], s["sync_built"]) == (1, 1, 2, 1)
    assert s["no_camera_info"] == {"CAM_BACK": 1}
    assert s["camera_no_pose"] == {"CAM_FRONT": 1}
    assert s["camera_frame_mismatch"] == {"CAM_FRONT": 1}


def test_rows_over_the_caps_keep_the_best_scores_in_order_and_are_counted():
    poses = PoseBuffer()
    poses.add(0.0, np.eye(4))
    builder = builder_with_camera(poses, max_rows_3d=2, max_rows_2d=1)
    boxes = [[float(k), 0.0, 0.0, 2, 4, 1.5, 0.0] for k in range(4)]
    d3 = Detections3D(np.array(boxes), np.zeros((4, 2)), [0.3, 0.9, 0.5, 0.9], np.full(4, CLASS_INDEX["car"]))
    d2 = Detections2D([[1.0, 2.0, 30.0, 40.0], [50.0, 60.0, 70.0, 80.0]], [0.4, 0.7], [CLASS_INDEX["car"]] * 2)
    tick = builder.build(RawTick(stamp=0.0, sync=True, lidar=ma.Decoded3D(d3, 0.0, "map"),
                                 cameras={"CAM_FRONT": (0.0, ma.Decoded2D(d2, 0.0, "CAM_FRONT"))}))
    assert tick.dets3d.boxes[:, 0].tolist() == [1.0, 3.0] and tick.dets3d.score.tolist() == [0.9, 0.9]
    assert tick.cameras[0].dets.score.tolist() == [0.7]
    s = builder.stats
    assert s["rows_over_cap_3d"] == 2 and s["rows_over_cap_2d"] == {"CAM_FRONT": 1}
    with pytest.raises(ValueError, match="max_rows"):
        TickBuilder(poses, CameraRegistry(), max_rows_3d=0)


# --------------------------------------------------------------------------------- real nuScenes rig
def nusc_matrix(rotation_wxyz, translation):
    m = Quaternion(rotation_wxyz).transformation_matrix
    m[:3, 3] = translation
    return m


def test_world_to_cam_projects_world_points_like_the_nuscenes_rig():
    data = json.loads(RIG.read_text())
    images = {img["id"]: img for img in data["images"]}
    cams, poses = CameraRegistry(), PoseBuffer()
    stamps = {}
    for img in images.values():
        name = re.search(r"__(CAM_[A-Z_]+)__", img["file_name"]).group(1)
        stamps[img["id"]] = (name, int(re.search(r"__(\d+)\.jpg", img["file_name"]).group(1)) * 1e-6)
        cams.set_intrinsics(name, img["cam_intrinsic"], img["width"], img["height"], name)
        cams.set_extrinsics(name, nusc_matrix(img["cam2ego_rotation"], img["cam2ego_translation"]))
        poses.add(stamps[img["id"]][1], nusc_matrix(img["ego2global_rotation"], img["ego2global_translation"]))
    lidar_stamp = min(s for _, s in stamps.values()) + 0.02
    raw = RawTick(stamp=lidar_stamp, sync=True, lidar=dets3d([], np.zeros((0, 2)), frame="map"),
                  cameras={name: (s, dets2d(name, s)) for name, s in stamps.values()})
    tick = TickBuilder(poses, cams).build(raw)
    views = {v.name: v for v in tick.cameras}
    assert len(views) == 6
    for ann in data["annotations"]:
        img = images[ann["image_id"]]
        name, stamp = stamps[ann["image_id"]]
        view = views[name]
        assert view.stamp == stamp
        # independent chain: camera point -> ego (cam2ego) -> world (ego2global at that camera's stamp)
        p_cam = np.append(ann["bbox_cam3d"][:3], 1.0)
        p_world = nusc_matrix(img["ego2global_rotation"], img["ego2global_translation"]) @ \
            nusc_matrix(img["cam2ego_rotation"], img["cam2ego_translation"]) @ p_cam
        back = view.world_to_cam @ p_world
        np.testing.assert_allclose(back[:3], p_cam[:3], atol=1e-6)
        uvw = view.K @ back[:3]
        np.testing.assert_allclose(uvw[:2] / uvw[2], ann["center2d"][:2], atol=1e-4)
        assert back[2] == pytest.approx(ann["center2d"][2], abs=1e-6)


# ------------------------------------------------------------------------------ adapters -> buffer -> tick
def test_messages_to_ticks_end_to_end():
    types = ma.get_msg_types("rosbags")
    poses, cams = PoseBuffer(), CameraRegistry()
    for t in (0.0, 1.0):
        p = ma.decode_odometry(ma.encode_odometry(t, pose(0.0, (10.0 * t, 0.0, 0.0)), "map", "base_link",
                                                  types=types))
        poses.add(p.stamp, p.matrix)
    calib = ma.decode_camera_info(ma.encode_camera_info(K, 1600, 900, "CAM_FRONT", types=types))
    cams.set_intrinsics("CAM_FRONT", calib.K, calib.width, calib.height, calib.frame_id)
    cams.set_extrinsics("CAM_FRONT", ma.decode_extrinsics(
        ma.encode_extrinsics(CAM2EGO, "base_link", "CAM_FRONT", types=types)).matrix)
    buffer, builder = TimestampBuffer(["CAM_FRONT"]), TickBuilder(poses, cams)
    box = Detections3D([[2.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0]], [[0.0, 0.0]], [0.9], [CLASS_INDEX["car"]])
    img = Detections2D([[700.0, 400.0, 900.0, 500.0]], [0.7], [CLASS_INDEX["car"]])
    feed = [("lidar", ma.encode_detections3d(box, 0.5, "base_link", types=types), ma.decode_detections3d),
            ("CAM_FRONT", ma.encode_detections2d(img, 0.52, "CAM_FRONT", types=types), ma.decode_detections2d),
            ("CAM_FRONT", ma.encode_detections2d(img, 0.75, "CAM_FRONT", types=types), ma.decode_detections2d)]
    ticks = []
    for arrival, (source, msg, decode) in zip((0.6, 0.6, 0.8), feed):
        decoded = decode(types.deserialize(types.serialize(msg), "sensor_msgs/msg/PointCloud2"))
        buffer.push(source, decoded.stamp, decoded, arrival)
        ticks += [builder.build(raw) for raw in buffer.poll(arrival)]
    ticks += [builder.build(raw) for raw in buffer.flush()]
    assert [(t.stamp, t.sync, len(t.cameras)) for t in ticks] == [(0.5, True, 1), (0.75, False, 1)]
    np.testing.assert_allclose(ticks[0].dets3d.boxes[0, :3], [7.0, 0.0, 0.0], atol=1e-5)
    assert ticks[1].cameras[0].stamp == 0.75 and len(ticks[1].dets3d) == 0
