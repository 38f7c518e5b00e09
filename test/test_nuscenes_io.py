"""nuScenes readers and writers: hand-written files of each format (good and malformed) and the table reader."""
import json

import numpy as np
import pytest

from fusion_poly_ros.core.types import CLASS_INDEX, Detections2D, Detections3D, Tracks
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.nuscenes import formats as F
from fusion_poly_ros.nuscenes.geometry import invert_rigid, pose_matrix, quaternion_yaw, yaw_quaternion
from fusion_poly_ros.nuscenes import splits
from fusion_poly_ros.nuscenes.splits import split_scene_names
from fusion_poly_ros.nuscenes.tables import load_tables

TOK_A, TOK_B = "a" * 32, "b" * 32
SD = {cam: f"{i}" * 32 for i, cam in enumerate(("CAM_FRONT", "CAM_BACK"), start=1)}
SD_MID = "9" * 32


def write(tmp_path, name, data):
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def box3d(name="car", **over):
    box = {"sample_token": TOK_A, "translation": [10.0, 20.0, 1.0], "size": [1.9, 4.5, 1.6],
           "rotation": [np.cos(0.25), 0.0, 0.0, np.sin(0.25)], "velocity": [3.0, -1.0],
           "detection_name": name, "detection_score": 0.8, "attribute_name": ""}
    box.update(over)
    return box


