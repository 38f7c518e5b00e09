"""Default topic names and QoS (plain data, no rclpy) shared by the node and the bag tools.

See docs/wire_formats.md. Relative names resolve in the node's namespace; "~/" is the node's private namespace.
QoS entries are dicts with keys reliability ("reliable"/"best_effort"), durability ("volatile"/"transient_local")
and depth (KEEP_LAST history depth).
"""
from __future__ import annotations

DETECTIONS_3D = "detections_3d"
EGO_POSE = "ego_pose"
TRACKS = "~/tracks"
MARKERS = "~/markers"
TRACKS_VISION = "~/tracks_vision"

STREAM_QOS = {"reliability": "reliable", "durability": "volatile", "depth": 10}
POSE_QOS = {"reliability": "reliable", "durability": "volatile", "depth": 100}
LATCHED_QOS = {"reliability": "reliable", "durability": "transient_local", "depth": 1}


def camera_topic(camera: str, kind: str) -> str:
    """Per-camera topic: kind is "detections_2d", "camera_info" or "extrinsics" -> "cameras/<camera>/<kind>"."""
    if kind not in ("detections_2d", "camera_info", "extrinsics"):
        raise ValueError(f"unknown camera topic kind {kind!r}")
    return f"cameras/{camera}/{kind}"
