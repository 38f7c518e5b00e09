"""RViz markers for tracks (`~/markers`, visualization_msgs/MarkerArray).

Per track: a CUBE (ns "boxes", class colour), a TEXT_VIEW_FACING label "class id score" (ns "labels") and an
ARROW from the centre to centre + velocity * 1 s (ns "velocity"). Marker id = track id mod 2**31 in every ns.
`MarkerPublisherState` remembers which ids it published and emits DELETE markers for tracks that disappeared,
so no ghosts remain; after `reset()` the next array starts with one DELETEALL.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from fusion_poly_ros.core.types import CLASSES, Tracks

from .backend import make_header, resolve_types
from .transforms import yaw_to_quat

ARROW, CUBE, TEXT_VIEW_FACING = 0, 1, 9
ADD, DELETE, DELETEALL = 0, 2, 3
NAMESPACES = ("boxes", "labels", "velocity")

# RGB per core class (CLASSES order: bicycle bus car motorcycle pedestrian trailer truck); grey if unknown.
PALETTE = np.array([
    [0.90, 0.60, 0.00], [0.80, 0.10, 0.10], [0.00, 0.45, 0.90], [0.60, 0.20, 0.80],
    [0.10, 0.75, 0.20], [0.55, 0.35, 0.15], [0.95, 0.90, 0.10],
])
UNKNOWN_COLOUR = np.array([0.6, 0.6, 0.6])


def class_colours(labels: np.ndarray) -> np.ndarray:
    """(N, 3) RGB for core labels."""
    labels = np.asarray(labels, dtype=np.int64)
    ok = (labels >= 0) & (labels < len(PALETTE))
    return np.where(ok[:, None], PALETTE[np.clip(labels, 0, len(PALETTE) - 1)], UNKNOWN_COLOUR)


def marker_ids(track_ids: np.ndarray) -> np.ndarray:
    """int32-safe marker ids derived from track ids."""
    return np.mod(np.asarray(track_ids, dtype=np.int64), 2 ** 31)


class MarkerPublisherState:
    """Builds MarkerArrays for successive track sets, deleting markers of tracks that ended."""

    def __init__(self, types: Any = None, box_alpha: float = 0.5, text_height: float = 0.8,
                 lifetime: float = 0.0) -> None:
        self.types = resolve_types(types)
        self.box_alpha, self.text_height, self.lifetime = box_alpha, text_height, lifetime
        self._live: set[int] = set()
        self._clear_next = False

    def reset(self) -> None:
        """Forget published markers; the next array starts with a DELETEALL."""
        self._live.clear()
        self._clear_next = True

    def build(self, tracks: Tracks, stamp: float, frame_id: str) -> Any:
        """MarkerArray: [DELETEALL after reset] + DELETE for ended tracks + CUBE/TEXT/ARROW per track."""
        types = self.types
        header = make_header(types, stamp, frame_id)
        ids = marker_ids(tracks.id)
        markers = []
        if self._clear_next:
            markers.append(types.new("visualization_msgs/msg/Marker", header=header, action=DELETEALL))
            self._clear_next = False
        gone = sorted(self._live.difference(ids.tolist()))
        markers += [types.new("visualization_msgs/msg/Marker", header=header, ns=ns, id=i, action=DELETE)
                    for ns in NAMESPACES for i in gone]
        markers += self._track_markers(tracks, ids, header)
        self._live = set(ids.tolist())
        return types.new("visualization_msgs/msg/MarkerArray", markers=markers)

    def _track_markers(self, tracks: Tracks, ids: np.ndarray, header: Any) -> list:
        if not len(tracks):
            return []
        new = self.types.new
        b = tracks.boxes
        quat = yaw_to_quat(b[:, 6]).tolist()
        centre = b[:, :3].tolist()
        size = b[:, [4, 3, 5]].tolist()                       # marker x along heading = l, y = w, z = h
        text_pos = np.column_stack([b[:, :2], b[:, 2] + 0.5 * b[:, 5] + self.text_height]).tolist()
        tip = np.column_stack([b[:, :2] + tracks.velocity, b[:, 2]]).tolist()
        rgb = class_colours(tracks.label).tolist()
        texts = [f"{CLASSES[c] if 0 <= c < len(CLASSES) else 'unknown'} {i} {s:.2f}"
                 for c, i, s in zip(tracks.label.tolist(), tracks.id.tolist(), tracks.score.tolist())]
        life = new("builtin_interfaces/msg/Duration", sec=int(self.lifetime),
                   nanosec=int(round((self.lifetime % 1) * 1e9)))

        def point(p):
            return new("geometry_msgs/msg/Point", x=p[0], y=p[1], z=p[2])

        def pose(p, q=(0.0, 0.0, 0.0, 1.0)):
            return new("geometry_msgs/msg/Pose", position=point(p),
                       orientation=new("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]))

        def colour(c, a):
            return new("std_msgs/msg/ColorRGBA", r=c[0], g=c[1], b=c[2], a=a)

        def vec(x, y, z):
            return new("geometry_msgs/msg/Vector3", x=x, y=y, z=z)

        def marker(ns, mid, kind, **kw):
            return new("visualization_msgs/msg/Marker", header=header, ns=ns, id=mid, type=kind, action=ADD,
                       lifetime=life, **kw)

        out = []
        for k, mid in enumerate(ids.tolist()):
            out.append(marker("boxes", mid, CUBE, pose=pose(centre[k], quat[k]), scale=vec(*size[k]),
                              color=colour(rgb[k], self.box_alpha)))
            out.append(marker("labels", mid, TEXT_VIEW_FACING, pose=pose(text_pos[k]),
                              scale=vec(0.0, 0.0, self.text_height), color=colour(rgb[k], 1.0), text=texts[k]))
            out.append(marker("velocity", mid, ARROW, pose=pose((0.0, 0.0, 0.0)), points=[point(centre[k]),
                              point(tip[k])], scale=vec(0.15, 0.3, 0.3), color=colour(rgb[k], 1.0)))
        return out
