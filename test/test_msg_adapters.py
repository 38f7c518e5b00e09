"""Wire formats: encode/decode through rosbags and rclpy classes and both CDR serialisers."""
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from pyquaternion import Quaternion

import msg_adapters as ma
from fusion_poly_ros.core.types import CLASS_INDEX, Detections2D, Detections3D, Tracks
from msg_adapters import pointcloud as pc
from msg_adapters.markers import ARROW, CUBE, DELETE, DELETEALL, PALETTE, TEXT_VIEW_FACING

RIG = Path("/work/shared/data/nuscenes_camera_rig_sample.json")
PC2 = "sensor_msgs/msg/PointCloud2"
BACKENDS = ("rclpy", "rosbags")
STAMP = 1531883530.41247


@pytest.fixture(scope="module")
def vision_types():
    types = ma.RosbagsTypes()
    ma.register_vision_msgs(types)
    return types


@pytest.fixture
def restore_classes():
    yield
    ma.set_class_names(ma.ClassMap().names)


def f32(a):
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def make_dets3d():
    boxes = np.array([[1.0, 2.0, 0.5, 1.9, 4.6, 1.6, 0.3],
                      [-10.25, 3.5, 1.0, 0.7, 0.8, 1.8, -2.9],
                      [1010.13, 610.81, 0.2, 2.5, 10.0, 3.5, 3.1]])
    return Detections3D(boxes, [[1.0, -0.5], [0.0, 0.1], [-3.0, 2.0]], [0.9, 0.45, 0.2],
                        [CLASS_INDEX["car"], CLASS_INDEX["pedestrian"], CLASS_INDEX["truck"]])


def make_tracks():
    return Tracks(id=np.array([3, 17, 4_000_000_000]), label=np.array([2, 4, 6]), score=np.array([0.8, 0.5, 0.31]),
                  boxes=np.array([[1010.1, 610.8, 0.9, 1.9, 4.5, 1.6, 3.1],
                                  [-5.0, 2.0, 0.8, 0.6, 0.7, 1.7, -1.2],
                                  [0.0, 0.0, 0.0, 2.5, 9.0, 3.2, -3.1]]),
                  velocity=np.array([[2.0, -1.0], [0.3, 0.2], [0.0, 0.0]]), age=np.array([12, 1, 300]),
                  hits=np.array([10, 1, 250]), update_kind=np.array([1, 0, 5], dtype=np.int8))


def roundtrip(msg, src, dst, name):
    """Serialise with backend `src`, deserialise with `dst` (rosbags bytes and rclpy bytes interoperate)."""
    return ma.get_msg_types(dst).deserialize(ma.get_msg_types(src).serialize(msg), name)


# ------------------------------------------------------------------------------------------- detections
@pytest.mark.parametrize("src", BACKENDS)
@pytest.mark.parametrize("dst", BACKENDS)
def test_detections3d_roundtrip(src, dst):
    dets = make_dets3d()
    msg = ma.encode_detections3d(dets, STAMP, "base_link", types=src)
    assert (msg.height, msg.width, msg.point_step, msg.row_step, msg.is_bigendian, msg.is_dense) == \
        (1, 3, 44, 132, False, True)
    assert msg.header.stamp.sec == 1531883530 and abs(msg.header.stamp.nanosec - 412470000) < 200
    out = ma.decode_detections3d(roundtrip(msg, src, dst, PC2))
    assert out.frame_id == "base_link" and out.stamp == pytest.approx(STAMP, abs=1e-6)
    assert out.dropped == {} and out.rows == 3
    np.testing.assert_array_equal(out.dets.boxes, f32(dets.boxes))
    np.testing.assert_array_equal(out.dets.velocity, f32(dets.velocity))
    np.testing.assert_array_equal(out.dets.score, f32(dets.score))
    np.testing.assert_array_equal(out.dets.label, dets.label)
    assert out.dets.boxes.dtype == np.float64


