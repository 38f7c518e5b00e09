"""Scripted scenes for core tests: the real nuScenes camera rig around an ego at the world origin."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fusion_poly_ros.core.projection import project_boxes
from fusion_poly_ros.core.types import CameraView, Detections2D, Detections3D, Tick
from fusion_poly_ros.nuscenes.geometry import pose_matrix

RIG = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "nuscenes_camera_rig_sample.json"
RIG_FALLBACK = Path("/work/shared/data/nuscenes_camera_rig_sample.json")


def load_rig() -> list[dict]:
    """Per camera (nuScenes order as in the file): name, K, cam2ego (4x4), ego2global (4x4), width, height."""
    path = RIG if RIG.exists() else RIG_FALLBACK
    images = json.loads(path.read_text())["images"]
    out = []
    for im in images:
        name = im["file_name"].split("/")[1]
        out.append(dict(name=name, K=np.array(im["cam_intrinsic"]), width=im["width"], height=im["height"],
                        cam2ego=pose_matrix(im["cam2ego_translation"], im["cam2ego_rotation"]),
                        ego2global=pose_matrix(im["ego2global_translation"], im["ego2global_rotation"])))
    return out


def cameras_at(stamp: float, boxes: np.ndarray, labels: np.ndarray, visible=None, scores=None,
               ego2world: np.ndarray | None = None) -> tuple[CameraView, ...]:
    """Every rig camera at `stamp` with the exact projections of `boxes` as its 2D detections."""
    ego2world = np.eye(4) if ego2world is None else ego2world
    out = []
    for cam in load_rig():
        w2c = np.linalg.inv(ego2world @ cam["cam2ego"])
        box2d, valid = project_boxes(boxes, cam["K"], w2c, cam["width"], cam["height"])
        keep = valid if visible is None else valid & visible
        s = np.full(len(boxes), 0.9) if scores is None else scores
        dets = Detections2D(box2d[keep], s[keep], labels[keep])
        out.append(CameraView(cam["name"], stamp, cam["K"], w2c, cam["width"], cam["height"], dets))
    return tuple(out)


def sync_tick(stamp: float, boxes, labels, scores=None, velocity=None, cams=True, visible=None) -> Tick:
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    labels = np.asarray(labels)
    scores = np.full(len(boxes), 0.8) if scores is None else np.asarray(scores, dtype=np.float64)
    dets = Detections3D(boxes, velocity, scores, labels)
    cameras = cameras_at(stamp, boxes, labels, visible) if cams else ()
    return Tick(stamp, True, dets, cameras)


def async_tick(stamp: float, boxes, labels, visible=None) -> Tick:
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    return Tick(stamp, False, cameras=cameras_at(stamp, boxes, np.asarray(labels), visible))
