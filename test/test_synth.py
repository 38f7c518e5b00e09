"""Synthetic nuScenes dataset: determinism, devkit compatibility, evaluation, timing and content invariants."""
import filecmp
import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest

from fusion_poly_ros.core.projection import project_boxes
from fusion_poly_ros.core.types import CAMERAS, CLASS_INDEX, CLASSES
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.nuscenes.formats import MID_SUFFIX, load_detections_2d, load_detections_3d
from fusion_poly_ros.nuscenes.synth import DETECTIONS_2D, DETECTIONS_2D_12HZ, DETECTIONS_3D, VERSION, generate
from fusion_poly_ros.nuscenes.tables import load_tables

SEED = 5


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    generate(out, scenes=2, seed=SEED)
    return out


@pytest.fixture(scope="module")
def tables(root):
    return load_tables(root, VERSION, "val", with_gt=True)


@pytest.fixture(scope="module")
def rows(root):
    return {name: json.loads((root / VERSION / f"{name}.json").read_text())
            for name in ("sample_annotation", "instance", "category", "sample_data", "scene")}


def all_files(root):
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())


def test_same_seed_gives_identical_files(root, tmp_path):
    generate(tmp_path / "again", scenes=2, seed=SEED)
    files = all_files(root)
    assert files == all_files(tmp_path / "again")
    assert len(files) == 16                       # 13 tables, the map PNG, 2 detection files
    match, mismatch, errors = filecmp.cmpfiles(root, tmp_path / "again", [str(f) for f in files], shallow=False)
    assert mismatch == [] and errors == []
    generate(tmp_path / "other", scenes=1, seed=SEED + 1)
    assert (tmp_path / "other" / DETECTIONS_3D).read_bytes() != (root / DETECTIONS_3D).read_bytes()


def test_scene_count_is_checked(tmp_path):
    for bad in (0, 151):
        with pytest.raises(UserError, match="between 1 and 150"):
            generate(tmp_path, scenes=bad)


def test_refuses_to_overwrite_real_tables(tmp_path):
    (tmp_path / VERSION).mkdir()
    (tmp_path / VERSION / "log.json").write_text(json.dumps([{"token": "x", "vehicle": "n015"}]))
    with pytest.raises(UserError, match="refusing to overwrite"):
        generate(tmp_path, scenes=1)
    assert json.loads((tmp_path / VERSION / "log.json").read_text())[0]["vehicle"] == "n015"
    (tmp_path / "file").write_text("")
    with pytest.raises(UserError, match="not a directory"):
        generate(tmp_path / "file", scenes=1)


def test_devkit_loads_and_tracking_eval_scores_ground_truth_perfectly(root, tmp_path):
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.tracking.evaluate import TrackingEval
    from nuscenes.nuscenes import NuScenes
    from nuscenes.utils.splits import val

    nusc = NuScenes(version="v1.0-trainval", dataroot=str(root), verbose=False)
    assert [s["name"] for s in nusc.scene] == val[:2]
    assert all(set(s["data"]) == set(CAMERAS) | {"LIDAR_TOP"} for s in nusc.sample)
    results, scores = defaultdict(list), {}
    rng = np.random.default_rng(0)
    names = {f"vehicle.{c}" for c in ("bicycle", "car", "motorcycle", "trailer", "truck")}
    for sample in nusc.sample:
        results[sample["token"]] = []
        for token in sample["anns"]:
            ann = nusc.get("sample_annotation", token)
            if ann["num_lidar_pts"] == 0:
                continue
            name = ann["category_name"].split(".")[1] if ann["category_name"] in names | {"vehicle.bus.rigid"} \
                else "pedestrian"
            score = scores.setdefault(ann["instance_token"], float(rng.uniform(0.2, 1.0)))
            results[sample["token"]].append({
                "sample_token": sample["token"], "translation": ann["translation"], "size": ann["size"],
                "rotation": ann["rotation"], "velocity": [0.0, 0.0], "tracking_id": ann["instance_token"],
                "tracking_name": name, "tracking_score": score})
    path = tmp_path / "gt_tracks.json"
    path.write_text(json.dumps({"meta": {"use_camera": False, "use_lidar": True, "use_radar": False,
                                         "use_map": False, "use_external": False}, "results": results}))
    evaluation = TrackingEval(config_factory("tracking_nips_2019"), str(path), "val", str(tmp_path / "eval"),
                              "v1.0-trainval", str(root), verbose=False)
    metrics = evaluation.main(render_curves=False)
    assert metrics["amota"] > 0.99 and metrics["ids"] == 0
    assert all(not np.isnan(v) for v in metrics["label_metrics"]["amota"].values())   # every class has GT


