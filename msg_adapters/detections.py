"""3D and 2D detection tables (PointCloud2, one point per detection) <-> core Detections3D / Detections2D."""
from __future__ import annotations

from typing import Any

import numpy as np

from fusion_poly_ros.core.types import Detections2D, Detections3D

from .backend import resolve_types
from .classes import ClassMap, get_class_map
from .decoded import Decoded2D, Decoded3D, finish_2d, finish_3d
from .pointcloud import INT32, decode_table, encode_table, float_column, int_column
from .vision import decode_detection2d_array, decode_detection3d_array

CLASS_ID_DATATYPE = INT32
DET3D_COLUMNS = tuple(float_column(n) for n in ("x", "y", "z", "w", "l", "h", "yaw", "vx", "vy", "score")) + (
    int_column("class_id", CLASS_ID_DATATYPE),)
DET2D_COLUMNS = tuple(float_column(n) for n in ("x1", "y1", "x2", "y2", "score")) + (
    int_column("class_id", CLASS_ID_DATATYPE),)


def encode_detections3d(dets: Detections3D, stamp: float, frame_id: str, types: Any = None,
                        classes: ClassMap | None = None) -> Any:
    """PointCloud2 detection table (x y z w l h yaw vx vy score: FLOAT32, class_id: INT32)."""
    classes = classes or get_class_map()
    b = dets.boxes
    values = {"x": b[:, 0], "y": b[:, 1], "z": b[:, 2], "w": b[:, 3], "l": b[:, 4], "h": b[:, 5],
              "yaw": b[:, 6], "vx": dets.velocity[:, 0], "vy": dets.velocity[:, 1], "score": dets.score,
              "class_id": classes.to_wire(dets.label)}
    return encode_table(resolve_types(types), DET3D_COLUMNS, values, stamp, frame_id)


def encode_detections2d(dets: Detections2D, stamp: float, frame_id: str, types: Any = None,
                        classes: ClassMap | None = None) -> Any:
    """PointCloud2 2D detection table (x1 y1 x2 y2 score: FLOAT32 pixels, class_id: INT32)."""
    classes = classes or get_class_map()
    b = dets.boxes
    values = {"x1": b[:, 0], "y1": b[:, 1], "x2": b[:, 2], "y2": b[:, 3], "score": dets.score,
              "class_id": classes.to_wire(dets.label)}
    return encode_table(resolve_types(types), DET2D_COLUMNS, values, stamp, frame_id)


def decode_detections3d(msg: Any, classes: ClassMap | None = None) -> Decoded3D:
    """Decode a 3D detection table (or a vision_msgs Detection3DArray); raises DecodeError if malformed."""
    if hasattr(msg, "detections"):
        return decode_detection3d_array(msg, classes)
    t = decode_table(msg, DET3D_COLUMNS, "3D detection table")
    c = t.columns
    boxes = np.stack([c[k] for k in ("x", "y", "z", "w", "l", "h", "yaw")], axis=1)
    vel = np.stack([c["vx"], c["vy"]], axis=1)
    labels = (classes or get_class_map()).to_core(c["class_id"])
    return finish_3d(boxes, vel, c["score"], labels, t.stamp, t.frame_id)


def decode_detections2d(msg: Any, classes: ClassMap | None = None) -> Decoded2D:
    """Decode a 2D detection table (or a vision_msgs Detection2DArray); raises DecodeError if malformed."""
    if hasattr(msg, "detections"):
        return decode_detection2d_array(msg, classes)
    t = decode_table(msg, DET2D_COLUMNS, "2D detection table")
    c = t.columns
    boxes = np.stack([c[k] for k in ("x1", "y1", "x2", "y2")], axis=1)
    labels = (classes or get_class_map()).to_core(c["class_id"])
    return finish_2d(boxes, c["score"], labels, t.stamp, t.frame_id)
