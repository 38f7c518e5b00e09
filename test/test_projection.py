"""3D -> 2D projection on the real nuScenes rig: pinhole maths, the all-corners rule, exact clipping."""
import json
import zlib

import numpy as np
import pytest
import shapely

from fusion_poly_ros.core.geometry import corners
from fusion_poly_ros.core.projection import (BOX_EDGES, clip_hull_bounds, project_boxes, project_boxes_multi,
                                               project_points)
from scene import RIG, RIG_FALLBACK
from fusion_poly_ros.nuscenes.geometry import quaternion_matrix as quat_to_matrix

W, H = 1600, 900


def _rig() -> dict:
    path = RIG if RIG.exists() else RIG_FALLBACK
    return {im["file_name"].split("/")[1]: im for im in json.loads(path.read_text())["images"]}


def _qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _rotate_inverse(q, v):
    """q^-1 v q for a unit quaternion (w, x, y, z): the inverse rotation of v."""
    q = np.asarray(q, dtype=float)
    conj = q * np.array([1, -1, -1, -1])
    return _qmul(_qmul(conj, np.r_[0.0, v]), q)[1:]


def _world_to_cam(im: dict) -> np.ndarray:
    """4x4 world -> camera of one rig image (matrices; cross-checked against quaternions below)."""
    T = np.eye(4)
    Rc, tc = quat_to_matrix(im["cam2ego_rotation"]), np.array(im["cam2ego_translation"])
    Re, te = quat_to_matrix(im["ego2global_rotation"]), np.array(im["ego2global_translation"])
    T[:3, :3] = Rc.T @ Re.T
    T[:3, 3] = -Rc.T @ Re.T @ te - Rc.T @ tc
    return T


def _cam(name="CAM_FRONT"):
    im = _rig()[name]
    return np.array(im["cam_intrinsic"]), _world_to_cam(im), im


def _ego_to_world(im: dict, p_ego) -> np.ndarray:
    return quat_to_matrix(im["ego2global_rotation"]) @ np.asarray(p_ego, float) + np.array(im["ego2global_translation"])


# ------------------------------------------------------------------ pinhole example by hand

def test_world_point_pixel_by_hand():
    K, w2c, im = _cam("CAM_FRONT")
    # a point 20 m ahead of the ego, 1 m to its left, 3 m up (above the camera), in the global frame
    p_world = _ego_to_world(im, [20.0, 1.0, 3.0])
    # by hand: global -> ego -> camera with inverse quaternion rotations, then u = fx X/Z + cx, v = fy Y/Z + cy
    p_ego = _rotate_inverse(im["ego2global_rotation"], p_world - np.array(im["ego2global_translation"]))
    np.testing.assert_allclose(p_ego, [20.0, 1.0, 3.0], atol=1e-9)
    X, Y, Z = _rotate_inverse(im["cam2ego_rotation"], p_ego - np.array(im["cam2ego_translation"]))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    u, v = fx * X / Z + cx, fy * Y / Z + cy
    # the front camera looks along ego +x, image x to the ego's right, image y down
    assert Z == pytest.approx(20.0 - im["cam2ego_translation"][0], abs=0.2)
    assert u < cx and v < cy                      # left of and above the principal point
    uv, depth = project_points(p_world[None], K, w2c)
    np.testing.assert_allclose(uv[0], [u, v], atol=1e-6)
    assert depth[0] == pytest.approx(Z, abs=1e-9)
    # a tiny cube around that point projects to a tiny box around the same pixel
    box, valid = project_boxes(np.r_[p_world, 0.02, 0.02, 0.02, 0.3][None], K, w2c, W, H)
    assert valid[0]
    assert box[0, 0] < u < box[0, 2] and box[0, 1] < v < box[0, 3]
    assert box[0, 2] - box[0, 0] < 3.0 and box[0, 3] - box[0, 1] < 3.0


def test_point_behind_the_camera_has_negative_depth():
    K, w2c, im = _cam("CAM_FRONT")
    _, depth = project_points(_ego_to_world(im, [-20.0, 0.0, 1.0])[None], K, w2c)
    assert depth[0] < 0


