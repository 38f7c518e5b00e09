"""The node's parameters: names, defaults, descriptions, and their validation into NodeSettings (no ROS).

Buffer, pose and frame defaults are PipelineSettings' defaults (fusion_poly_ros.pipeline). See docs/node.md.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from msg_adapters import topics as default_topics
from msg_adapters.classes import ClassMap
from msg_adapters.errors import DecodeError
from msg_adapters.transforms import pose_matrix

from fusion_poly_ros.core.types import CLASSES
from fusion_poly_ros.pipeline import PipelineSettings
from fusion_poly_ros.sync import LIDAR

_D = PipelineSettings()

CAMERA_PLACEHOLDER = "{camera}"
RELIABILITIES = ("best_effort", "reliable")
DURABILITIES = ("volatile", "transient_local")
INPUT_FORMATS = ("table", "vision_msgs")

# name, default, description (every parameter is read-only: restart the node to change one)
PARAMETERS: tuple[tuple[str, Any, str], ...] = (
    ("tracker_config", "", "tracker YAML: a path, or a file name in the package config dir ('' = nuscenes.yaml)"),
    ("cameras", list(_D.cameras), "camera names; each has a 2D-detection, a camera_info and an extrinsics topic"),
    ("class_names", list(CLASSES), "wire class list: class_id k on the wire means class_names[k]"),
    ("frames.world", _D.world_frame, "fixed frame of the ego pose; tracks are published in it"),
    ("frames.ego", _D.ego_frame, "vehicle frame: 3D detections in it are moved to world with the ego pose"),
    ("input_format", "table", "detection inputs: table (PointCloud2 detection tables) or vision_msgs "
     "(vision_msgs/Detection3DArray and Detection2DArray; needs the vision_msgs package)"),
    ("topics.detections_3d", default_topics.DETECTIONS_3D, "3D detections (see input_format)"),
    ("topics.ego_pose", default_topics.EGO_POSE, "ego pose (nav_msgs/Odometry, world <- ego)"),
    ("topics.detections_2d", default_topics.camera_topic(CAMERA_PLACEHOLDER, "detections_2d"),
     "per-camera 2D detections (see input_format); {camera} is replaced by the camera name"),
    ("topics.camera_info", default_topics.camera_topic(CAMERA_PLACEHOLDER, "camera_info"),
     "per-camera sensor_msgs/CameraInfo; {camera} is replaced by the camera name"),
    ("topics.extrinsics", default_topics.camera_topic(CAMERA_PLACEHOLDER, "extrinsics"),
     "per-camera TransformStamped ego -> camera optical frame (transient local)"),
    ("buffer.sync_tolerance", _D.sync_tolerance, "s: a camera message this close to a LiDAR stamp joins its sync tick"),
    ("buffer.async_window", _D.async_window, "s: camera messages this close to each other form one async tick"),
    ("buffer.max_latency", _D.max_latency, "s (node clock): emit a tick at the latest this long after its newest input"),
    ("buffer.reset_jump", _D.reset_jump, "s: a LiDAR stamp this far behind the newest one resets buffer and tracker"),
    ("pose.max_extrapolation", _D.pose_max_extrapolation, "s: ego poses are extrapolated at most this far beyond the samples"),
    ("poll_period", 0.01, "s (steady clock): period of the timer that emits expired ticks"),
    ("diagnostics_period", 1.0, "s (steady clock): period of /diagnostics"),
    ("log_throttle", 5.0, "s: at most one log line per kind of bad input in this time"),
    ("limits.max_rows_3d", _D.max_rows_3d, "a 3D table keeps its best-scored rows up to this many (the rest counted)"),
    ("limits.max_rows_2d", _D.max_rows_2d, "a camera message keeps its best-scored rows up to this many"),
    ("limits.tick_budget", 0.1, "s: an input callback (decoding + the ticks it completes) longer is an overrun"),
    ("qos.input_depth", 10, "history depth of the detection subscriptions (sensor-data QoS)"),
    ("qos.input_reliability", "best_effort", "detection and odometry subscriptions: best_effort or reliable"),
    ("qos.pose_depth", 100, "history depth of the odometry subscription"),
    ("qos.camera_info_durability", "transient_local",
     "camera_info subscriptions: transient_local (latched publishers) or volatile (per-image publishers)"),
)


class SettingsError(ValueError):
    """A node parameter with an unusable value (the message names the parameter)."""


@dataclass(frozen=True)
class NodeSettings:
    """Validated node parameters."""

    tracker_config: str
    cameras: tuple[str, ...]
    class_names: tuple[str, ...]
    world_frame: str
    ego_frame: str
    input_format: str
    topics: dict[str, str]
    sync_tolerance: float
    async_window: float
    max_latency: float
    reset_jump: float
    pose_max_extrapolation: float
    poll_period: float
    diagnostics_period: float
    log_throttle: float
    max_rows_3d: int
    max_rows_2d: int
    tick_budget: float
    input_depth: int
    input_reliability: str
    pose_depth: int
    camera_info_durability: str
    extrinsics: dict[str, np.ndarray]

    def camera_topic(self, kind: str, camera: str) -> str:
        """The topic of `kind` ("detections_2d", "camera_info", "extrinsics") for `camera`."""
        return self.topics[kind].replace(CAMERA_PLACEHOLDER, camera)

    def pipeline(self) -> PipelineSettings:
        """The settings of the node's Pipeline."""
        return PipelineSettings(
            cameras=self.cameras, world_frame=self.world_frame, ego_frame=self.ego_frame,
            sync_tolerance=self.sync_tolerance, async_window=self.async_window, max_latency=self.max_latency,
            reset_jump=self.reset_jump, pose_max_extrapolation=self.pose_max_extrapolation,
            extrinsics=self.extrinsics, max_rows_3d=self.max_rows_3d, max_rows_2d=self.max_rows_2d)