@pytest.mark.parametrize("backend", BACKENDS)
def test_detections2d_roundtrip_and_empty(backend):
    dets = Detections2D([[10.0, 20.0, 110.5, 220.25], [0.0, 0.0, 1600.0, 900.0]], [0.7, 0.05],
                        [CLASS_INDEX["bus"], CLASS_INDEX["bicycle"]])
    msg = ma.encode_detections2d(dets, 12.5, "CAM_FRONT", types=backend)
    out = ma.decode_detections2d(roundtrip(msg, backend, backend, PC2))
    assert (out.frame_id, out.stamp, out.dropped) == ("CAM_FRONT", 12.5, {})
    np.testing.assert_array_equal(out.dets.boxes, dets.boxes)
    np.testing.assert_array_equal(out.dets.label, dets.label)
    empty = ma.decode_detections2d(roundtrip(ma.encode_detections2d(Detections2D.empty(), 1.0, "c", types=backend),
                                             backend, backend, PC2))
    assert len(empty.dets) == 0 and empty.rows == 0


def table_with_bad_rows():
    boxes = np.tile([1.0, 1.0, 1.0, 2.0, 4.0, 1.5, 0.0], (8, 1))
    vel = np.zeros((8, 2))
    score = np.full(8, 0.5)
    wire = np.full(8, CLASS_INDEX["car"])
    boxes[1, 0] = np.nan            # non_finite
    vel[2, 1] = np.inf              # non_finite
    boxes[3, 3] = -1.0              # non_positive_size
    boxes[4, 5] = 0.0               # non_positive_size
    wire[5] = 99                    # unknown_class
    score[6] = 1.5                  # score_out_of_range
    boxes[7, 2], wire[7] = np.nan, -3   # both: counted once, under the first reason
    values = dict(zip("x y z w l h yaw".split(), boxes.T))
    values.update(vx=vel[:, 0], vy=vel[:, 1], score=score, class_id=wire)
    return pc.encode_table(ma.get_msg_types("rosbags"), ma.detections.DET3D_COLUMNS, values, 0.0, "map")


def test_row_level_problems_are_dropped_and_counted():
    out = ma.decode_detections3d(table_with_bad_rows())
    assert out.dropped == {"non_finite": 3, "non_positive_size": 2, "unknown_class": 1, "score_out_of_range": 1}
    assert len(out.dets) == 1 and out.rows == 8
    np.testing.assert_array_equal(out.dets.boxes[0], [1.0, 1.0, 1.0, 2.0, 4.0, 1.5, 0.0])


def test_2d_row_drops():
    values = {"x1": np.array([0.0, 50.0, 10.0, 5.0]), "y1": np.array([0.0, 0.0, 10.0, 5.0]),
              "x2": np.array([10.0, 40.0, 20.0, 6.0]), "y2": np.array([10.0, 10.0, 10.0, np.nan]),
              "score": np.full(4, 0.5), "class_id": np.array([0, 1, 2, 3])}
    msg = pc.encode_table(ma.get_msg_types("rosbags"), ma.detections.DET2D_COLUMNS, values, 0.0, "cam")
    out = ma.decode_detections2d(msg)
    assert out.dropped == {"non_finite": 1, "empty_box": 2}
    np.testing.assert_array_equal(out.dets.boxes, [[0.0, 0.0, 10.0, 10.0]])


def _field(msg, name):
    return next(f for f in msg.fields if f.name == name)


@pytest.mark.parametrize("breakage, needle", [
    (lambda m: m.fields.remove(_field(m, "yaw")), "'yaw' is missing"),
    (lambda m: setattr(_field(m, "score"), "datatype", pc.UINT8), "'score' has datatype UINT8"),
    (lambda m: setattr(_field(m, "class_id"), "datatype", pc.FLOAT32), "'class_id' has datatype FLOAT32"),
    (lambda m: setattr(_field(m, "x"), "count", 3), "'x' has count 3"),
    (lambda m: setattr(_field(m, "class_id"), "offset", 42), "exceeds point_step"),
    (lambda m: setattr(m, "data", m.data[:-1]), "data has 131 bytes"),
    (lambda m: setattr(m, "row_step", 100), "row_step 100 < width"),
    (lambda m: setattr(m, "height", 2), "expected row_step*height"),
    (lambda m: m.fields.append(_field(m, "x")), "'x' appears twice"),
])
def test_structural_problems_raise_decode_error(breakage, needle):
    msg = ma.encode_detections3d(make_dets3d(), 1.0, "map", types="rosbags")
    breakage(msg)
    with pytest.raises(ma.DecodeError, match=needle.replace("*", r"\*")):
        ma.decode_detections3d(msg)


