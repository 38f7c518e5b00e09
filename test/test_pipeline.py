"""The shared Pipeline: node-like delivery equals bag replay tick by tick, the pose wait, the drop ledger's keys
and the one tracker-config resolver."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import node_bag
from msg_adapters import (decode_camera_info, decode_detections2d, decode_detections3d, decode_extrinsics,
                          decode_odometry, encode_detections3d, encode_odometry)
from msg_adapters.calib import EgoPose
from msg_adapters.detections import Decoded3D

from fusion_poly_ros.bags import layout
from fusion_poly_ros.bags.bagio import BagMessage, read_messages, rosbags_types, write_rosbag2
from fusion_poly_ros.bags.replay import ReplaySettings, replay_bag
from fusion_poly_ros.core.config import ConfigError, default_config, default_config_path
from fusion_poly_ros.core.types import CLASS_INDEX, Detections3D
from fusion_poly_ros.pipeline import Pipeline, PipelineSettings, load_tracker_config
from fusion_poly_ros.threads import single_blas

SETTINGS = PipelineSettings(cameras=node_bag.CAMERAS, max_latency=60.0)
ODOMETRY_DELAY = 0.15          # > pose_max_extrapolation: without the pose wait these ticks would have no pose
CAMERA_DELAY = {"CAM_FRONT": 0.004, "CAM_BACK": 0.031}


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return node_bag.write_bag(tmp_path_factory.mktemp("pipeline") / "bag")


def role(topic: str) -> tuple[str, str]:
    if topic == layout.LIDAR_TOPIC:
        return "lidar", ""
    if topic == layout.ODOMETRY_TOPIC:
        return "odometry", ""
    cam, kind = next((c, k) for c in node_bag.CAMERAS for k in ("detections_2d", "camera_info", "extrinsics")
                     if topic == layout.camera_topic(c, k))
    return kind, cam


def deliver_like_a_node(bag) -> list:
    """Messages arriving late by a per-topic delay (odometry 150 ms), a 10 ms poll timer, flush at the end."""
    pipe, out = Pipeline(default_config(), SETTINGS), []
    arrivals = []
    for m in read_messages(bag):
        kind, cam = role(m.topic)
        delay = ODOMETRY_DELAY if kind == "odometry" else CAMERA_DELAY.get(cam, 0.0) if kind == "detections_2d" else 0
        arrivals.append((m.log_time * 1e-9 + delay, kind, cam, m.msg))
    arrivals.sort(key=lambda a: a[0])
    next_poll = arrivals[0][0]
    for now, kind, cam, msg in arrivals:
        while next_poll < now:
            out += pipe.poll(next_poll)
            next_poll += 0.01
        if kind == "lidar":
            out += pipe.lidar(decode_detections3d(msg), now)
        elif kind == "detections_2d":
            out += pipe.camera(cam, decode_detections2d(msg), now)
        elif kind == "odometry":
            out += pipe.odometry(decode_odometry(msg), now)
        elif kind == "camera_info":
            pipe.camera_info(cam, decode_camera_info(msg))
        else:
            pipe.extrinsics(cam, decode_extrinsics(msg))
    return out + pipe.flush()


def test_node_like_delivery_gives_exactly_the_ticks_of_replay(bag):
    expected = replay_bag(bag, default_config(), ReplaySettings(SETTINGS, keep_ticks=True)).ticks
    with single_blas():                    # as in replay: the BLAS thread count changes rounding
        got = deliver_like_a_node(bag)
    assert len(expected) == 36 and len(got) == len(expected)
    for (stamp, sync, tracks), t in zip(expected, got):
        assert (t.tick.stamp, t.tick.sync) == (stamp, sync)
        assert t.tracks.id.tolist() == tracks.id.tolist()
        np.testing.assert_array_equal(t.tracks.boxes, tracks.boxes)      # same poses: bit-identical


def ego_lidar(stamp: float) -> Decoded3D:
    dets = Detections3D(np.array([[5.0, 1.0, 0.9, 1.9, 4.5, 1.7, 0.1]]), np.zeros((1, 2)), np.array([0.9]),
                        np.array([CLASS_INDEX["car"]]))
    return Decoded3D(dets, stamp, "base_link", {}, 1)


def pose(stamp: float, x: float) -> EgoPose:
    m = np.eye(4)
    m[0, 3] = x
    return EgoPose(stamp, m, "map", "base_link")


def lidar_only(max_latency: float = 0.3) -> Pipeline:
    return Pipeline(default_config(), PipelineSettings(cameras=("CAM_FRONT",), max_latency=max_latency))


def test_a_tick_in_the_ego_frame_waits_for_the_pose_that_covers_it():
    pipe = lidar_only()
    assert pipe.odometry(pose(10.0, 0.0), now=10.0) == []
    assert pipe.lidar(ego_lidar(10.05), now=10.06) == []
    assert pipe.poll(10.4) == []                  # emitted by max_latency at 10.36, now waiting for the pose
    done = pipe.odometry(pose(10.1, 1.0), now=10.41)
    assert [t.tick.stamp for t in done] == [10.05]
    assert done[0].tick.dets3d.boxes[0, 0] == pytest.approx(5.0 + 0.5)       # interpolated, not extrapolated
    assert pipe.poses.stats["extrapolated"] == 0


def test_a_tick_whose_pose_never_comes_is_built_after_max_latency_with_the_extrapolated_pose():
    pipe = lidar_only()
    pipe.odometry(pose(9.9, 0.0), now=9.9)
    pipe.odometry(pose(10.0, 1.0), now=10.0)
    pipe.lidar(ego_lidar(10.05), now=10.06)
    assert pipe.poll(10.4) == []                  # emitted by max_latency now; the pose wait starts
    assert pipe.poll(10.6) == []
    done = pipe.poll(10.71)
    assert [t.tick.stamp for t in done] == [10.05]
    assert done[0].tick.dets3d.boxes[0, 0] == pytest.approx(5.0 + 1.5)
    assert pipe.poses.stats["extrapolated"] == 1


def test_flush_processes_ticks_still_waiting_for_their_pose_and_counts_the_missing_pose():
    pipe = lidar_only()
    pipe.odometry(pose(9.0, 0.0), now=9.0)
    pipe.lidar(ego_lidar(10.05), now=10.06)
    assert pipe.flush() == []
    assert pipe.drop_counts()["tick.no_pose"] == 1


def test_each_tick_builder_drop_is_reported_once_when_it_happens():
    """A tick without pose, then a good one, then a tick whose camera has no CameraInfo: each drop reported at its
    own tick under its dotted key, nothing at the good tick."""
    reports = []
    pipe = Pipeline(default_config(), PipelineSettings(cameras=("CAM_FRONT",), max_latency=0.3),
                    report=lambda key, text, error: reports.append(key))
    pipe.odometry(pose(9.0, 0.0), now=9.0)
    pipe.lidar(ego_lidar(10.05), now=10.06)
    pipe.flush()
    assert reports == ["tick.no_pose"]
    pipe.odometry(pose(10.1, 0.0), now=10.1)
    pipe.odometry(pose(10.3, 0.0), now=10.3)
    assert len(pipe.lidar(ego_lidar(10.2), now=10.2) + pipe.flush()) == 1 and reports == ["tick.no_pose"]
    pipe.odometry(pose(10.6, 0.0), now=10.6)
    pipe.camera("CAM_FRONT", ma_decoded2d(10.44), now=10.45)
    pipe.lidar(ego_lidar(10.45), now=10.46)
    pipe.flush()
    assert reports == ["tick.no_pose", "tick.no_camera_info.CAM_FRONT"]
    assert pipe.drop_counts()["tick.no_pose"] == 1 and pipe.drop_counts()["tick.no_camera_info.CAM_FRONT"] == 1


def test_each_buffer_drop_is_reported_under_its_reason():
    reports = []
    pipe = Pipeline(default_config(), PipelineSettings(cameras=("CAM_FRONT",), max_latency=0.3),
                    report=lambda key, text, error: reports.append(key))
    pipe.camera("CAM_FRONT", ma_decoded2d(10.0), now=10.0)
    pipe.camera("CAM_FRONT", ma_decoded2d(10.0), now=10.01)                # the same stamp again
    pipe.camera("CAM_BACK", ma_decoded2d(10.1), now=10.1)                  # not a configured camera
    pipe.camera("CAM_FRONT", ma_decoded2d(float("nan")), now=10.2)
    pipe.camera("CAM_FRONT", ma_decoded2d(-1.0), now=10.3)
    assert reports == ["buffer.duplicate", "buffer.unknown_source", "buffer.bad_stamp", "buffer.implausible_stamp"]


def ma_decoded2d(stamp: float):
    from fusion_poly_ros.core.types import Detections2D
    from msg_adapters.detections import Decoded2D
    return Decoded2D(Detections2D(np.array([[1.0, 2.0, 30.0, 40.0]]), np.array([0.8]),
                                  np.array([CLASS_INDEX["car"]])), stamp, "CAM_FRONT")


def test_the_ledger_uses_dotted_keys_for_every_kind_of_drop(tmp_path):
    types = rosbags_types()
    good = node_bag.messages()
    bad_pose = encode_odometry(node_bag.T0 + 0.5, np.eye(4), "odom", "base_link", types)
    good3d = encode_detections3d(Detections3D.empty(), node_bag.T0 + 0.6, "base_link", types)
    broken = replace(good3d, fields=good3d.fields[:3])                 # columns missing
    extra = [BagMessage(layout.ODOMETRY_TOPIC, int((node_bag.T0 + 0.5) * 1e9) + 1, bad_pose),
             BagMessage(layout.LIDAR_TOPIC, int((node_bag.T0 + 0.6) * 1e9) + 1, broken)]
    write_rosbag2(tmp_path / "bag", layout.input_topics(node_bag.CAMERAS), good + extra)
    counts = replay_bag(tmp_path / "bag", default_config()).counts
    assert counts["odometry.wrong_frame"] == 1 and counts["lidar.decode_error"] == 1
    assert not [k for k in counts if "[" in k]


def test_a_tracker_failure_is_counted_and_resets_the_tracker():
    resets = []
    pipe = Pipeline(default_config(), PipelineSettings(cameras=("CAM_FRONT",)), on_reset=lambda: resets.append(1))
    pipe.tracker.step = lambda tick: 1 / 0
    pipe.lidar(replace(ego_lidar(10.0), frame_id="map"), now=10.0)
    assert pipe.flush() == []
    assert pipe.drops["tracker_error"] == 1 and pipe.events["tracker_resets"] == 1 and resets == [1]


def test_a_failure_of_the_deferred_health_observation_is_counted_as_a_tracker_failure():
    pipe = Pipeline(default_config(), PipelineSettings(cameras=("CAM_FRONT",)))
    pipe.tracker._observation = lambda: 1 / 0              # what step() leaves for settle()
    pipe.settle()
    assert pipe.drops["tracker_error"] == 1 and pipe.events["tracker_resets"] == 1
    pipe.settle()                                          # nothing pending after the reset
    assert pipe.drops["tracker_error"] == 1


def test_the_config_resolver_finds_packaged_names_local_files_and_paths(tmp_path, monkeypatch):
    assert load_tracker_config("").source == default_config().source
    assert load_tracker_config(None).source == default_config().source
    assert load_tracker_config("nuscenes.yaml").source == default_config().source
    local = tmp_path / "nuscenes.yaml"
    local.write_text(default_config_path().read_text())
    monkeypatch.chdir(tmp_path)
    assert load_tracker_config("nuscenes.yaml").source == "nuscenes.yaml"      # a file here wins
    assert load_tracker_config(str(local)).source == str(local)
    with pytest.raises(ConfigError, match="not_there.yaml"):
        load_tracker_config("not_there.yaml")
    with pytest.raises(ConfigError, match="not_there.yaml"):
        load_tracker_config(str(tmp_path / "not_there.yaml"))
