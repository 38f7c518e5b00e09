"""Tracks table (`~/tracks`): PointCloud2, one point per track, fields mirroring vision_msgs Detection3D."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fusion_poly_ros.core.preprocess import drop_rows
from fusion_poly_ros.core.types import Tracks

from .backend import resolve_types
from .classes import ClassMap, get_class_map
from .pointcloud import INT32, UINT8, UINT32, Column, decode_table, float_column, layout, table_cdr, table_message
from .transforms import quat_to_yaw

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
    return table_message(resolve_types(types), TRACK_COLUMNS, *track_rows(tracks, classes), stamp, frame_id)


def encode_tracks_cdr(tracks: Tracks, stamp: float, frame_id: str, classes: ClassMap | None = None) -> bytes:
    """The CDR bytes of encode_tracks' message, without building it (what the node publishes)."""
    return table_cdr(TRACK_COLUMNS, *track_rows(tracks, classes), stamp, frame_id)


# TRACK_COLUMNS packed as 18 little-endian 4-byte words per row (update_kind: the low byte of the last)
_FLOAT_WORDS = {"score": 2, "x": 3, "qx": 6, "qz": 8, "qw": 9, "w": 10, "vx": 13}
assert layout(TRACK_COLUMNS) == ([(c.name, 4 * k, c.datatype) for k, c in enumerate(TRACK_COLUMNS)], 72)


def track_rows(tracks: Tracks, classes: ClassMap | None = None) -> tuple[int, bytes]:
    """Row count and the packed TRACK_COLUMNS rows of `tracks` (ids must fit in uint32)."""
    ids = np.asarray(tracks.id, dtype=np.int64)
    if ids.size and (ids.min() < 0 or ids.max() >= 2 ** 32):
        raise ValueError("tracks table: track ids must fit in uint32 [0, 2**32)")
    b, w = tracks.boxes, _FLOAT_WORDS
    rows = np.empty((len(ids), len(TRACK_COLUMNS)), dtype="<f4")
    words = rows.view("<u4")
    words[:, 0] = ids
    rows.view("<i4")[:, 1] = (classes or get_class_map()).to_wire(tracks.label)
    rows[:, w["score"]] = tracks.score
    rows[:, w["x"]:w["x"] + 3] = b[:, :3]
    rows[:, w["qx"]:w["qz"]] = 0.0
    half = 0.5 * np.asarray(b[:, 6], dtype=np.float64)         # yaw_to_quat's pure-z quaternion
    rows[:, w["qz"]] = np.sin(half)
    rows[:, w["qw"]] = np.cos(half)
    rows[:, w["w"]:w["w"] + 3] = b[:, 3:6]
    rows[:, w["vx"]:w["vx"] + 2] = tracks.velocity
    words[:, 15] = tracks.age
    words[:, 16] = tracks.hits
    words[:, 17] = np.asarray(tracks.update_kind).astype(np.uint8)
    return len(ids), rows.tobytes()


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
