"""Default topic names and QoS (plain data, no rclpy) shared by the node and the bag tools.

See docs/wire_formats.md. Relative names resolve in the node's namespace; "~/" is the node's private namespace.
QoS entries are dicts with keys reliability ("reliable"/"best_effort"), durability ("volatile"/"transient_local")
and depth (KEEP_LAST history depth).
"""
from __future__ import annotations

DETECTIONS_3D = "lidar/detections"
EGO_POSE = "ego/odometry"
TRACKS = "~/tracks"
MARKERS = "~/markers"
TRACKS_VISION = "~/tracks_vision"

STREAM_QOS = {"reliability": "reliable", "durability": "volatile", "depth": 10}
POSE_QOS = {"reliability": "reliable", "durability": "volatile", "depth": 100}
LATCHED_QOS = {"reliability": "reliable", "durability": "transient_local", "depth": 1}


CAMERA_TOPIC_SUFFIX = {"detections_2d": "detections", "camera_info": "camera_info", "extrinsics": "extrinsics"}


def camera_topic(camera: str, kind: str) -> str:
    """Per-camera topic "<camera>/<suffix>"; kind "detections_2d" -> "detections", "camera_info", "extrinsics"."""
    if kind not in CAMERA_TOPIC_SUFFIX:
        raise ValueError(f"unknown camera topic kind {kind!r}")
    return f"{camera}/{CAMERA_TOPIC_SUFFIX[kind]}"