def test_timestamps_and_ordering(tables):
    for scene in tables.scenes:
        lidar = np.array([k.timestamp for k in scene.keyframes])
        gaps = np.diff(lidar) * 1e-6
        assert 38 <= len(lidar) <= 42 and gaps.min() >= 0.44 and gaps.max() <= 0.56
        for cam in CAMERAS:
            frames = scene.cameras[cam]
            stamps = np.array([f.timestamp for f in frames])
            assert (np.diff(stamps) > 0).all()
            assert 0.07 < np.median(np.diff(stamps)) * 1e-6 < 0.095            # about 12 Hz
            key = [f for f in frames if f.is_key_frame]
            assert [f.token for f in key] == [k.cameras[cam] for k in scene.keyframes]
            assert np.abs(np.array([f.timestamp for f in key]) - lidar).max() < 40_000
            kf_of = {k.token: k.index for k in scene.keyframes}
            for f in frames:   # a non-keyframe image belongs to the next keyframe
                k = kf_of[f.sample_token]
                assert f.timestamp <= tables.camera_frame(scene.keyframes[k].cameras[cam]).timestamp
                assert k == 0 or f.timestamp > tables.camera_frame(scene.keyframes[k - 1].cameras[cam]).timestamp


def test_2d_stream_order_and_mid_frames(root, tables):
    loaded = load_detections_2d(root / DETECTIONS_2D, cameras=tables.camera_tokens())
    keys = list(dict.fromkeys(f.key for f in loaded.frames))
    expected = []
    for scene in tables.scenes:
        for k, kf in enumerate(scene.keyframes):
            expected += ([kf.token + MID_SUFFIX] if k else []) + [kf.token]
    assert keys == expected
    assert list(json.loads((root / DETECTIONS_2D).read_text())) == expected        # file key order
    assert set(Counter((f.key, f.camera) for f in loaded.frames).values()) == {1}
    for f in loaded.frames:
        frame = tables.camera_frame(f.sample_data_token)
        kf = tables.keyframe(f.sample_token)
        if f.is_key_frame:
            assert frame.token == kf.cameras[f.camera]
            continue
        scene = tables.scene_of(f.sample_token)
        prev = scene.keyframes[kf.index - 1]
        assert not frame.is_key_frame and frame.sample_token == kf.token
        assert prev.timestamp < frame.timestamp < kf.timestamp
        target = prev.timestamp + 0.5 * (kf.timestamp - prev.timestamp)
        between = [g for g in scene.cameras[f.camera]
                   if not g.is_key_frame and g.sample_token == kf.token]
        assert frame.token == min(between, key=lambda g: abs(g.timestamp - target)).token
    assert Counter(f.camera for f in loaded.frames) == {c: len(expected) for c in CAMERAS}


