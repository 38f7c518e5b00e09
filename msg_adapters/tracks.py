"""Tracks table (`~/tracks`): PointCloud2, one point per track, fields mirroring vision_msgs Detection3D."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fusion_poly_ros.core.preprocess import drop_rows
from fusion_poly_ros.core.types import Tracks

from .backend import resolve_types
from .classes import ClassMap, get_class_map
from .pointcloud import INT32, UINT8, UINT32, Column, decode_table, encode_table, float_column
from .transforms import quat_to_yaw, yaw_to_quat

TRACK_COLUMNS = (
    Column("id", UINT32, (UINT32,)),
    Column("class_id", INT32, (INT32,)),
    float_column("score"),
    float_column("x"), float_column("y"), float_column("z"),
    float_column("qx"), float_column("qy"), float_column("qz"), float_column("qw"),
    float_column("w"), float_column("l"), float_column("h"),
    float_column("vx"), float_column("vy"),
    Column("age", UINT32, (UINT32,)),
    Column("hits", UINT32, (UINT32,)),
    Column("update_kind", UINT8, (UINT8,)),
)


@dataclass(frozen=True)
class DecodedTracks:
    """Tracks from a tracks table, with its header and counts of dropped rows."""

    tracks: Tracks
    stamp: float
    frame_id: str
    dropped: dict[str, int] = field(default_factory=dict)


def encode_tracks(tracks: Tracks, stamp: float, frame_id: str, types: Any = None,
                  classes: ClassMap | None = None) -> Any:
    """PointCloud2 tracks table; yaw becomes a pure-z quaternion; ids must fit in uint32."""
    ids = np.asarray(tracks.id, dtype=np.int64)
    if ids.size and (ids.min() < 0 or ids.max() >= 2 ** 32):
        raise ValueError("tracks table: track ids must fit in uint32 [0, 2**32)")
    b = tracks.boxes
    q = yaw_to_quat(b[:, 6])
    values = {
        "id": ids, "class_id": (classes or get_class_map()).to_wire(tracks.label), "score": tracks.score,
        "x": b[:, 0], "y": b[:, 1], "z": b[:, 2], "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3],
        "w": b[:, 3], "l": b[:, 4], "h": b[:, 5], "vx": tracks.velocity[:, 0], "vy": tracks.velocity[:, 1],
        "age": tracks.age, "hits": tracks.hits, "update_kind": tracks.update_kind,
    }
    return encode_table(resolve_types(types), TRACK_COLUMNS, values, stamp, frame_id)


def decode_tracks(msg: Any, classes: ClassMap | None = None) -> DecodedTracks:
    """Tracks from a tracks table; rows with non-finite values or unknown classes are dropped and counted."""
    t = decode_table(msg, TRACK_COLUMNS, "tracks table")
    c = t.columns
    quat = np.stack([c["qx"], c["qy"], c["qz"], c["qw"]], axis=1)
    with np.errstate(invalid="ignore", over="ignore"):     # garbage rows become non-finite and are dropped
        yaw = quat_to_yaw(quat)
    boxes = np.stack([c["x"], c["y"], c["z"], c["w"], c["l"], c["h"], yaw], axis=1)
    vel = np.stack([c["vx"], c["vy"]], axis=1)
    labels = (classes or get_class_map()).to_core(c["class_id"])
    keep, dropped = drop_rows(t.rows, {
        "non_finite": ~(np.isfinite(boxes).all(1) & np.isfinite(vel).all(1) & np.isfinite(quat).all(1)
                        & np.isfinite(c["score"])),
        "unknown_class": labels < 0,
    })
    tracks = Tracks(
        id=c["id"][keep], label=labels[keep], score=c["score"][keep], boxes=boxes[keep], velocity=vel[keep],
        age=c["age"][keep], hits=c["hits"][keep], update_kind=c["update_kind"][keep].astype(np.int8))
    return DecodedTracks(tracks, t.stamp, t.frame_id, dropped)
