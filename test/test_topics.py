"""Default input topic names (issue 3, section 3) and the per-camera name builder."""
import pytest

from msg_adapters import topics

from fusion_poly_ros.errors import UserError


def test_default_input_names_are_relative_and_as_specified():
    assert (topics.DETECTIONS_3D, topics.EGO_POSE) == ("lidar/detections", "ego/odometry")
    assert [topics.camera_topic("CAM_FRONT", k) for k in ("detections_2d", "camera_info", "extrinsics")] == [
        "CAM_FRONT/detections", "CAM_FRONT/camera_info", "CAM_FRONT/extrinsics"]


@pytest.mark.parametrize("kind", ["detections", "image", ""])
def test_unknown_camera_topic_kind_is_rejected(kind):
    with pytest.raises(ValueError, match="unknown camera topic kind"):
        topics.camera_topic("CAM_FRONT", kind)


def test_a_bag_with_other_topic_names_is_an_error_listing_its_topics(tmp_path):
    from node_bag import messages
    from fusion_poly_ros.bags import layout
    from fusion_poly_ros.bags.bagio import BagMessage, write_rosbag2
    from fusion_poly_ros.bags.replay import replay_bag
    from fusion_poly_ros.core.config import default_config
    renamed = {layout.LIDAR_TOPIC: "/detections_3d"}       # the pre-issue-3 name
    specs = [layout.TopicSpec(renamed.get(s.name, s.name), s.msgtype, s.qos, s.rank) for s in layout.input_topics()]
    msgs = [BagMessage(renamed.get(m.topic, m.topic), m.log_time, m.msg) for m in messages()]
    write_rosbag2(tmp_path / "old", specs, msgs)
    n_lidar = sum(m.topic == layout.LIDAR_TOPIC for m in messages())
    with pytest.raises(UserError, match=f"no message on {layout.LIDAR_TOPIC}") as err:
        replay_bag(tmp_path / "old", default_config())
    assert n_lidar > 0 and f"/detections_3d ({n_lidar})" in str(err.value)