def test_ground_truth_content(rows, tables):
    names = {c["token"]: c["name"] for c in rows["category"]}
    assert set(names.values()) == {"vehicle.bicycle", "vehicle.bus.rigid", "vehicle.car", "vehicle.motorcycle",
                                   "human.pedestrian.adult", "vehicle.trailer", "vehicle.truck"}
    anns = {a["token"]: a for a in rows["sample_annotation"]}
    for inst in rows["instance"]:
        chain, tok = [], inst["first_annotation_token"]
        while tok:
            chain.append(anns[tok])
            tok = anns[tok]["next"]
        assert chain[-1]["token"] == inst["last_annotation_token"] and len(chain) == inst["nbr_annotations"]
        assert chain[0]["prev"] == "" and all(a["instance_token"] == inst["token"] for a in chain)
        assert all(b["prev"] == a["token"] for a, b in zip(chain, chain[1:]))
    per_scene_classes = defaultdict(set)
    near, far = [], []
    for scene in tables.scenes:
        for kf in scene.keyframes:
            gt = tables.ground_truth[kf.token]
            dist = np.hypot(*(gt.boxes[:, :2] - kf.ego_pose.translation[:2]).T)
            per_scene_classes[scene.name].update(gt.label[gt.num_lidar_pts > 0].tolist())
            near += gt.num_lidar_pts[dist < 20].tolist()
            far += gt.num_lidar_pts[dist > 40].tolist()
            assert set(gt.visibility.tolist()) <= {1, 2, 3, 4}
            assert (gt.num_lidar_pts[gt.visibility == 4] > 0).mean() > 0.8
    assert all(classes == set(range(len(CLASSES))) for classes in per_scene_classes.values())
    assert np.median(near) > 5 * np.median(far)
    pts = np.array([a["num_lidar_pts"] for a in rows["sample_annotation"]])
    assert (pts == 0).any() and (pts > 0).mean() > 0.6
    # pedestrians walk slowly, parked vehicles stand still, traffic drives
    speeds = defaultdict(list)
    for gt in tables.ground_truth.values():
        ok = ~np.isnan(gt.velocity[:, 0])
        for label, v in zip(gt.label[ok], np.hypot(*gt.velocity[ok].T)):
            speeds[CLASSES[label]].append(v)
    assert np.percentile(speeds["pedestrian"], 95) < 2.2
    assert np.percentile(speeds["car"], 80) > 4.0
    assert np.max(speeds["trailer"]) < 0.1


def match_rate(gt_boxes, det_boxes, radius=2.0):
    if len(gt_boxes) == 0:
        return np.zeros(0, dtype=bool)
    if len(det_boxes) == 0:
        return np.zeros(len(gt_boxes), dtype=bool)
    d = np.hypot(gt_boxes[:, None, 0] - det_boxes[None, :, 0], gt_boxes[:, None, 1] - det_boxes[None, :, 1])
    return d.min(axis=1) < radius


def test_3d_detections_are_noisy_and_range_dependent(root, tables):
    loaded = load_detections_3d(root / DETECTIONS_3D)
    assert set(loaded.by_sample) == set(tables.sample_tokens())
    assert set(loaded.dropped) == {"barrier", "traffic_cone"}
    hits = defaultdict(list)
    false_pos = 0
    for kf_token, gt in tables.ground_truth.items():
        dets, ego = loaded.by_sample[kf_token], tables.keyframe(kf_token).ego_pose.translation[:2]
        seen = gt.num_lidar_pts > 0
        dist = np.hypot(*(gt.boxes[:, :2] - ego).T)
        matched = match_rate(gt.boxes[seen], dets.boxes)
        hits["near"] += matched[dist[seen] < 25].tolist()
        hits["far"] += matched[(dist[seen] > 40) & (dist[seen] < 60)].tolist()
        false_pos += int((~match_rate(dets.boxes, gt.boxes, 3.0)).sum())
        assert (dets.score >= 0).all() and (dets.score <= 1).all()
    assert np.mean(hits["near"]) > 0.8 > np.mean(hits["far"]) > 0.2
    assert false_pos > len(tables.ground_truth)            # several false positives per sample