def test_decoder_accepts_float64_uint8_padding_and_big_endian():
    types = ma.get_msg_types("rosbags")
    cols = [pc.Column(n, pc.FLOAT64, pc.FLOATS) for n in ("x1", "y1", "x2", "y2", "score")]
    cols.append(pc.Column("class_id", pc.UINT8, pc.INTEGERS))
    values = {"x1": [1.0, 2.0], "y1": [3.0, 4.0], "x2": [5.0, 6.0], "y2": [7.0, 8.0], "score": [0.25, 0.5],
              "class_id": [4, 0]}
    msg = pc.encode_table(types, cols, values, 0.0, "cam")
    out = ma.decode_detections2d(msg)
    np.testing.assert_array_equal(out.dets.boxes, [[1, 3, 5, 7], [2, 4, 6, 8]])
    np.testing.assert_array_equal(out.dets.label, [4, 0])
    # the same two rows as a 2x1 cloud with 3 padding bytes per row, big endian
    fields, step = pc.layout(cols)
    dtype = np.dtype({"names": [f[0] for f in fields], "formats": [">" + pc._NP_CODE[f[2]] for f in fields],
                      "offsets": [f[1] for f in fields], "itemsize": step})
    rows = np.zeros(2, dtype)
    for k, v in values.items():
        rows[k] = v
    padded = b"".join(rows[i:i + 1].tobytes() + b"\x00\x00\x00" for i in range(2))
    msg.height, msg.width, msg.row_step, msg.is_bigendian = 2, 1, step + 3, True
    msg.data = np.frombuffer(padded, np.uint8)
    out = ma.decode_detections2d(msg)
    np.testing.assert_array_equal(out.dets.boxes, [[1, 3, 5, 7], [2, 4, 6, 8]])
    np.testing.assert_array_equal(out.dets.score, [0.25, 0.5])


def test_class_names_settable(restore_classes):
    ma.set_class_names(["car", "truck", "traffic_cone"])
    dets = ma.decode_detections3d(pc.encode_table(
        ma.get_msg_types("rosbags"), ma.detections.DET3D_COLUMNS,
        {**{k: np.ones(3) for k in "x y z w l h yaw vx vy".split()}, "score": np.full(3, 0.5),
         "class_id": np.array([0, 1, 2])}, 0.0, "map"))
    np.testing.assert_array_equal(dets.dets.label, [CLASS_INDEX["car"], CLASS_INDEX["truck"]])
    assert dets.dropped == {"unknown_class": 1}
    msg = ma.encode_detections3d(dets.dets, 0.0, "map", types="rosbags")
    assert np.frombuffer(msg.data.tobytes(), np.int32).reshape(2, 11)[:, 10].tolist() == [0, 1]
    with pytest.raises(ValueError, match="no id in the wire class list"):
        ma.encode_detections3d(make_dets3d(), 0.0, "map", types="rosbags")   # has a pedestrian


def test_class_map_lookups_out_of_range():
    classes = ma.ClassMap(["car", "foo", "pedestrian"])
    ids = np.array([-2 ** 63, -2 ** 40, -1, 0, 1, 2, 3, 2 ** 40, 2 ** 63 - 1])
    assert classes.to_core(ids).tolist() == [-1, -1, -1, CLASS_INDEX["car"], -1, CLASS_INDEX["pedestrian"], -1, -1, -1]
    assert classes.to_core(ids.reshape(9, 1)).shape == (9, 1)
    assert classes.to_wire(np.array([CLASS_INDEX["pedestrian"], CLASS_INDEX["car"]])).tolist() == [2, 0]
    assert classes.to_wire(np.array([], dtype=np.int64)).tolist() == []
    for bad in (CLASS_INDEX["bicycle"], -1, len(CLASS_INDEX)):
        with pytest.raises(ValueError, match=rf"core labels \[{bad}\] have no id"):
            classes.to_wire(np.array([CLASS_INDEX["car"], bad]))