def expect_error(path, *fragments, call):
    with pytest.raises(UserError) as info:
        call(path)
    message = str(info.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, message
    return message


# ------------------------------------------------------------------------------------------- geometry
def test_quaternion_yaw_follows_the_reference_convention():
    yaws = np.array([0.3, -2.0, np.pi, -np.pi / 2, 0.0])
    q = yaw_quaternion(yaws)
    np.testing.assert_allclose(quaternion_yaw(q), [0.3, -2.0, np.pi, -np.pi / 2, 0.0], atol=1e-12)
    np.testing.assert_allclose(quaternion_yaw(-q), quaternion_yaw(q), atol=1e-12)     # same rotation
    np.testing.assert_allclose(quaternion_yaw(3.0 * q), quaternion_yaw(q), atol=1e-12)  # not normalised


def test_pose_matrix_and_inverse():
    T = pose_matrix([1.0, 2.0, 3.0], yaw_quaternion(np.pi / 2))
    np.testing.assert_allclose(T @ [1.0, 0.0, 0.0, 1.0], [1.0, 3.0, 3.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(invert_rigid(T) @ T, np.eye(4), atol=1e-12)


# ------------------------------------------------------------------------------------------ 3D loader
def test_detections_3d_loads_boxes_in_the_global_frame(tmp_path):
    path = write(tmp_path, "det.json", {"meta": {"use_lidar": True}, "results": {
        TOK_A: [box3d(), box3d("pedestrian", detection_score=0.4, rotation=[0.0, 0.0, 0.0, 1.0]),
                box3d("barrier"), box3d("traffic_cone")],
        TOK_B: []}})
    loaded = F.load_detections_3d(path)
    dets = loaded.by_sample[TOK_A]
    assert len(dets) == 2 and len(loaded.by_sample[TOK_B]) == 0
    np.testing.assert_allclose(dets.boxes[0], [10, 20, 1, 1.9, 4.5, 1.6, 0.5])
    np.testing.assert_allclose(dets.boxes[1, 6], np.pi)
    np.testing.assert_allclose(dets.velocity, [[3, -1], [3, -1]])
    np.testing.assert_allclose(dets.score, [0.8, 0.4])
    assert dets.label.tolist() == [CLASS_INDEX["car"], CLASS_INDEX["pedestrian"]]
    assert loaded.dropped == {"barrier": 1, "traffic_cone": 1}
    assert loaded.meta == {"use_lidar": True}


@pytest.mark.parametrize("box, fragments", [
    ({k: v for k, v in box3d().items() if k != "translation"}, ["results['" + TOK_A + "'][1].translation",
                                                               "missing field"]),
    (box3d(size="1.9,4.5,1.6"), [".size", "expected a list of 3 numbers"]),
    (box3d(rotation=[1.0, 0.0, 0.0]), [".rotation", "list of 4 numbers"]),
    (box3d(detection_score="0.8"), [".detection_score", "expected a number"]),
    (box3d(velocity=[0.0]), [".velocity", "list of 2 numbers"]),
    (box3d(velocity=None), [".velocity", "got None"]),
    (box3d("spaceship"), [".detection_name", "unknown class 'spaceship'"]),
    ({k: v for k, v in box3d().items() if k != "detection_name"}, [".detection_name", "missing field"]),
    ("not a box", ["results['" + TOK_A + "'][1]", "expected a box object"]),
])
def test_detections_3d_errors_name_the_file_and_field(tmp_path, box, fragments):
    path = write(tmp_path, "bad.json", {"results": {TOK_A: [box3d(), box]}})
    expect_error(path, *fragments, call=F.load_detections_3d)


def test_detections_3d_file_level_errors(tmp_path):
    expect_error(write(tmp_path, "a.json", {"meta": {}}), "results", "missing field", call=F.load_detections_3d)
    expect_error(write(tmp_path, "b.json", {"results": []}), "results", "sample token", call=F.load_detections_3d)
    expect_error(write(tmp_path, "c.json", {"results": {TOK_A: {}}}), f"results['{TOK_A}']", "list of boxes",
                 call=F.load_detections_3d)
    broken = tmp_path / "d.json"
    broken.write_text("{not json")
    expect_error(broken, "not valid JSON", call=F.load_detections_3d)
    expect_error(tmp_path / "missing.json", "file not found", call=F.load_detections_3d)


# ------------------------------------------------------------------------------------------ 2D loaders
def fusion_poly_file():
    return {
        TOK_A: {"CAM_FRONT": [[10, 20, 110, 220, 0.9, 2], [0, 0, 50, 60, 0.3, 4.0]], "CAM_BACK": []},
        TOK_B + "_mid": {"CAM_FRONT": {"np_boxes": [[12, 22, 112, 222, 0.8, 2]], "sample_data_token": SD_MID}},
        TOK_B: {"CAM_FRONT": [[1, 2, 3, 4, 0.5, 6]]},
    }


def camera_tokens():
    keyframe = {TOK_A: dict(SD), TOK_B: {"CAM_FRONT": "f" * 32, "CAM_BACK": "e" * 32}}
    channel = {tok: cam for cams in keyframe.values() for cam, tok in cams.items()}
    channel[SD_MID] = "CAM_FRONT"
    return F.CameraTokens(keyframe=keyframe, channel=channel)


def test_fusion_poly_2d_keeps_stream_order_and_resolves_tokens(tmp_path):
    path = write(tmp_path, "d2.json", fusion_poly_file())
    loaded = F.load_detections_2d(path, cameras=camera_tokens())
    assert loaded.fmt == F.FUSION_POLY and loaded.dropped == {}
    keys = [(f.key, f.camera, f.is_key_frame, f.sample_token, f.sample_data_token) for f in loaded.frames]
    assert keys == [(TOK_A, "CAM_FRONT", True, TOK_A, SD["CAM_FRONT"]), (TOK_A, "CAM_BACK", True, TOK_A, SD["CAM_BACK"]),
                    (TOK_B + "_mid", "CAM_FRONT", False, TOK_B, SD_MID), (TOK_B, "CAM_FRONT", True, TOK_B, "f" * 32)]
    first = loaded.frames[0].dets
    np.testing.assert_allclose(first.boxes, [[10, 20, 110, 220], [0, 0, 50, 60]])
    np.testing.assert_allclose(first.score, [0.9, 0.3])
    assert first.label.tolist() == [2, 4]
    assert len(loaded.frames[1].dets) == 0


def test_fusion_poly_2d_without_tables_leaves_keyframe_tokens_empty(tmp_path):
    loaded = F.load_detections_2d(write(tmp_path, "d2.json", fusion_poly_file()))
    assert [f.sample_data_token for f in loaded.frames] == ["", "", SD_MID, ""]


def test_fusion_poly_2d_counts_frames_unknown_to_the_tables(tmp_path):
    data = fusion_poly_file()
    data["c" * 32] = {"CAM_FRONT": [[1, 2, 3, 4, 0.5, 0]]}
    data["d" * 32 + "_mid"] = {"CAM_BACK": {"np_boxes": [], "sample_data_token": "7" * 32}}
    loaded = F.load_detections_2d(write(tmp_path, "d2.json", data), cameras=camera_tokens())
    assert len(loaded.frames) == 4
    assert loaded.dropped == {"unknown_sample": 1, "unknown_sample_data": 1}


@pytest.mark.parametrize("edit, fragments", [
    (lambda d: d[TOK_A]["CAM_FRONT"].append([1, 2, 3, 4, 0.5, 7]), [f"['{TOK_A}']['CAM_FRONT'][2][5]",
                                                                   "unknown class label 7"]),
    (lambda d: d[TOK_A]["CAM_FRONT"].append([1, 2, 3, 4, 0.5, 1.5]), ["[2][5]", "unknown class label 1.5"]),
    (lambda d: d[TOK_A]["CAM_FRONT"].append([1, 2, 3, 4, 0.5]), ["['CAM_FRONT'][2]", "list of 6 numbers"]),
    (lambda d: d[TOK_A]["CAM_FRONT"].append([1, "2", 3, 4, 0.5, 1]), ["['CAM_FRONT'][2]", "list of 6 numbers"]),
    (lambda d: d[TOK_A].update(CAM_TOP=[]), [f"['{TOK_A}']['CAM_TOP']", "unknown camera"]),
    (lambda d: d[TOK_B + "_mid"]["CAM_FRONT"].pop("sample_data_token"),
     [f"['{TOK_B}_mid']['CAM_FRONT'].sample_data_token", "missing field"]),
    (lambda d: d[TOK_B + "_mid"]["CAM_FRONT"].pop("np_boxes"), [".np_boxes", "missing field"]),
    (lambda d: d[TOK_B + "_mid"].update(CAM_BACK=[[1, 2, 3, 4, 0.5, 1]]), ["['CAM_BACK']", "a mid frame needs"]),
    (lambda d: d[TOK_B + "_mid"]["CAM_FRONT"].update(np_boxes={}), [".np_boxes", "expected a list of boxes"]),
    (lambda d: d.update({TOK_B: [1, 2]}), [f"['{TOK_B}']", "keyed by camera name"]),
    (lambda d: d[TOK_B + "_mid"].update(CAM_BACK={"np_boxes": [], "sample_data_token": SD_MID}),
     ["['CAM_BACK'].sample_data_token", "an image of CAM_FRONT, not CAM_BACK"]),
])
def test_fusion_poly_2d_errors_name_the_file_and_field(tmp_path, edit, fragments):
    data = fusion_poly_file()
    edit(data)
    path = write(tmp_path, "bad2d.json", data)
    expect_error(path, *fragments, call=lambda p: F.load_detections_2d(p, cameras=camera_tokens()))


def eagermot_file():
    return {TOK_A: {SD["CAM_FRONT"]: {"0": [[10, 20, 110, 220, 0.9]], "7": [[5, 5, 25, 85, 0.6], [1, 1, 9, 9, 0.2]],
                                      "8": [[0, 0, 5, 5, 0.4]]},
                    SD["CAM_BACK"]: {}}}


def test_eagermot_2d_maps_mmdet_ids_and_counts_untracked_classes(tmp_path):
    path = write(tmp_path, "scene-0001.json", eagermot_file())
    loaded = F.load_detections_2d(path, cameras=camera_tokens())
    assert loaded.fmt == F.EAGERMOT
    assert loaded.dropped == {"traffic_cone": 1}
    front, back = loaded.frames
    assert (front.camera, front.is_key_frame, front.sample_data_token, front.key) == \
        ("CAM_FRONT", True, SD["CAM_FRONT"], TOK_A)
    assert front.dets.label.tolist() == [CLASS_INDEX["car"]] + [CLASS_INDEX["pedestrian"]] * 2
    np.testing.assert_allclose(front.dets.score, [0.9, 0.6, 0.2])
    assert back.camera == "CAM_BACK" and len(back.dets) == 0


def test_eagermot_mmdet_mapping_matches_the_reference():
    names = {0: "car", 1: "truck", 2: "trailer", 3: "bus", 5: "bicycle", 6: "motorcycle", 7: "pedestrian"}
    assert {m: F.CLASSES[c] for m, c in F.MMDET_TO_CLASS.items()} == names
    assert set(F.MMDET_DROPPED) == {4, 8, 9}


def test_eagermot_directory_of_scene_files(tmp_path):
    (tmp_path / "dets").mkdir()
    write(tmp_path / "dets", "scene-0001.json", eagermot_file())
    write(tmp_path / "dets", "scene-0002.json", {TOK_B: {"f" * 32: {"3": [[1, 1, 50, 40, 0.7]]}}})
    loaded = F.load_detections_2d(tmp_path / "dets", cameras=camera_tokens())
    assert [f.sample_token for f in loaded.frames] == [TOK_A, TOK_A, TOK_B]
    assert loaded.frames[2].dets.label.tolist() == [CLASS_INDEX["bus"]]


def test_eagermot_needs_tables_and_rejects_unknown_ids(tmp_path):
    path = write(tmp_path, "e.json", eagermot_file())
    expect_error(path, "names no cameras", call=F.load_detections_2d)
    data = eagermot_file()
    data[TOK_A][SD["CAM_FRONT"]]["12"] = []
    bad = write(tmp_path, "e2.json", data)
    expect_error(bad, f"['{SD['CAM_FRONT']}']['12']", "unknown mmdet nuImages class id 12",
                 call=lambda p: F.load_detections_2d(p, cameras=camera_tokens()))
    data = eagermot_file()
    data[TOK_A][SD["CAM_FRONT"]]["0"] = [[1, 2, 3, 4]]
    short = write(tmp_path, "e3.json", data)
    expect_error(short, "['0'][0]", "list of 5 numbers",
                 call=lambda p: F.load_detections_2d(p, cameras=camera_tokens()))


def test_eagermot_counts_images_unknown_to_the_tables(tmp_path):
    data = eagermot_file()
    data[TOK_A]["5" * 32] = {"0": [[1, 2, 3, 4, 0.5]]}
    loaded = F.load_detections_2d(write(tmp_path, "e.json", data), cameras=camera_tokens())
    assert len(loaded.frames) == 2 and loaded.dropped["unknown_sample_data"] == 1


def test_format_detection_and_explicit_format(tmp_path):
    assert F.detect_2d_format(fusion_poly_file()) == F.FUSION_POLY
    assert F.detect_2d_format(eagermot_file()) == F.EAGERMOT
    path = write(tmp_path, "e.json", eagermot_file())
    with pytest.raises(UserError, match="unknown 2D detection format"):
        F.load_detections_2d(path, fmt="coco")
    # forcing the wrong layout gives a field error, not a crash
    expect_error(path, "unknown camera", call=lambda p: F.load_detections_2d(p, fmt=F.FUSION_POLY))


# ------------------------------------------------------------------------------------------- writers
def test_2d_writers_round_trip(tmp_path):
    frames = F.load_detections_2d(write(tmp_path, "in.json", fusion_poly_file()), cameras=camera_tokens()).frames
    F.write_fusion_poly_2d(tmp_path / "fp.json", frames)
    assert json.loads((tmp_path / "fp.json").read_text()) == fusion_poly_file()
    again = F.load_detections_2d(tmp_path / "fp.json", cameras=camera_tokens()).frames
    assert [(f.key, f.camera, f.sample_data_token) for f in again] == \
        [(f.key, f.camera, f.sample_data_token) for f in frames]
    F.write_eagermot_2d(tmp_path / "em.json", [f for f in frames if f.is_key_frame])
    em = F.load_detections_2d(tmp_path / "em.json", cameras=camera_tokens()).frames
    for a, b in zip(em, [f for f in frames if f.is_key_frame]):
        assert (a.camera, a.sample_data_token) == (b.camera, b.sample_data_token)
        order_a, order_b = np.lexsort(a.dets.boxes.T), np.lexsort(b.dets.boxes.T)
        np.testing.assert_allclose(a.dets.boxes[order_a], b.dets.boxes[order_b])
        assert a.dets.label[order_a].tolist() == b.dets.label[order_b].tolist()


def test_fusion_poly_writer_requires_mid_frame_tokens(tmp_path):
    frame = F.Frame2D(TOK_B + "_mid", TOK_B, False, "CAM_FRONT", "", Detections2D.empty())
    with pytest.raises(ValueError, match="no camera sample_data token"):
        F.write_fusion_poly_2d(tmp_path / "x.json", [frame])


def test_tracking_submission_sorted_capped_and_complete(tmp_path):
    n = 503
    boxes = np.zeros((n, 7))
    boxes[:, 0] = np.arange(n)
    boxes[:, 3:6] = [2.0, 4.0, 1.5]
    boxes[:, 6] = 0.7
    score = np.linspace(0.0, 1.0, n)[::-1].copy()
    score[1] = score[0]   # tie: original order kept
    tracks = Tracks(np.arange(n) + 100, np.full(n, CLASS_INDEX["truck"]), score, boxes, np.ones((n, 2)),
                    np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int8))
    path = tmp_path / "track.json"
    F.write_tracking_submission(path, {TOK_A: tracks}, sample_tokens=[TOK_A, TOK_B])
    data = json.loads(path.read_text())
    assert data["meta"] == F.DEFAULT_META
    assert data["results"][TOK_B] == []
    rows = data["results"][TOK_A]
    assert len(rows) == 500
    assert [r["tracking_id"] for r in rows[:3]] == ["100", "101", "102"]
    assert all(a["tracking_score"] >= b["tracking_score"] for a, b in zip(rows, rows[1:]))
    first = rows[0]
    assert first["tracking_name"] == "truck" and first["sample_token"] == TOK_A
    assert first["size"] == [2.0, 4.0, 1.5] and first["velocity"] == [1.0, 1.0]
    np.testing.assert_allclose(quaternion_yaw([first["rotation"]]), [0.7])


def test_detection_records_round_trip(tmp_path):
    dets = Detections3D([[1, 2, 3, 0.6, 1.7, 1.3, -2.5], [4, 5, 6, 2, 5, 1.7, 3.0]], [[0.1, 0.2], [0, 0]],
                        [0.9, 0.1], [CLASS_INDEX["bicycle"], CLASS_INDEX["car"]])
    F.write_submission(tmp_path / "d.json", {TOK_A: F.detection_records(TOK_A, dets, ["cycle.with_rider", ""])})
    back = F.load_detections_3d(tmp_path / "d.json").by_sample[TOK_A]
    np.testing.assert_allclose(back.boxes, dets.boxes)
    np.testing.assert_allclose(back.velocity, dets.velocity)
    assert back.label.tolist() == dets.label.tolist()
    with pytest.raises(ValueError, match="at most 500"):
        F.write_submission(tmp_path / "big.json", {TOK_A: [{}] * 501})


# ------------------------------------------------------------------------------------------- tables
@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    from fusion_poly_ros.nuscenes.synth import generate
    root = tmp_path_factory.mktemp("synth_io")
    generate(root, scenes=1, seed=11)
    return root


def test_tables_agree_with_the_devkit(synth_root):
    from nuscenes.nuscenes import NuScenes
    nusc = NuScenes(version="v1.0-trainval", dataroot=str(synth_root), verbose=False)
    tables = load_tables(synth_root, "v1.0-trainval", "val", with_gt=True)
    assert [s.name for s in tables.scenes] == [nusc.scene[0]["name"]]
    assert len(tables.missing_scenes) == 149
    scene = tables.scenes[0]
    samples = [s for s in nusc.sample]
    assert [k.token for k in scene.keyframes] == [s["token"] for s in sorted(samples, key=lambda s: s["timestamp"])]
    for kf in scene.keyframes[:5]:
        rec = nusc.get("sample", kf.token)
        lidar = nusc.get("sample_data", rec["data"]["LIDAR_TOP"])
        assert kf.timestamp == lidar["timestamp"] and kf.lidar_token == lidar["token"]
        np.testing.assert_allclose(kf.ego_pose.translation, nusc.get("ego_pose", lidar["ego_pose_token"])["translation"])
        assert dict(kf.cameras) == {c: t for c, t in rec["data"].items() if c.startswith("CAM_")}
    for cam, frames in scene.cameras.items():
        expected = sorted((sd for sd in nusc.sample_data if sd["channel"] == cam), key=lambda sd: sd["timestamp"])
        assert [f.token for f in frames] == [sd["token"] for sd in expected]
    frame = scene.cameras["CAM_BACK_LEFT"][7]
    sd = nusc.get("sample_data", frame.token)
    cs, pose = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"]), nusc.get("ego_pose", sd["ego_pose_token"])
    cam_to_world = pose_matrix(pose["translation"], pose["rotation"]) @ pose_matrix(cs["translation"], cs["rotation"])
    np.testing.assert_allclose(frame.world_to_cam() @ cam_to_world, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(frame.intrinsic, cs["camera_intrinsic"])
    assert (frame.width, frame.height, frame.is_key_frame) == (1600, 900, sd["is_key_frame"])
    assert tables.camera_frame(frame.token) is frame
    # ground truth: boxes and the devkit's velocity estimate
    kf = scene.keyframes[12]
    gt = tables.ground_truth[kf.token]
    assert len(gt) == len(nusc.get("sample", kf.token)["anns"])
    for i, ann_token in enumerate(gt.annotation_tokens[:6]):
        ann = nusc.get("sample_annotation", ann_token)
        np.testing.assert_allclose(gt.boxes[i, :3], ann["translation"])
        np.testing.assert_allclose(gt.velocity[i], nusc.box_velocity(ann_token)[:2], rtol=1e-6)
        assert gt.instance_tokens[i] == ann["instance_token"]
        assert gt.num_lidar_pts[i] == ann["num_lidar_pts"] and gt.visibility[i] == int(ann["visibility_token"])


def test_tables_camera_tokens_resolve_the_synthetic_2d_file(synth_root):
    tables = load_tables(synth_root, "v1.0-trainval", "val")
    loaded = F.load_detections_2d(synth_root / "detections_2d.json", cameras=tables.camera_tokens())
    assert loaded.dropped == {} and all(f.sample_data_token for f in loaded.frames)
    assert all(tables.camera_frame(f.sample_data_token).camera == f.camera for f in loaded.frames)
    assert tables.ground_truth == {}


def test_tables_errors(tmp_path, synth_root, monkeypatch):
    with pytest.raises(UserError, match="table directory not found"):
        load_tables(tmp_path, "v1.0-trainval")
    with pytest.raises(UserError, match="does not belong to version"):
        load_tables(synth_root, "v1.0-trainval", "mini_val")
    with pytest.raises(UserError, match="unknown nuScenes split"):
        split_scene_names("holdout", "v1.0-trainval")
    broken = tmp_path / "v1.0-trainval"
    broken.mkdir()
    for name in ("scene", "sample"):
        (broken / f"{name}.json").write_text((synth_root / "v1.0-trainval" / f"{name}.json").read_text())
    with pytest.raises(UserError, match=r"sensor\.json: nuScenes table not found"):
        load_tables(tmp_path, "v1.0-trainval", None)
    monkeypatch.setattr(splits.importlib.util, "find_spec", lambda name: None)
    splits._split_lists.cache_clear()
    try:
        with pytest.raises(UserError, match="need nuscenes-devkit"):
            split_scene_names("val", "v1.0-trainval")
    finally:
        splits._split_lists.cache_clear()


def test_split_lists_equal_the_devkits():
    from nuscenes.utils.splits import create_splits_scenes
    devkit = create_splits_scenes(verbose=False)
    for split, version in (("train", "v1.0-trainval"), ("val", "v1.0-trainval"), ("test", "v1.0-test"),
                           ("train_detect", "v1.0-trainval"), ("mini_val", "v1.0-mini")):
        assert split_scene_names(split, version) == list(devkit[split])
    assert len(split_scene_names("val", "v1.0-trainval")) == 150


def test_tables_all_scenes_without_a_split(synth_root):
    tables = load_tables(synth_root, "v1.0-trainval", split=None)
    assert len(tables.scenes) == 1 and tables.missing_scenes == ()
    assert len(tables.sample_tokens()) == len(tables.scenes[0].keyframes)