def test_2d_boxes_follow_the_projected_ground_truth(root, tables):
    loaded = load_detections_2d(root / DETECTIONS_2D, cameras=tables.camera_tokens())
    ious = []
    for f in loaded.frames:
        assert ((f.dets.boxes[:, [0, 2]] >= 0) & (f.dets.boxes[:, [0, 2]] <= 1600)).all()
        assert ((f.dets.boxes[:, [1, 3]] >= 0) & (f.dets.boxes[:, [1, 3]] <= 900)).all()
        assert (f.dets.score >= 0.05).all() and set(f.dets.label.tolist()) <= set(range(7))
        if not f.is_key_frame or len(f.dets) == 0:
            continue
        frame, gt = tables.camera_frame(f.sample_data_token), tables.ground_truth[f.sample_token]
        proj, valid = project_boxes(gt.boxes, frame.intrinsic, frame.world_to_cam(), 1600, 900)
        proj = proj[valid]
        if len(proj) == 0:
            continue
        for box in f.dets.boxes:
            ix = np.clip(np.minimum(box[2], proj[:, 2]) - np.maximum(box[0], proj[:, 0]), 0, None)
            iy = np.clip(np.minimum(box[3], proj[:, 3]) - np.maximum(box[1], proj[:, 1]), 0, None)
            inter = ix * iy
            union = (box[2] - box[0]) * (box[3] - box[1]) + (proj[:, 2] - proj[:, 0]) * (proj[:, 3] - proj[:, 1])
            ious.append((inter / (union - inter)).max())
    ious = np.asarray(ious)
    assert len(ious) > 500 and np.mean(ious > 0.5) > 0.75
    labels = Counter(int(lab) for f in loaded.frames for lab in f.dets.label)
    assert labels[CLASS_INDEX["car"]] > labels[CLASS_INDEX["bus"]] > 0


def test_cli_synth_command(tmp_path, capsys):
    from fusion_poly_ros.cli import main
    assert main(["synth", "--out", str(tmp_path / "ds"), "--scenes", "1", "--seed", "2"]) == 0
    assert "wrote 1 scenes" in capsys.readouterr().out
    assert (tmp_path / "ds" / VERSION / "sample_data.json").is_file()
    assert main(["synth", "--out", str(tmp_path / "ds"), "--scenes", "500"]) == 2


def test_camera_rate_12_adds_every_image_and_keeps_the_4_hz_files(root, tables, tmp_path):
    generate(tmp_path, scenes=2, seed=SEED, camera_rate=12)
    files = all_files(root)
    assert all_files(tmp_path) == sorted(files + [Path(DETECTIONS_2D_12HZ)])
    match, mismatch, errors = filecmp.cmpfiles(root, tmp_path, [str(f) for f in files], shallow=False)
    assert mismatch == [] and errors == []                     # the 4 Hz stream does not depend on the rate
    fast = load_detections_2d(tmp_path / DETECTIONS_2D_12HZ, cameras=tables.camera_tokens())
    slow = load_detections_2d(root / DETECTIONS_2D, cameras=tables.camera_tokens())
    assert fast.fmt == "eagermot" and not fast.dropped
    images = [r for r in json.loads((root / VERSION / "sample_data.json").read_text())
              if r["filename"].split("/")[1].startswith("CAM_")]
    by_token = {f.sample_data_token: f for f in fast.frames}
    assert len(fast.frames) == len(by_token) == len(images)    # every camera image exactly once
    for f in slow.frames:                                      # the 4 Hz images carry the same detections
        g = by_token[f.sample_data_token]
        a, b = np.lexsort(f.dets.boxes.T), np.lexsort(g.dets.boxes.T)
        np.testing.assert_array_equal(g.dets.boxes[b], f.dets.boxes[a])
        np.testing.assert_array_equal(g.dets.score[b], f.dets.score[a])
    with pytest.raises(UserError, match="camera-rate"):
        generate(tmp_path / "bad", scenes=1, camera_rate=10)