# ------------------------------------------------------------------ all eight corners in front

def _box_in_camera(w2c, centre_cam, size, yaw=0.0):
    """A world box whose centre is at `centre_cam` in the camera frame."""
    c2w = np.linalg.inv(w2c)
    centre = c2w[:3, :3] @ np.asarray(centre_cam, float) + c2w[:3, 3]
    return np.r_[centre, size, yaw]


def test_box_straddling_the_image_plane_is_invalid():
    K, w2c, im = _cam("CAM_FRONT")
    # a 4.6 m car whose centre is 1 m in front of the camera: its rear corners are behind the image plane
    straddle = np.r_[_ego_to_world(im, [2.7, 0.0, 0.8]), 1.95, 4.6, 1.7, 0.0]
    pc = corners(straddle[None])[0] @ w2c[:3, :3].T + w2c[:3, 3]
    assert (pc[:, 2] > 0).any() and (pc[:, 2] <= 0).any()
    ahead = straddle.copy()
    ahead[:3] = _ego_to_world(im, [6.0, 0.0, 0.8])
    box, valid = project_boxes(np.stack([straddle, ahead]), K, w2c, W, H)
    assert not valid[0] and valid[1]
    np.testing.assert_array_equal(box[0], [-1, -1, -1, -1])


def test_box_fully_behind_is_invalid_and_box_outside_the_canvas_is_invalid():
    K, w2c, im = _cam("CAM_FRONT")
    behind = np.r_[_ego_to_world(im, [-15.0, 0.0, 0.8]), 1.95, 4.6, 1.7, 0.0]
    beside = _box_in_camera(w2c, [30.0, 0.0, 10.0], [1.0, 1.0, 1.0])   # in front but far right of the image
    box, valid = project_boxes(np.stack([behind, beside]), K, w2c, W, H)
    assert not valid.any()
    np.testing.assert_array_equal(box, -np.ones((2, 4)))


# ------------------------------------------------------------------ clipping against shapely

def _shapely_bounds(uv):
    hull = shapely.MultiPoint(uv).convex_hull
    cut = hull.intersection(shapely.box(0, 0, W, H))
    return None if cut.is_empty else np.array(cut.bounds)


