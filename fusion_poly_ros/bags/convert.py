"""nuScenes tables + 3D/2D detection files -> one rosbag2 MCAP bag per scene with the node's input topics."""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from msg_adapters import (encode_camera_info, encode_detections2d, encode_detections3d, encode_extrinsics,
                          encode_odometry)

from fusion_poly_ros.core.kalman import wrap_angle
from fusion_poly_ros.core.types import CAMERAS, Detections3D
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.nuscenes.formats import Frame2D, load_detections_2d, load_detections_3d
from fusion_poly_ros.nuscenes.tables import CameraFrame, GroundTruth, NuScenesTables, Scene, load_tables

from . import layout
from .bagio import BagMessage, rosbags_types, write_rosbag2


@dataclass
class ConvertSummary:
    """What was written: bag paths and counters of messages and of skipped input."""

    bags: list[Path] = field(default_factory=list)
    messages: Counter = field(default_factory=Counter)     # topic -> count
    counts: Counter = field(default_factory=Counter)       # keyframes, boxes_3d, frames_2d, skipped ...


def world_to_ego(dets: Detections3D, world_from_ego: np.ndarray) -> Detections3D:
    """Global-frame boxes into the ego frame: inverse of frontend.transform_detections for that pose.

    Centres by the inverse rigid transform, yaw -= pose heading, over-ground velocities rotated into ego axes.
    """
    m = np.asarray(world_from_ego, dtype=np.float64)
    r, t = m[:3, :3], m[:3, 3]
    boxes = dets.boxes.copy()
    boxes[:, :3] = (dets.boxes[:, :3] - t) @ r
    boxes[:, 6] = wrap_angle(dets.boxes[:, 6] - np.arctan2(r[1, 0], r[0, 0]))
    vel = np.column_stack([dets.velocity, np.zeros(len(dets))]) @ r
    return Detections3D(boxes, vel[:, :2], dets.score, dets.label)


def _ns(timestamp_us: int) -> int:
    return int(timestamp_us) * 1000