def settings_from_values(values: dict[str, Any], extrinsics: dict[str, Sequence[float]] | None = None) -> NodeSettings:
    """NodeSettings from parameter values by name; SettingsError naming the first bad parameter."""
    cameras = tuple(str(c) for c in values["cameras"])
    if not cameras or len(set(cameras)) != len(cameras) or any(not c or c == LIDAR for c in cameras):
        raise SettingsError(f"cameras: need unique non-empty names other than {LIDAR!r}, got {list(cameras)}")
    for kind in ("detections_2d", "camera_info", "extrinsics"):
        if CAMERA_PLACEHOLDER not in values[f"topics.{kind}"]:
            raise SettingsError(f"topics.{kind}: must contain {CAMERA_PLACEHOLDER}, got {values[f'topics.{kind}']!r}")
    for name in ("buffer.sync_tolerance", "buffer.async_window", "buffer.max_latency", "buffer.reset_jump",
                 "pose.max_extrapolation"):
        _require(values[name] >= 0, name, "must be >= 0", values[name])
    for name in ("poll_period", "diagnostics_period"):
        _require(values[name] > 0, name, "must be > 0", values[name])
    for name in ("qos.input_depth", "qos.pose_depth", "limits.max_rows_3d", "limits.max_rows_2d"):
        _require(values[name] >= 1, name, "must be >= 1", values[name])
    _require(values["limits.tick_budget"] > 0, "limits.tick_budget", "must be > 0", values["limits.tick_budget"])
    _require(values["qos.input_reliability"] in RELIABILITIES, "qos.input_reliability",
             f"must be one of {RELIABILITIES}", values["qos.input_reliability"])
    _require(values["input_format"] in INPUT_FORMATS, "input_format", f"must be one of {INPUT_FORMATS}",
             values["input_format"])
    _require(values["qos.camera_info_durability"] in DURABILITIES, "qos.camera_info_durability",
             f"must be one of {DURABILITIES}", values["qos.camera_info_durability"])
    try:
        classes = ClassMap(values["class_names"])
    except ValueError as exc:
        raise SettingsError(f"class_names: {exc}") from exc
    return NodeSettings(
        tracker_config=str(values["tracker_config"]), cameras=cameras, class_names=classes.names,
        world_frame=str(values["frames.world"]), ego_frame=str(values["frames.ego"]),
        input_format=str(values["input_format"]),
        topics={k.split(".", 1)[1]: str(v) for k, v in values.items() if k.startswith("topics.")},
        sync_tolerance=float(values["buffer.sync_tolerance"]), async_window=float(values["buffer.async_window"]),
        max_latency=float(values["buffer.max_latency"]), reset_jump=float(values["buffer.reset_jump"]),
        pose_max_extrapolation=float(values["pose.max_extrapolation"]),
        poll_period=float(values["poll_period"]), diagnostics_period=float(values["diagnostics_period"]),
        log_throttle=float(values["log_throttle"]), max_rows_3d=int(values["limits.max_rows_3d"]),
        max_rows_2d=int(values["limits.max_rows_2d"]), tick_budget=float(values["limits.tick_budget"]),
        input_depth=int(values["qos.input_depth"]),
        input_reliability=str(values["qos.input_reliability"]), pose_depth=int(values["qos.pose_depth"]),
        camera_info_durability=str(values["qos.camera_info_durability"]),
        extrinsics={cam: _extrinsics_param(cam, v) for cam, v in (extrinsics or {}).items()})


def _require(ok: bool, name: str, what: str, value: Any) -> None:
    if not ok:
        raise SettingsError(f"{name}: {what}, got {value!r}")


def _extrinsics_param(camera: str, values: Sequence[float]) -> np.ndarray:
    v = [float(x) for x in values]
    if len(v) != 7:
        raise SettingsError(f"extrinsics.{camera}: expected [x, y, z, qx, qy, qz, qw], got {len(v)} numbers")
    try:
        return pose_matrix(v[:3], v[3:], f"extrinsics.{camera}")
    except DecodeError as exc:
        raise SettingsError(str(exc)) from exc