def _random_boxes(rng, w2c, n):
    """Boxes in front of a camera, some near (crossing the border or covering the canvas), some far."""
    depth = np.r_[rng.uniform(3.0, 60.0, n - n // 4), rng.uniform(1.5, 3.0, n // 4)]
    lateral = rng.uniform(-1.2, 1.2, n) * depth
    vertical = rng.uniform(-0.7, 0.7, n) * depth
    size = rng.uniform(0.3, 6.0, (n, 3))
    yaw = rng.uniform(-np.pi, np.pi, n)
    return np.stack([_box_in_camera(w2c, [lateral[i], vertical[i], depth[i]], size[i], yaw[i]) for i in range(n)])


@pytest.mark.parametrize("camera", ["CAM_FRONT", "CAM_BACK", "CAM_FRONT_LEFT"])
def test_clip_bounds_equal_hull_intersect_canvas(camera):
    K, w2c, _ = _cam(camera)
    rng = np.random.default_rng(zlib.crc32(camera.encode()))   # str hash() changes per process
    boxes = _random_boxes(rng, w2c, 400)
    # boxes that enclose the whole canvas: wide slabs close in front, heading along the optical axis
    axis = np.linalg.inv(w2c)[:3, 2]
    heading = np.arctan2(axis[1], axis[0])
    boxes = np.vstack([boxes, _box_in_camera(w2c, [0.0, 0.0, 3.0], [20.0, 2.0, 20.0], heading),
                       _box_in_camera(w2c, [0.5, -0.3, 2.5], [30.0, 1.0, 30.0], heading + 0.05)])
    out, valid = project_boxes(boxes, K, w2c, W, H)
    pc = corners(boxes) @ w2c[:3, :3].T + w2c[:3, 3]
    front = (pc[..., 2] > 0).all(1)
    kinds = {"inside": 0, "crossing": 0, "enclosing": 0, "outside": 0}
    for i in range(len(boxes)):
        if not front[i]:
            assert not valid[i]
            continue
        uv = (pc[i] @ K.T)[:, :2] / pc[i, :, 2:3]
        want = _shapely_bounds(uv)
        if want is None:
            kinds["outside"] += 1
            assert not valid[i]
            np.testing.assert_array_equal(out[i], -1)
            continue
        assert valid[i]
        np.testing.assert_allclose(out[i], want, atol=1e-6)
        lo, hi = uv.min(0), uv.max(0)
        if np.allclose(want, [0, 0, W, H]):
            kinds["enclosing"] += 1
        elif (lo < 0).any() or hi[0] > W or hi[1] > H:
            kinds["crossing"] += 1
        else:
            kinds["inside"] += 1
    assert kinds["crossing"] >= 20 and kinds["inside"] >= 20 and kinds["enclosing"] >= 2
    assert kinds["outside"] >= 5


def test_clip_hull_bounds_hand_cases():
    # a diamond whose tips leave the canvas on the left: the clip follows the diamond's edges
    diamond = np.array([[-100, 450], [100, 250], [300, 450], [100, 650]], dtype=float)
    uv = np.concatenate([diamond, diamond])[None]                       # 8 points (repeated)
    box, valid = clip_hull_bounds(uv, W, H)
    assert valid[0]
    np.testing.assert_allclose(box[0], [0, 250, 300, 650])
    # a triangle cutting the top-left canvas corner off: bounds reach the corner along the hypotenuse
    tri = np.array([[-100, -100], [200, -100], [-100, 200]], dtype=float)
    uv = np.concatenate([tri, tri, tri[:2]])[None]
    box, valid = clip_hull_bounds(uv, W, H)
    assert valid[0]
    np.testing.assert_allclose(box[0], [0, 0, 100, 100])
    # a triangle enclosing the canvas, and one entirely off the canvas
    big = np.array([[-5000, -100], [5000, -100], [0, 5000]], dtype=float)
    off = np.array([[-50, -50], [-10, -50], [-30, -10]], dtype=float)
    uv = np.stack([np.concatenate([big, big, big[:2]]), np.concatenate([off, off, off[:2]])])
    box, valid = clip_hull_bounds(uv, W, H)
    np.testing.assert_array_equal(valid, [True, False])
    np.testing.assert_allclose(box[0], [0, 0, W, H])
    np.testing.assert_array_equal(box[1], [-1, -1, -1, -1])


# ------------------------------------------------------------------ integer mode and empty input

def test_integer_mode_truncates_valid_boxes_and_keeps_invalid_at_minus_one():
    K, w2c, im = _cam("CAM_FRONT")
    rng = np.random.default_rng(7)
    boxes = _random_boxes(rng, w2c, 60)
    exact, valid = project_boxes(boxes, K, w2c, W, H)
    trunc, valid_i = project_boxes(boxes, K, w2c, W, H, integer=True)
    np.testing.assert_array_equal(valid, valid_i)
    assert valid.sum() >= 20 and (~valid).sum() >= 1
    np.testing.assert_array_equal(trunc[valid], np.floor(exact[valid]))
    np.testing.assert_array_equal(trunc[~valid], -1)
    assert np.all(trunc[valid] == np.round(trunc[valid]))
    assert np.any(trunc[valid] != exact[valid])


def test_empty_input():
    K, w2c, _ = _cam("CAM_FRONT")
    box, valid = project_boxes(np.zeros((0, 7)), K, w2c, W, H)
    assert box.shape == (0, 4) and valid.shape == (0,)
    uv, depth = project_points(np.zeros((0, 3)), K, w2c)
    assert uv.shape == (0, 2) and depth.shape == (0,)


def _project_reference(b, K, T, width):
    """Every box-camera pair projected with numpy, without culling: corners into the camera frame, valid when
    all are in front and their hull meets the image (clip_hull_bounds on the box edges)."""
    out, valid = np.full((len(K), len(b), 4), -1.0), np.zeros((len(K), len(b)), dtype=bool)
    for c in range(len(K)):
        pc = T[c, :3, :3] @ np.swapaxes(corners(b), 1, 2) + T[c, :3, 3:]          # (N, 3, 8)
        front = (pc[:, 2] > 0).all(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            pix = K[c] @ pc
            box, ok = clip_hull_bounds(np.swapaxes(pix[:, :2] / pix[:, 2:], 1, 2), width[c], H, BOX_EDGES)
        out[c, front & ok], valid[c] = box[front & ok], front & ok
    return out, valid


def test_compiled_projection_with_culling_equals_numpy_without():
    """project_boxes_multi (compiled, culling pairs that certainly miss) against every pair projected in numpy:
    the same valid pairs, bounds equal to rounding, on the rig's 6 cameras (one with a K whose last row is not
    [0, 0, 1], where only depth culls), for boxes all around, behind and straddling the cameras."""
    ims = list(_rig().values())[:6]
    K = np.array([np.array(im["cam_intrinsic"], dtype=float) for im in ims])
    K[5] *= 2.0                                                           # the same pixels, a scaled last row
    T = np.array([_world_to_cam(im) for im in ims])
    width = np.full(len(K), float(W))
    ego = np.array(ims[0]["ego2global_translation"])
    rng = np.random.default_rng(5)
    n = 400
    boxes = np.column_stack([ego[0] + rng.uniform(-40, 40, n), ego[1] + rng.uniform(-40, 40, n),
                             ego[2] + rng.uniform(-1, 2, n), rng.uniform(0.5, 3, n), rng.uniform(0.5, 8, n),
                             rng.uniform(1, 3, n), rng.uniform(-np.pi, np.pi, n)])
    boxes[:20, :3] = ego + rng.uniform(-1, 1, (20, 3))                     # around the cameras
    ref, ref_valid = _project_reference(boxes, K, T, width)
    for b in (boxes, np.repeat(boxes[None], len(K), axis=0)):             # shared, and per camera
        out, valid = project_boxes_multi(b, K, T, width, np.full(len(K), float(H)))
        np.testing.assert_array_equal(valid, ref_valid)
        np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-9)
    assert 0.05 < ref_valid.mean() < 0.5
    clipped = ref_valid & ((ref[..., 0] == 0) | (ref[..., 2] == W) | (ref[..., 1] == 0) | (ref[..., 3] == H))
    assert clipped.sum() >= 20
    assert ref_valid[5].sum() >= 10


def test_camera_arrays_of_the_last_tuple_are_reused_and_no_other():
    """camera_arrays keeps the last tuple's arrays: the same tuple gets the same arrays again, another tuple or a
    list gets its own, built from its views."""
    from fusion_poly_ros.core.projection import camera_arrays
    from fusion_poly_ros.core.types import CameraView
    K, w2c, _ = _cam("CAM_FRONT")
    a = (CameraView("a", 0.0, K, w2c, W, H), CameraView("b", 0.0, 2.0 * K, w2c, 800, 450))
    b = (CameraView("b", 0.0, 2.0 * K, w2c, 800, 450),)
    first = camera_arrays(a)
    assert all(x is y for x, y in zip(camera_arrays(a), first))
    Kb, Tb, size_b = camera_arrays(b)
    np.testing.assert_array_equal(Kb, [2.0 * K])
    np.testing.assert_array_equal(size_b, [[800, 450]])
    rebuilt = camera_arrays(a)                          # only the last tuple is kept
    assert rebuilt[0] is not first[0]
    np.testing.assert_array_equal(rebuilt[0], first[0])
    assert camera_arrays(tuple(a))[0] is rebuilt[0]     # tuple(a) is a itself
    fresh = camera_arrays(list(a))
    assert fresh[0] is not first[0]
    np.testing.assert_array_equal(fresh[0], first[0])
    np.testing.assert_array_equal(first[2], [[W, H], [800, 450]])
    np.testing.assert_array_equal(camera_arrays((a[1], a[0]))[0], [2.0 * K, K])
    assert camera_arrays(())[0].shape == (0, 3, 3)