# ------------------------------------------------------------------------------------------------ tracks
@pytest.mark.parametrize("src", BACKENDS)
@pytest.mark.parametrize("dst", BACKENDS)
def test_tracks_roundtrip_exact_to_float32(src, dst):
    tracks = make_tracks()
    msg = ma.encode_tracks(tracks, 42.0, "map", types=src)
    assert [f.name for f in msg.fields] == ["id", "class_id", "score", "x", "y", "z", "qx", "qy", "qz", "qw",
                                            "w", "l", "h", "vx", "vy", "age", "hits", "update_kind"]
    out = ma.decode_tracks(roundtrip(msg, src, dst, PC2))
    t = out.tracks
    assert (out.stamp, out.frame_id, out.dropped) == (42.0, "map", {})
    for name in ("id", "label", "age", "hits", "update_kind"):
        np.testing.assert_array_equal(getattr(t, name), getattr(tracks, name))
    np.testing.assert_array_equal(t.boxes[:, :6], f32(tracks.boxes[:, :6]))
    np.testing.assert_array_equal(t.velocity, f32(tracks.velocity))
    np.testing.assert_array_equal(t.score, f32(tracks.score))
    np.testing.assert_allclose(t.boxes[:, 6], tracks.boxes[:, 6], atol=1e-6)


def test_tracks_id_range():
    bad = make_tracks()
    bad = dataclasses.replace(bad, id=np.array([1, 2, 2 ** 32]))
    with pytest.raises(ValueError, match="uint32"):
        ma.encode_tracks(bad, 0.0, "map", types="rosbags")
    with pytest.raises(ValueError, match="uint32"):
        ma.encode_tracks_cdr(dataclasses.replace(bad, id=np.array([1, -1, 2])), 0.0, "map")


def random_tracks(n, seed):
    rng = np.random.default_rng(seed)
    return Tracks(id=rng.integers(0, 2 ** 32, n), label=rng.integers(0, 7, n), score=rng.random(n),
                  boxes=rng.normal(size=(n, 7)) * [300, 300, 2, 2, 5, 2, 4], velocity=rng.normal(size=(n, 2)) * 10,
                  age=rng.integers(0, 2 ** 31, n), hits=rng.integers(0, 2 ** 31, n),
                  update_kind=rng.integers(-128, 128, n).astype(np.int8))


def test_track_rows_are_the_generic_table_encoding():
    """The tracks' own row packing gives encode_table's bytes (yaw as yaw_to_quat, every column converted)."""
    from msg_adapters.tracks import TRACK_COLUMNS, track_rows
    from msg_adapters.transforms import yaw_to_quat
    for tracks in (make_tracks(), random_tracks(0, 1), random_tracks(200, 2)):
        b, q = tracks.boxes, yaw_to_quat(tracks.boxes[:, 6])
        values = {"id": tracks.id, "class_id": tracks.label, "score": tracks.score,
                  "x": b[:, 0], "y": b[:, 1], "z": b[:, 2], "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2],
                  "qw": q[:, 3], "w": b[:, 3], "l": b[:, 4], "h": b[:, 5], "vx": tracks.velocity[:, 0],
                  "vy": tracks.velocity[:, 1], "age": tracks.age, "hits": tracks.hits,
                  "update_kind": tracks.update_kind}
        assert track_rows(tracks) == pc.table_rows(TRACK_COLUMNS, values)


