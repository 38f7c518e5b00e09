"""A small synthetic input bag for the node tests: two nuScenes cameras, a driving ego, five scripted objects.

Detections are exact (no noise), so the tracker is deterministic and easy to reason about:
- 3D detections at 5 Hz in the ego frame, logged 30 ms after their stamp (detector latency);
- 2D detections of CAM_FRONT and CAM_BACK at 12 Hz with their own phases, logged 20 ms after capture;
- odometry at 100 Hz (logged at its stamp), calibration (transient local) once at the start.
Camera frames between the LiDAR windows form async ticks. One truck leaves after 1.2 s (its track must end
and its markers be deleted), one car appears at 1.0 s.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from msg_adapters import (encode_camera_info, encode_detections2d, encode_detections3d, encode_extrinsics,
                          encode_odometry)

from fusion_poly_ros.bags import layout
from fusion_poly_ros.bags.bagio import BagMessage, rosbags_types, write_rosbag2
from fusion_poly_ros.bags.convert import world_to_ego
from fusion_poly_ros.bench.scenes import IMAGE_SIZE, load_rig
from fusion_poly_ros.core.projection import project_boxes
from fusion_poly_ros.core.types import CLASS_INDEX, Detections2D, Detections3D

CAMERAS = ("CAM_FRONT", "CAM_BACK")
T0 = 1000.0
DURATION = 3.0
EGO_SPEED, EGO_YAW = 3.0, 0.2

# class, start box [x y z w l h yaw] (world), velocity (vx, vy), alive from, alive until
OBJECTS = (
    ("car", [14.0, 4.0, 0.9, 1.9, 4.5, 1.7, 0.15], (6.0, 0.9), 0.0, np.inf),
    ("car", [-12.0, -1.0, 0.9, 1.9, 4.6, 1.7, 0.2], (4.0, 0.8), 0.0, np.inf),
    ("pedestrian", [9.0, -2.0, 0.9, 0.7, 0.7, 1.8, 1.6], (0.0, 1.2), 0.0, np.inf),
    ("truck", [20.0, -3.0, 1.4, 2.5, 7.0, 2.9, 0.2], (2.0, 0.4), 0.0, 1.2),
    ("car", [24.0, 7.0, 0.9, 1.9, 4.4, 1.7, 0.1], (5.0, 0.5), 1.0, np.inf),
)


def ego_pose(t: float) -> np.ndarray:
    """T_world<-ego at bag time t (seconds since T0): straight drive along a fixed heading."""
    m = np.eye(4)
    c, s = np.cos(EGO_YAW), np.sin(EGO_YAW)
    m[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    m[:2, 3] = EGO_SPEED * t * np.array([c, s])
    return m


def world_objects(t: float) -> Detections3D:
    """Objects alive at t with their world boxes, velocities, score 0.9."""
    rows = [(CLASS_INDEX[c], np.array(b) + np.r_[t * np.array(v), 0, 0, 0, 0, 0], v)
            for c, b, v, start, end in OBJECTS if start <= t < end]
    labels = [r[0] for r in rows]
    return Detections3D(np.array([r[1] for r in rows]).reshape(-1, 7), np.array([r[2] for r in rows]).reshape(-1, 2),
                        np.full(len(rows), 0.9), np.array(labels, dtype=np.int64))


def _stamps(rate: float, phase: float) -> np.ndarray:
    return np.arange(phase, DURATION, 1.0 / rate)


def messages(cameras: tuple[str, ...] = CAMERAS) -> list[BagMessage]:
    """Every message of the bag (unordered; the writer sorts by log time)."""
    types = rosbags_types()
    rig = {c.name: c for c in load_rig()}
    width, height = IMAGE_SIZE
    ns = lambda t: int(round((T0 + t) * 1e9))  # noqa: E731
    out = []
    for cam in cameras:
        out.append(BagMessage(layout.camera_topic(cam, "extrinsics"), ns(-0.2), encode_extrinsics(
            rig[cam].cam_to_ego, layout.EGO_FRAME, cam, T0 - 0.2, types)))
        out.append(BagMessage(layout.camera_topic(cam, "camera_info"), ns(-0.2), encode_camera_info(
            rig[cam].K, width, height, cam, T0 - 0.2, types)))
    for t in np.arange(-0.1, DURATION + 0.2, 0.01):
        out.append(BagMessage(layout.ODOMETRY_TOPIC, ns(t), encode_odometry(
            T0 + t, ego_pose(t), layout.WORLD_FRAME, layout.EGO_FRAME, types)))
    for t in _stamps(5.0, 0.05):
        dets = world_to_ego(world_objects(t), ego_pose(t))
        out.append(BagMessage(layout.LIDAR_TOPIC, ns(t + 0.03), encode_detections3d(
            dets, T0 + t, layout.EGO_FRAME, types)))
    for k, cam in enumerate(cameras):
        for t in _stamps(12.0, 0.02 + 0.03 * k):
            objs = world_objects(t)
            w2c = np.linalg.inv(ego_pose(t) @ rig[cam].cam_to_ego)
            box2d, valid = project_boxes(objs.boxes, rig[cam].K, w2c, width, height)
            dets = Detections2D(np.clip(box2d[valid], 0, [width, height, width, height]), objs.score[valid],
                                objs.label[valid])
            out.append(BagMessage(layout.camera_topic(cam, "detections_2d"), ns(t + 0.02), encode_detections2d(
                dets, T0 + t, cam, types)))
    return out


def write_bag(path: str | Path, cameras: tuple[str, ...] = CAMERAS) -> Path:
    """Write the bag (rosbag2 directory, MCAP storage) and return its path."""
    write_rosbag2(path, layout.input_topics(cameras), messages(cameras))
    return Path(path)
