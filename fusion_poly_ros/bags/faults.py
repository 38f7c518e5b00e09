"""Sensor faults applied to the messages of a converted bag (see fusion_poly_ros.faults)."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Sequence

from msg_adapters import decode_extrinsics, encode_extrinsics

from fusion_poly_ros.core.types import CAMERAS
from fusion_poly_ros.faults import SensorFaults

from . import layout
from .bagio import ReadMessage, rosbags_types


def apply_faults(messages: Sequence[ReadMessage], faults: SensorFaults, seed: int, bag: str) -> list[ReadMessage]:
    """The bag's messages without the 2D detections of dead cameras and with the extrinsics off as `faults`
    draws them for this bag (scene key: the bag's directory name)."""
    dead = {layout.camera_topic(c, "detections_2d") for c in CAMERAS if not faults.delivers(c)}
    extrinsics = {layout.camera_topic(c, "extrinsics"): c for c in CAMERAS}
    scene, types = Path(bag).name, rosbags_types()
    out = []
    for m in messages:
        if m.topic in dead:
            continue
        if faults.miscalibrated and m.topic in extrinsics:
            e = decode_extrinsics(m.msg)
            wrong = faults.perturb(e.matrix, seed, scene, extrinsics[m.topic])
            m = replace(m, msg=encode_extrinsics(wrong, e.parent_frame, e.child_frame, e.stamp, types=types))
        out.append(m)
    return out