def _message(topic: str, ns: int, msg, types) -> BagMessage:
    """A bag message whose header stamp is exactly its log time (float seconds cannot hold every ns)."""
    if hasattr(msg, "header"):
        msg.header.stamp = types.new("builtin_interfaces/msg/Time", sec=ns // 10 ** 9, nanosec=ns % 10 ** 9)
    return BagMessage(topic, ns, msg)


def _calibration_messages(scene: Scene, types) -> list[BagMessage]:
    """Extrinsics and CameraInfo per camera at the scene start, again whenever a camera's calibration changes."""
    t0 = _scene_start(scene)
    out = []
    for cam, frames in scene.cameras.items():
        last = None
        for f in frames:
            calib = (f.sensor.translation.tobytes(), f.sensor.rotation.tobytes(), f.intrinsic.tobytes(),
                     f.width, f.height)
            if calib == last:
                continue
            last = calib
            stamp_ns = t0 if f is frames[0] else _ns(f.timestamp)
            frame_id = layout.camera_frame(cam)
            out.append(_message(layout.camera_topic(cam, "extrinsics"), stamp_ns, encode_extrinsics(
                f.sensor.matrix(), layout.EGO_FRAME, frame_id, types=types), types))
            out.append(_message(layout.camera_topic(cam, "camera_info"), stamp_ns, encode_camera_info(
                f.intrinsic, f.width, f.height, frame_id, types=types), types))
    return out


def _scene_start(scene: Scene) -> int:
    """Earliest stamp (ns) of a keyframe or a camera frame of the scene."""
    stamps = [kf.timestamp for kf in scene.keyframes] + [fr[0].timestamp for fr in scene.cameras.values() if fr]
    return _ns(min(stamps))


def scene_messages(scene: Scene, det3d: Mapping[str, Detections3D], frames2d: list[tuple[CameraFrame, Frame2D]],
                   gt: Mapping[str, GroundTruth] | None, counts: Counter) -> list[BagMessage]:
    """All messages of one scene's bag (unordered; the writer sorts by log time and topic rank)."""
    types = rosbags_types()
    out = _calibration_messages(scene, types)
    pose_stamps: dict[int, np.ndarray] = {}
    for kf in scene.keyframes:
        ns, stamp, pose = _ns(kf.timestamp), kf.stamp, kf.ego_pose.matrix()
        pose_stamps[ns] = pose
        dets = det3d.get(kf.token)
        if dets is None:
            counts["keyframes_without_3d"] += 1
            dets = Detections3D.empty()
        counts["keyframes"] += 1
        counts["boxes_3d"] += len(dets)
        out.append(_message(layout.LIDAR_TOPIC, ns, encode_detections3d(
            world_to_ego(dets, pose), stamp, layout.EGO_FRAME, types), types))
        out.append(_message(layout.SAMPLE_TOKEN_TOPIC, ns, types.new("std_msgs/msg/String", data=kf.token), types))
        if gt is not None:
            out.append(_message(layout.GT_TOPIC, ns, encode_detections3d(
                world_to_ego(_gt_detections(gt.get(kf.token)), pose), stamp, layout.EGO_FRAME, types), types))
    for cam_frame, frame in frames2d:
        ns = _ns(cam_frame.timestamp)
        pose_stamps.setdefault(ns, cam_frame.ego_pose.matrix())
        counts["frames_2d_key" if cam_frame.is_key_frame else "frames_2d_mid"] += 1
        counts["boxes_2d"] += len(frame.dets)
        out.append(_message(layout.camera_topic(cam_frame.camera, "detections_2d"), ns, encode_detections2d(
            frame.dets, cam_frame.stamp, layout.camera_frame(cam_frame.camera), types), types))
    for ns, pose in pose_stamps.items():
        out.append(_message(layout.ODOMETRY_TOPIC, ns, encode_odometry(
            ns * 1e-9, pose, layout.WORLD_FRAME, layout.EGO_FRAME, types), types))
    return out


def _gt_detections(gt: GroundTruth | None) -> Detections3D:
    """GT boxes as a detection table: score 1, unknown velocity as 0."""
    if gt is None or not len(gt):
        return Detections3D.empty()
    return Detections3D(gt.boxes, np.nan_to_num(gt.velocity), np.ones(len(gt)), gt.label)


def frames_by_scene(tables: NuScenesTables, frames: tuple[Frame2D, ...],
                    counts: Counter) -> dict[str, list[tuple[CameraFrame, Frame2D]]]:
    """2D frames with their camera records, grouped by scene token; repeated images are counted and skipped."""
    out: dict[str, list[tuple[CameraFrame, Frame2D]]] = {}
    seen: set[str] = set()
    for f in frames:
        try:
            record = tables.camera_frame(f.sample_data_token)
            scene = tables.scene_of(record.sample_token)
        except KeyError:
            counts["frames_2d_unknown_image"] += 1
            continue
        if f.sample_data_token in seen:
            counts["frames_2d_repeated_image"] += 1
            continue
        seen.add(f.sample_data_token)
        out.setdefault(scene.token, []).append((record, f))
    return out


def convert(dataroot: str | Path, version: str, split: str | None, det3d_path: str | Path,
            det2d_path: str | Path | None, out_dir: str | Path, with_gt: bool = False,
            progress: bool = True) -> ConvertSummary:
    """Write `<out_dir>/<scene name>/` (a rosbag2 MCAP bag) for every scene of the split."""
    from tqdm import tqdm
    tables = load_tables(dataroot, version, split, with_gt=with_gt)
    if not tables.scenes:
        raise UserError(f"{Path(dataroot) / version}: no scene of split {split!r} in the tables")
    det3d = load_detections_3d(det3d_path).by_sample
    summary = ConvertSummary()
    frames2d: dict[str, list] = {}
    if det2d_path is not None:
        loaded = load_detections_2d(det2d_path, cameras=tables.camera_tokens())
        summary.counts.update({f"frames_2d_dropped_{k}": v for k, v in loaded.dropped.items()})
        frames2d = frames_by_scene(tables, loaded.frames, summary.counts)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    specs = layout.input_topics(CAMERAS, with_gt)
    for scene in tqdm(tables.scenes, desc="convert", unit="scene", disable=not progress):
        msgs = scene_messages(scene, det3d, frames2d.get(scene.token, []),
                              tables.ground_truth if with_gt else None, summary.counts)
        path = out_dir / scene.name
        write_rosbag2(path, specs, msgs)
        summary.messages.update(m.topic for m in msgs)
        summary.bags.append(path)
    return summary