@pytest.mark.parametrize("frame", ["", "m", "ma", "map", "mapp", "wörld"])
@pytest.mark.parametrize("n", [0, 1, 3, 130])
def test_tracks_cdr_is_the_serialised_message(frame, n):
    """encode_tracks_cdr: rosbags' CDR of encode_tracks' message byte for byte, and rclpy's apart from
    its padding bytes (which rclpy leaves uninitialised); both read it back as that message."""
    tracks = make_tracks() if n == 3 else random_tracks(n, n)
    rclpy_types, bag_types = ma.get_msg_types("rclpy"), ma.get_msg_types("rosbags")
    for stamp in (0.0, STAMP, 1.9999999999, 2 ** 31 - 1.5):
        cdr = ma.encode_tracks_cdr(tracks, stamp, frame)
        assert cdr == bag_types.serialize(ma.encode_tracks(tracks, stamp, frame, bag_types))
        msg = ma.encode_tracks(tracks, stamp, frame, rclpy_types)
        theirs = rclpy_types.serialize(msg)
        assert len(theirs) == len(cdr)
        assert all(cdr[k] == 0 for k in range(len(cdr)) if cdr[k] != theirs[k])
        assert rclpy_types.deserialize(cdr, PC2) == msg
        out = ma.decode_tracks(bag_types.deserialize(cdr, PC2))
        assert (len(out.tracks), out.stamp, out.frame_id) == (n, ma.from_time(msg.header.stamp), frame)


# ----------------------------------------------------------------------------------------------- markers
def subset_tracks(tracks, idx):
    return Tracks(*(getattr(tracks, f)[idx] for f in
                    ("id", "label", "score", "boxes", "velocity", "age", "hits", "update_kind")))


@pytest.mark.parametrize("backend", BACKENDS)
def test_markers_add_delete_and_reset(backend):
    types = ma.get_msg_types(backend)
    tracks = make_tracks()
    state = ma.MarkerPublisherState(types)
    first = state.build(subset_tracks(tracks, [0, 1]), 5.0, "map").markers
    assert [(m.ns, m.id, m.type) for m in first] == [
        ("boxes", 3, CUBE), ("labels", 3, TEXT_VIEW_FACING), ("velocity", 3, ARROW),
        ("boxes", 17, CUBE), ("labels", 17, TEXT_VIEW_FACING), ("velocity", 17, ARROW)]
    cube, text, arrow = first[:3]
    assert (cube.scale.x, cube.scale.y, cube.scale.z) == (4.5, 1.9, 1.6)      # x along heading = l
    assert cube.pose.orientation.z == pytest.approx(np.sin(3.1 / 2))
    assert (cube.color.r, cube.color.g, cube.color.b) == pytest.approx(tuple(PALETTE[2]))
    assert text.text == "car 3 0.80"
    assert text.pose.position.z == pytest.approx(0.9 + 0.8 + 0.8)
    assert [(p.x, p.y) for p in arrow.points] == [(1010.1, 610.8), (1012.1, 609.8)]
    second = state.build(subset_tracks(tracks, [1, 2]), 5.5, "map").markers
    deletes = [(m.ns, m.id) for m in second if m.action == DELETE]
    assert deletes == [("boxes", 3), ("labels", 3), ("velocity", 3)]
    assert sorted({m.id for m in second if m.action == 0}) == [17, 4_000_000_000 % 2 ** 31]
    state.reset()
    third = state.build(Tracks.empty(), 6.0, "map").markers
    assert [m.action for m in third] == [DELETEALL]
    assert state.build(Tracks.empty(), 6.5, "map").markers == []
    again = types.deserialize(types.serialize(types.new("visualization_msgs/msg/MarkerArray", markers=second)),
                              "visualization_msgs/msg/MarkerArray")
    assert [(m.ns, m.id, m.action) for m in again.markers] == [(m.ns, m.id, m.action) for m in second]


# ------------------------------------------------------------------------------------ cameras and poses
def rig():
    return json.loads(RIG.read_text())["images"]


def pose_from(rotation_wxyz, translation):
    m = Quaternion(rotation_wxyz).transformation_matrix
    m[:3, 3] = translation
    return m


