"""Sensor faults: synth with a wrong rig or dead cameras changes only those; the same faults on bag messages."""
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion_poly_ros.core.types import CAMERAS
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.faults import SensorFaults
from fusion_poly_ros.nuscenes.geometry import pose_matrix
from fusion_poly_ros.nuscenes.synth import DETECTIONS_2D, DETECTIONS_3D, VERSION, generate


def test_perturbation_is_a_fixed_rotation_in_the_camera_axes_and_a_translation():
    f = SensorFaults(rot_std=0.05, trans_std=0.1)
    T = pose_matrix([1.0, 2.0, 1.5], [0.5, -0.5, 0.5, -0.5])
    wrong = f.perturb(T, 3, "scene-0003", "CAM_FRONT")
    rot, trans = f.extrinsic_error(3, "scene-0003", "CAM_FRONT")
    np.testing.assert_allclose(T[:3, :3].T @ wrong[:3, :3], Rotation.from_rotvec(rot).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(wrong[:3, 3] - T[:3, 3], trans, atol=1e-12)
    np.testing.assert_array_equal(f.perturb(T, 3, "scene-0003", "CAM_FRONT"), wrong)      # drawn once
    assert not np.allclose(f.perturb(T, 3, "scene-0003", "CAM_BACK"), wrong)              # per camera
    np.testing.assert_array_equal(SensorFaults().perturb(T, 3, "x", "CAM_FRONT"), T)


def test_errors_are_checked():
    with pytest.raises(UserError, match="CAM_NOSE"):
        SensorFaults(drop_cameras=("CAM_NOSE",)).check(("CAM_FRONT",))
    with pytest.raises(UserError, match=">= 0"):
        SensorFaults(rot_std=-1.0).check(("CAM_FRONT",))
    assert not SensorFaults(no_2d=True).delivers("CAM_FRONT")
    assert SensorFaults(drop_cameras=("CAM_BACK",)).delivers("CAM_FRONT")


def test_synth_faults_change_only_the_tables_extrinsics_and_the_dead_cameras_frames(tmp_path):
    generate(tmp_path / "plain", scenes=1, seed=4)
    generate(tmp_path / "faulty", scenes=1, seed=4, faults=SensorFaults(0.1, 0.1, ("CAM_FRONT",)))
    for name in (DETECTIONS_3D, f"{VERSION}/sample_annotation.json", f"{VERSION}/ego_pose.json"):
        assert (tmp_path / "plain" / name).read_bytes() == (tmp_path / "faulty" / name).read_bytes(), name
    plain = json.loads((tmp_path / "plain" / DETECTIONS_2D).read_text())
    faulty = json.loads((tmp_path / "faulty" / DETECTIONS_2D).read_text())
    assert plain.keys() == faulty.keys()
    assert all(faulty[k] == {c: v for c, v in plain[k].items() if c != "CAM_FRONT"} for k in plain)
    sensors = {s["token"]: s["channel"] for s in json.loads((tmp_path / "plain" / VERSION / "sensor.json").read_text())}
    calib = [{sensors[r["sensor_token"]]: r for r in json.loads((tmp_path / d / VERSION /
                                                                  "calibrated_sensor.json").read_text())}
             for d in ("plain", "faulty")]
    assert calib[0]["LIDAR_TOP"] == calib[1]["LIDAR_TOP"]
    for cam in ("CAM_FRONT", "CAM_BACK"):
        a, b = (pose_matrix(c[cam]["translation"], c[cam]["rotation"]) for c in calib)
        angle = np.linalg.norm(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).as_rotvec())
        assert 0.005 < angle < 0.5 and 0.0 < np.linalg.norm(a[:3, 3] - b[:3, 3]) < 0.6
        assert calib[0][cam]["camera_intrinsic"] == calib[1][cam]["camera_intrinsic"]


def test_bag_faults_drop_dead_cameras_and_rewrite_extrinsics():
    from bags_data import dataset
    from msg_adapters import decode_extrinsics

    from fusion_poly_ros.bags import layout
    from fusion_poly_ros.bags.bagio import find_bags, read_messages
    from fusion_poly_ros.bags.faults import apply_faults

    bag = find_bags([dataset().bags])[0]
    messages = list(read_messages(bag))
    faults = SensorFaults(0.02, 0.05, drop_cameras=("CAM_BACK",))
    out = apply_faults(messages, faults, 7, str(bag))
    dead = layout.camera_topic("CAM_BACK", "detections_2d")
    assert sum(m.topic == dead for m in messages) > 0 and not any(m.topic == dead for m in out)
    assert len(out) == len(messages) - sum(m.topic == dead for m in messages)
    topic = layout.camera_topic("CAM_FRONT", "extrinsics")
    before = [decode_extrinsics(m.msg) for m in messages if m.topic == topic]
    after = [decode_extrinsics(m.msg) for m in out if m.topic == topic]
    assert len(before) == len(after) >= 1
    want = faults.perturb(before[0].matrix, 7, bag.name, "CAM_FRONT")
    np.testing.assert_allclose(after[0].matrix, want, atol=1e-9)
    assert after[0].child_frame == before[0].child_frame and after[0].parent_frame == before[0].parent_frame
    detections = {layout.camera_topic(c, "detections_2d") for c in CAMERAS}
    assert apply_faults(messages, SensorFaults(no_2d=True), 7, str(bag)) == [
        m for m in messages if m.topic not in detections]
