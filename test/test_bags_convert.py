"""Converter: bags read back give the input detections (float32 precision) and the table poses exactly."""
from collections import Counter, defaultdict

import numpy as np
import pytest
from rosbags.interfaces import QosDurability

from bags_data import dataset
from msg_adapters import decode_camera_info, decode_detections2d, decode_detections3d, decode_extrinsics
from msg_adapters import decode_odometry

from fusion_poly_ros.core.kalman import wrap_angle
from fusion_poly_ros.bags import layout
from fusion_poly_ros.bags.bagio import find_bags, read_messages, topic_qos
from fusion_poly_ros.bags.convert import convert, world_to_ego
from fusion_poly_ros.core.types import CAMERAS, Detections3D
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.frontend import transform_detections
from fusion_poly_ros.nuscenes.formats import load_detections_2d, load_detections_3d, write_submission
from fusion_poly_ros.nuscenes.formats import detection_records
from fusion_poly_ros.nuscenes.synth import VERSION


def pose(yaw: float, t) -> np.ndarray:
    m = np.eye(4)
    m[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    m[:3, 3] = t
    return m


def test_world_to_ego_hand_computed():
    # Ego at (10, 0, 0) heading +y: a world box at (10, 5, 1) heading +y moving +y at 2 m/s is 5 m ahead,
    # heading 0 in the ego frame, moving forward.
    dets = Detections3D([[10.0, 5.0, 1.0, 2.0, 4.0, 1.5, np.pi / 2]], [[0.0, 2.0]], [0.8], [2])
    ego = world_to_ego(dets, pose(np.pi / 2, [10.0, 0.0, 0.0]))
    np.testing.assert_allclose(ego.boxes, [[5.0, 0.0, 1.0, 2.0, 4.0, 1.5, 0.0]], atol=1e-12)
    np.testing.assert_allclose(ego.velocity, [[2.0, 0.0]], atol=1e-12)
    back = transform_detections(ego, pose(np.pi / 2, [10.0, 0.0, 0.0]))
    np.testing.assert_allclose(back.boxes, dets.boxes, atol=1e-12)
    np.testing.assert_allclose(back.velocity, dets.velocity, atol=1e-12)


def bag_of(scene_name):
    return dataset().bags / scene_name


def messages_by_topic(bag):
    out = defaultdict(list)
    for m in read_messages(bag):
        out[m.topic].append(m)
    return out


CAMERA_2D_TOPICS = [layout.camera_topic(cam, "detections_2d") for cam in CAMERAS]
STAMPED_TOPICS = {layout.LIDAR_TOPIC, layout.ODOMETRY_TOPIC, *CAMERA_2D_TOPICS}


def test_bag_topics_are_the_node_input_names():
    names = {m.topic for m in read_messages(bag_of(dataset().tables.scenes[0].name))}
    per_camera = {f"/{cam}/{kind}" for cam in CAMERAS for kind in ("detections", "camera_info", "extrinsics")}
    assert names == {"/lidar/detections", "/ego/odometry", "/nuscenes/sample_token", "/nuscenes/gt"} | per_camera


def test_one_bag_per_scene_with_every_topic():
    data = dataset()
    assert [b.name for b in find_bags([data.bags])] == [s.name for s in data.tables.scenes]
    scene = data.tables.scenes[0]
    topics = messages_by_topic(bag_of(scene.name))
    for cam in CAMERAS:
        assert len(topics[layout.camera_topic(cam, "extrinsics")]) == 1
        assert len(topics[layout.camera_topic(cam, "camera_info")]) == 1
        assert len(topics[layout.camera_topic(cam, "detections_2d")]) == 2 * len(scene.keyframes) - 1
    for name in (layout.LIDAR_TOPIC, layout.SAMPLE_TOKEN_TOPIC, layout.GT_TOPIC):
        assert len(topics[name]) == len(scene.keyframes)
    assert [m.msg.data for m in topics[layout.SAMPLE_TOKEN_TOPIC]] == [kf.token for kf in scene.keyframes]
    qos = topic_qos(bag_of(scene.name))
    latched = {t for t, profiles in qos.items() if profiles[0].durability == QosDurability.TRANSIENT_LOCAL}
    assert latched == {layout.camera_topic(c, k) for c in CAMERAS for k in ("extrinsics", "camera_info")}


def test_log_times_are_header_stamps_and_in_order():
    scene = dataset().tables.scenes[1]
    msgs = list(read_messages(bag_of(scene.name)))
    assert [m.log_time for m in msgs] == sorted(m.log_time for m in msgs)
    for m in msgs:
        if m.topic in STAMPED_TOPICS:
            stamp = m.msg.header.stamp
            assert stamp.sec * 10 ** 9 + stamp.nanosec == m.log_time


def test_detections_round_trip_to_float32_precision():
    data = dataset()
    det3d = load_detections_3d(data.det3d).by_sample
    frames = {f.sample_data_token: f for f in
              load_detections_2d(data.det2d, cameras=data.tables.camera_tokens()).frames}
    checked = Counter()
    for scene in data.tables.scenes:
        topics = messages_by_topic(bag_of(scene.name))
        poses = {p.stamp: p.matrix for p in map(decode_odometry, (m.msg for m in topics[layout.ODOMETRY_TOPIC]))}
        for kf, m in zip(scene.keyframes, topics[layout.LIDAR_TOPIC]):
            got = decode_detections3d(m.msg)
            assert got.frame_id == layout.EGO_FRAME and got.stamp == pytest.approx(kf.stamp, abs=1e-6)
            world = transform_detections(got.dets, poses[got.stamp])
            want = det3d[kf.token]
            np.testing.assert_allclose(world.boxes[:, :6], want.boxes[:, :6], atol=2e-5)
            np.testing.assert_allclose(wrap_angle(world.boxes[:, 6] - want.boxes[:, 6]), 0.0, atol=1e-6)
            np.testing.assert_allclose(world.velocity, want.velocity, atol=1e-5)
            np.testing.assert_allclose(world.score, want.score, atol=1e-7)
            assert world.label.tolist() == want.label.tolist()
            checked["3d"] += len(want)
        for cam, frames_of_cam in scene.cameras.items():
            by_stamp = {f.timestamp: f for f in frames_of_cam}
            for m in topics[layout.camera_topic(cam, "detections_2d")]:
                got = decode_detections2d(m.msg)
                record = by_stamp[m.log_time // 1000]
                want = frames[record.token].dets
                assert got.frame_id == cam and got.stamp == pytest.approx(record.stamp, abs=1e-6)
                np.testing.assert_allclose(got.dets.boxes, want.boxes, atol=1e-4)
                np.testing.assert_allclose(got.dets.score, want.score, atol=1e-7)
                assert got.dets.label.tolist() == want.label.tolist()
                checked["2d"] += len(want)
    assert checked["3d"] == data.summary.counts["boxes_3d"] > 0
    assert checked["2d"] == data.summary.counts["boxes_2d"] > 0


def test_poses_and_calibration_equal_the_tables():
    scene = dataset().tables.scenes[0]
    topics = messages_by_topic(bag_of(scene.name))
    expected = {kf.timestamp: kf.ego_pose.matrix() for kf in scene.keyframes}
    for frames in scene.cameras.values():
        expected.update({f.timestamp: f.ego_pose.matrix() for f in frames})
    odometry = [decode_odometry(m.msg) for m in topics[layout.ODOMETRY_TOPIC]]
    assert len(odometry) == len({m.log_time for m in topics[layout.ODOMETRY_TOPIC]})
    for p, m in zip(odometry, topics[layout.ODOMETRY_TOPIC]):
        assert (p.frame_id, p.child_frame_id) == (layout.WORLD_FRAME, layout.EGO_FRAME)
        np.testing.assert_allclose(p.matrix, expected[m.log_time // 1000], atol=1e-9)
    for cam, frames in scene.cameras.items():
        ext = decode_extrinsics(topics[layout.camera_topic(cam, "extrinsics")][0].msg)
        info = decode_camera_info(topics[layout.camera_topic(cam, "camera_info")][0].msg)
        assert (ext.parent_frame, ext.child_frame, info.frame_id) == (layout.EGO_FRAME, cam, cam)
        np.testing.assert_allclose(ext.matrix, frames[0].sensor.matrix(), atol=1e-9)
        np.testing.assert_allclose(info.K, frames[0].intrinsic)
        assert (info.width, info.height) == (frames[0].width, frames[0].height)


def test_missing_keyframe_detections_become_empty_tables(tmp_path):
    data = dataset()
    det3d = load_detections_3d(data.det3d).by_sample
    first = data.tables.scenes[0].keyframes[3].token
    records = {tok: detection_records(tok, d) for tok, d in det3d.items() if tok != first}
    write_submission(tmp_path / "det3d.json", records)
    summary = convert(data.root, VERSION, "val", tmp_path / "det3d.json", None, tmp_path / "bags", progress=False)
    assert summary.counts["keyframes_without_3d"] == 1
    lidar = [m for m in read_messages(tmp_path / "bags" / data.tables.scenes[0].name) if m.topic == layout.LIDAR_TOPIC]
    assert len(lidar) == len(data.tables.scenes[0].keyframes)
    assert len(decode_detections3d(lidar[3].msg).dets) == 0 < len(decode_detections3d(lidar[2].msg).dets)
    assert not {m.topic for m in read_messages(summary.bags[0])} & set(CAMERA_2D_TOPICS)


def test_existing_output_bag_is_an_error(tmp_path):
    data = dataset()
    convert(data.root, VERSION, "val", data.det3d, None, tmp_path, progress=False)
    with pytest.raises(UserError, match="exists already"):
        convert(data.root, VERSION, "val", data.det3d, None, tmp_path, progress=False)


def test_direct_mcap_reader_gives_the_messages_rosbags_reads():
    """read_messages reads uncompressed MCAP bags without rosbags' Reader: same topics, types, stamps, bytes."""
    from fusion_poly_ros.bags.bagio import _mcap_files, _read_mcap, _read_rosbags
    bag = bag_of(dataset().tables.scenes[0].name)
    files = _mcap_files(bag)
    assert files is not None and len(files) == 1
    direct, reference = list(_read_mcap(files, None)), list(_read_rosbags(bag, None))
    assert len(direct) == len(reference) > 100
    assert [(t, ty, s, bytes(d)) for t, ty, s, d in direct] == [(t, ty, s, bytes(d)) for t, ty, s, d in reference]
    lidar = {layout.LIDAR_TOPIC}
    assert [m[2] for m in _read_mcap(files, lidar)] == [m[2] for m in reference if m[0] == layout.LIDAR_TOPIC]


def _shuffled_mcap(path, chunk_size: int) -> list[tuple[str, int, bytes]]:
    """An MCAP whose log times run backwards across and inside chunks, with ties; its messages in file order."""
    from mcap.writer import Writer
    rng = np.random.default_rng(4)
    written = []
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        w.start()
        schema = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        chans = [w.register_channel(t, "cdr", schema) for t in ("/a", "/b")]
        for k in range(300):
            t, c = int(rng.integers(0, 40)) * 1000, int(rng.integers(0, 2))
            data = k.to_bytes(4, "little")
            w.add_message(chans[c], log_time=t, data=data, publish_time=t)
            written.append((("/a", "/b")[c], t, data))
        w.finish()
    return written


@pytest.mark.parametrize("chunk_size", [200, 1 << 20])
def test_mcap_file_order_sorted_by_log_time_equals_mcaps_log_time_order(tmp_path, chunk_size):
    """The direct reader's fast path (file order, stably sorted by log time) gives mcap's own log-time order:
    ties in file order, across chunks whose time ranges overlap."""
    from mcap.reader import make_reader
    from fusion_poly_ros.bags.bagio import _read_mcap_file
    path = tmp_path / "shuffled.mcap"
    written = _shuffled_mcap(path, chunk_size)
    with open(path, "rb") as f:
        reference = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=True)]
    got = [(t, s, d) for t, _, s, d in _read_mcap_file(path, None)]
    assert got == reference == sorted(written, key=lambda m: m[1])
    assert [m[2] for m in _read_mcap_file(path, {"/b"})] == [m[1] for m in reference if m[0] == "/b"]