@pytest.mark.parametrize("backend", BACKENDS)
def test_camera_info_extrinsics_odometry_roundtrip(backend):
    cam = rig()[1]
    K = np.array(cam["cam_intrinsic"])
    info = roundtrip(ma.encode_camera_info(K, 1600, 900, "CAM_FRONT", types=backend), backend, backend,
                     "sensor_msgs/msg/CameraInfo")
    calib = ma.decode_camera_info(info)
    np.testing.assert_array_equal(calib.K, K)
    assert (calib.width, calib.height, calib.frame_id) == (1600, 900, "CAM_FRONT")
    cam2ego = pose_from(cam["cam2ego_rotation"], cam["cam2ego_translation"])
    tf = roundtrip(ma.encode_extrinsics(cam2ego, "base_link", "CAM_FRONT", types=backend), backend, backend,
                   "geometry_msgs/msg/TransformStamped")
    ext = ma.decode_extrinsics(tf)
    assert (ext.parent_frame, ext.child_frame) == ("base_link", "CAM_FRONT")
    np.testing.assert_allclose(ext.matrix, cam2ego, atol=1e-12)
    ego2global = pose_from(cam["ego2global_rotation"], cam["ego2global_translation"])
    odo = roundtrip(ma.encode_odometry(STAMP, ego2global, "map", "base_link", types=backend), backend, backend,
                    "nav_msgs/msg/Odometry")
    pose = ma.decode_odometry(odo)
    np.testing.assert_allclose(pose.matrix, ego2global, atol=1e-9)
    assert (pose.frame_id, pose.child_frame_id) == ("map", "base_link")
    assert pose.stamp == pytest.approx(STAMP, abs=1e-6)


def test_pose_matrix_is_the_vectorised_formula_bit_for_bit():
    """pose_matrix (float arithmetic) = translation + quat_to_matrix's array path over q / np.linalg.norm(q)."""
    rng = np.random.default_rng(11)
    for _ in range(300):
        t, q = rng.normal(size=3) * 10.0 ** rng.integers(-3, 6), rng.normal(size=4) * 10.0 ** rng.integers(-5, 5)
        want = np.eye(4)
        want[:3, :3] = ma.transforms.quat_to_matrix((q / np.linalg.norm(q))[None])[0]
        want[:3, 3] = t
        got = ma.transforms.pose_matrix(list(t), tuple(q), "x")
        assert got.dtype == np.float64 and got.tobytes() == want.tobytes()
    for bad, needle in (((1, 2), "expected 3 and 4"), ((1, 2, "a"), "not numeric"), ((1, 2, np.inf), "non-finite")):
        with pytest.raises(ma.DecodeError, match=needle):
            ma.transforms.pose_matrix(bad, (0, 0, 0, 1), "x")


def test_calibration_decoders_reject_bad_messages():
    types = ma.get_msg_types("rosbags")
    with pytest.raises(ma.DecodeError, match="uncalibrated"):
        ma.decode_camera_info(types.new("sensor_msgs/msg/CameraInfo", width=1600, height=900))
    with pytest.raises(ma.DecodeError, match="image size"):
        ma.decode_camera_info(ma.encode_camera_info(np.eye(3), 0, 900, "c", types=types))
    tf = ma.encode_extrinsics(np.eye(4), "base_link", "cam", types=types)
    tf.transform.rotation.w = 0.0
    with pytest.raises(ma.DecodeError, match="zero-norm quaternion"):
        ma.decode_extrinsics(tf)
    odo = ma.encode_odometry(0.0, np.eye(4), "map", "base_link", types=types)
    odo.pose.pose.position.x = float("nan")
    with pytest.raises(ma.DecodeError, match="non-finite"):
        ma.decode_odometry(odo)


