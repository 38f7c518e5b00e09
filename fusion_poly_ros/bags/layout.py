"""Topic layout of the nuScenes bags: names, message types, QoS, frames (shared by convert and replay).

Detection, camera and pose topics are the node's input topics of msg_adapters.topics, made absolute.
"""
from __future__ import annotations

from dataclasses import dataclass

from msg_adapters import topics as node_topics

from fusion_poly_ros.core.types import CAMERAS

WORLD_FRAME = "map"          # nuScenes "global"
EGO_FRAME = "base_link"      # nuScenes ego vehicle frame

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TRANSFORM = "geometry_msgs/msg/TransformStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
STRING = "std_msgs/msg/String"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"


def absolute(name: str) -> str:
    """A node-relative topic name ("lidar/detections", "~/tracks") as an absolute bag topic."""
    name = name[2:] if name.startswith("~/") else name
    return name if name.startswith("/") else "/" + name


LIDAR_TOPIC = absolute(node_topics.DETECTIONS_3D)
ODOMETRY_TOPIC = absolute(node_topics.EGO_POSE)
SAMPLE_TOKEN_TOPIC = "/nuscenes/sample_token"
GT_TOPIC = "/nuscenes/gt"
TRACKS_TOPIC = absolute(node_topics.TRACKS)
MARKERS_TOPIC = absolute(node_topics.MARKERS)


def camera_topic(camera: str, kind: str) -> str:
    """Absolute per-camera topic; kind is "detections_2d", "camera_info" or "extrinsics"."""
    return absolute(node_topics.camera_topic(camera, kind))


def camera_frame(camera: str) -> str:
    """Optical frame id of a camera (its nuScenes channel name)."""
    return camera


@dataclass(frozen=True)
class TopicSpec:
    name: str
    msgtype: str
    qos: dict           # msg_adapters.topics style: reliability, durability, depth
    rank: int           # order of messages sharing a log time (lower first)


def input_topics(cameras: tuple[str, ...] = CAMERAS, with_gt: bool = False) -> list[TopicSpec]:
    """Every topic a converted bag may hold, static calibration first."""
    specs = []
    for cam in cameras:
        specs.append(TopicSpec(camera_topic(cam, "extrinsics"), TRANSFORM, node_topics.LATCHED_QOS, 0))
        specs.append(TopicSpec(camera_topic(cam, "camera_info"), CAMERA_INFO, node_topics.LATCHED_QOS, 1))
    specs.append(TopicSpec(ODOMETRY_TOPIC, ODOMETRY, node_topics.POSE_QOS, 2))
    specs.append(TopicSpec(SAMPLE_TOKEN_TOPIC, STRING, node_topics.STREAM_QOS, 3))
    if with_gt:
        specs.append(TopicSpec(GT_TOPIC, POINTCLOUD2, node_topics.STREAM_QOS, 4))
    specs.append(TopicSpec(LIDAR_TOPIC, POINTCLOUD2, node_topics.STREAM_QOS, 5))
    for cam in cameras:
        specs.append(TopicSpec(camera_topic(cam, "detections_2d"), POINTCLOUD2, node_topics.STREAM_QOS, 6))
    return specs


def output_topics() -> list[TopicSpec]:
    """Topics of a replay output bag."""
    return [TopicSpec(TRACKS_TOPIC, POINTCLOUD2, node_topics.STREAM_QOS, 0),
            TopicSpec(MARKERS_TOPIC, MARKER_ARRAY, node_topics.STREAM_QOS, 1)]