@pytest.mark.parametrize("frames", [("map", "base_link"), ("", ""), ("wörld", "e"), ("mapp", "ego_12")])
def test_odometry_from_cdr_bytes_is_the_message(frames):
    """decode_odometry of an Odometry's CDR bytes (rclpy's, rosbags' in either byte order) = of the message."""
    rng = np.random.default_rng(len(frames[0]))
    q = rng.normal(size=4)
    pose = np.eye(4)
    pose[:3, :3] = Quaternion(q / np.linalg.norm(q)).rotation_matrix
    pose[:3, 3] = rng.normal(size=3) * 1000
    bag_types = ma.get_msg_types("rosbags")
    for backend in BACKENDS:
        types = ma.get_msg_types(backend)
        msg = ma.encode_odometry(STAMP, pose, *frames, types=types)
        want = ma.decode_odometry(msg)
        blobs = [types.serialize(msg)]
        if backend == "rosbags":
            blobs.append(bytes(types.store.serialize_cdr(msg, msg.__msgtype__, little_endian=False)))
        for blob in blobs:
            got = ma.decode_odometry(blob)
            assert (got.stamp, got.frame_id, got.child_frame_id) == (want.stamp, *frames)
            np.testing.assert_array_equal(got.matrix, want.matrix)
            for cut in (0, 3, 4, 20, len(blob) - 1):
                with pytest.raises(ma.DecodeError):
                    ma.decode_odometry(blob[:cut])
    odo = ma.encode_odometry(0.0, pose, "map", "base_link", types=bag_types)
    odo.pose.pose.orientation.z = float("inf")
    with pytest.raises(ma.DecodeError, match="non-finite"):
        ma.decode_odometry(bag_types.serialize(odo))
    with pytest.raises(ma.DecodeError, match="not a CDR message"):
        ma.decode_odometry(b"\x01\x01" + bag_types.serialize(odo)[2:])


def test_tables_from_cdr_bytes_with_any_padding():
    """A table's CDR bytes decode whatever its padding bytes hold (rclpy leaves them uninitialised), and a
    field list known from an earlier message is not taken for a changed one."""
    bag_types = ma.get_msg_types("rosbags")
    msg = ma.encode_detections3d(make_dets3d(), STAMP, "base_link", bag_types)
    want = ma.decode_detections3d(msg)
    blob = bytearray(bag_types.serialize(msg))
    start = blob.index(b"\x0b\x00\x00\x00\x02\x00\x00\x00x\x00")      # 11 fields, the first "x"
    for k in (start + 10, start + 11, start + 17, start + 18, start + 19):      # name padding, after datatype
        assert blob[k] == 0
        blob[k] = 0xA5
    got = ma.decode_detections3d(bytes(blob))
    np.testing.assert_array_equal(got.dets.boxes, want.dets.boxes)
    np.testing.assert_array_equal(got.dets.label, want.dets.label)
    assert (got.stamp, got.frame_id) == (want.stamp, want.frame_id)
    blob[start + 16] = pc.INT32                                    # x is now an int32: a different layout
    with pytest.raises(ma.DecodeError, match="field 'x' has datatype INT32"):
        ma.decode_detections3d(bytes(blob))


def diagnostic_array(types, sec, nanosec, statuses):
    return types.new("diagnostic_msgs/msg/DiagnosticArray", header=types.new(
        "std_msgs/msg/Header", stamp=types.new("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec)),
        status=[types.new("diagnostic_msgs/msg/DiagnosticStatus",
                          level=bytes([s.level]) if types.backend == "rclpy" else s.level, name=s.name,
                          message=s.message, hardware_id=s.hardware_id,
                          values=[types.new("diagnostic_msgs/msg/KeyValue", key=k, value=v)
                                  for k, v in s.values.items()]) for s in statuses])


def test_diagnostics_cdr_is_the_serialised_message():
    """encode_diagnostics_cdr: rosbags' CDR of the DiagnosticArray byte for byte, rclpy's apart from its
    (uninitialised) padding; rclpy reads it back as that message."""
    from msg_adapters.diagnostics import Status, encode_diagnostics_cdr
    cases = [[], [Status(0, "", "", "", {})],
             [Status(2, "fusion_poly: drops", "3 dropped", "/fusion_poly", {"lidar.decode_error": "3", "a": ""}),
              Status(1, "n", "wörld", "h1", {f"k{i}": "v" * i for i in range(9)}), Status(3, "xyz", "m", "", {})]]
    rclpy_types, bag_types = ma.get_msg_types("rclpy"), ma.get_msg_types("rosbags")
    for statuses in cases:
        for sec, nanosec in ((0, 0), (1531883530, 412470000), (-5, 999_999_999)):
            cdr = encode_diagnostics_cdr(sec, nanosec, statuses)
            assert cdr == bag_types.serialize(diagnostic_array(bag_types, sec, nanosec, statuses))
            msg = diagnostic_array(rclpy_types, sec, nanosec, statuses)
            theirs = rclpy_types.serialize(msg)
            assert len(theirs) == len(cdr)
            assert all(cdr[k] == 0 for k in range(len(cdr)) if cdr[k] != theirs[k])
            assert rclpy_types.deserialize(cdr, "diagnostic_msgs/msg/DiagnosticArray") == msg


# ------------------------------------------------------------------------------------------- vision_msgs
def test_vision_msgs_tracks_and_detections(vision_types):
    tracks = make_tracks()
    msg = ma.encode_tracks_detection3d_array(tracks, 3.0, "map", types=vision_types)
    msg = vision_types.deserialize(vision_types.serialize(msg), "vision_msgs/msg/Detection3DArray")
    assert [d.id for d in msg.detections] == ["3", "17", "4000000000"]
    assert msg.detections[0].bbox.size.x == 4.5 and msg.detections[0].results[0].hypothesis.class_id == "car"
    out = ma.decode_detections3d(msg)                      # dispatches on the message shape
    np.testing.assert_allclose(out.dets.boxes, tracks.boxes, atol=1e-12)
    np.testing.assert_array_equal(out.dets.label, tracks.label)
    np.testing.assert_array_equal(out.dets.velocity, np.zeros((3, 2)))
    msg.detections[1].results = []
    msg.detections[2].results[0].hypothesis.class_id = "traffic_cone"
    out = ma.decode_detection3d_array(msg)
    assert out.dropped == {"no_hypothesis": 1, "unknown_class": 1} and len(out.dets) == 1


def test_vision_msgs_2d_roundtrip(vision_types):
    dets = Detections2D([[10.0, 20.0, 30.0, 60.0]], [0.6], [CLASS_INDEX["motorcycle"]])
    msg = ma.encode_detection2d_array(dets, 2.0, "CAM_BACK", types=vision_types)
    msg = vision_types.deserialize(vision_types.serialize(msg), "vision_msgs/msg/Detection2DArray")
    assert (msg.detections[0].bbox.center.position.x, msg.detections[0].bbox.size_y) == (20.0, 40.0)
    out = ma.decode_detections2d(msg)
    np.testing.assert_array_equal(out.dets.boxes, dets.boxes)
    assert (out.frame_id, out.stamp, out.dets.label.tolist()) == ("CAM_BACK", 2.0, [CLASS_INDEX["motorcycle"]])


def test_vision_msgs_availability(vision_types):
    assert ma.has_vision_msgs(vision_types)
    assert not ma.has_vision_msgs(ma.RosbagsTypes())
    try:
        import vision_msgs.msg  # noqa: F401
        importable = True
    except ImportError:
        importable = False
    assert ma.has_vision_msgs("rclpy") == importable


def test_backend_resolution_from_classes_and_instances():
    from sensor_msgs.msg import PointCloud2
    rosbags_cls = ma.get_msg_types("rosbags").get(PC2)
    assert ma.resolve_types(PointCloud2).backend == "rclpy"
    assert ma.resolve_types(PointCloud2()).backend == "rclpy"
    assert ma.resolve_types(rosbags_cls).backend == "rosbags"
    assert ma.type_name(PointCloud2()) == PC2 == ma.type_name(rosbags_cls)
    with pytest.raises(TypeError):
        ma.resolve_types(3.0)
