"""FACM: the frequency-aware cascade matching of detections to predicted tracks."""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from .assignment import assign, concat_dets, match_image_boxes
from .association_kernels import gated_cost_kernel
from .projection import at_camera_stamps, project_into
from .types import CameraView, Detections2D, Detections3D


@dataclass
class CameraMatches:
    """2D matches of tracks, at most one detection per (track, camera)."""

    track: np.ndarray    # (K,) track row
    camera: np.ndarray   # (K,) camera index
    det: np.ndarray      # (K,) 2D detection index in that camera's list
    score: np.ndarray    # (K,) 2D score

    @classmethod
    def empty(cls) -> "CameraMatches":
        z = np.zeros(0, np.int64)
        return cls(z, z, z, np.zeros(0))

    def best_score(self, n_tracks: int) -> np.ndarray:
        """(n_tracks,) max 2D score over cameras (0 where unmatched)."""
        out = np.zeros(n_tracks)
        np.maximum.at(out, self.track, self.score)
        return out


def gated_cost_3d(dets: np.ndarray, det_label: np.ndarray, tracks: np.ndarray, track_label: np.ndarray,
                  metric: tuple[str, ...], gate: float) -> np.ndarray:
    """(N, M) cost 1 - A-gIoU (each detection row's class metric: 3D, or BEV e.g. for buses) for same-class
    pairs with centres closer than `gate`, +inf elsewhere; the similarity is computed for those pairs only
    (compiled: `association_kernels.gated_cost_kernel`)."""
    bev = np.array([m == "agiou_bev" for m in metric])
    return gated_cost_kernel(np.ascontiguousarray(dets, dtype=np.float64), np.ascontiguousarray(det_label),
                             np.ascontiguousarray(tracks, dtype=np.float64), np.ascontiguousarray(track_label),
                             bev, float(gate))


def match_3d(dets: Detections3D, track_boxes: np.ndarray, track_label: np.ndarray, limit: np.ndarray,
             metric: tuple[str, ...], gate: float, stats: Counter | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Stage 1/2: per-class cost limits on 1 - A-gIoU, class and centre-distance gates."""
    if len(dets) == 0 or len(track_boxes) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    cost = gated_cost_3d(dets.boxes, dets.label, track_boxes, track_label, metric, gate)
    return assign(cost, limit[dets.label], limit[track_label], stats=stats, components=True)


def match_2d(track_boxes: np.ndarray, track_label: np.ndarray, track_velocity: np.ndarray,
             cameras: tuple[CameraView, ...], dets2d: tuple[Detections2D, ...], stamp: float,
             limit: np.ndarray, time_shift: bool, integer: bool, stats: Counter | None = None) -> CameraMatches:
    """Stage 3 and async ticks: project tracks into each camera (at its own stamp) and match by 2D IoU."""
    if len(track_boxes) == 0 or not cameras:
        return CameraMatches.empty()
    projected = project_tracks(track_boxes, track_velocity, cameras, stamp, time_shift, integer)
    return match_projected(projected, track_label, dets2d, limit, stats)


def project_tracks(track_boxes: np.ndarray, track_velocity: np.ndarray, cameras: tuple[CameraView, ...],
                   stamp: float, time_shift: bool, integer: bool) -> tuple[np.ndarray, np.ndarray]:
    """The tracks' image boxes (C, N, 4) and validity (C, N) in each camera, with time_shift at the camera's own
    stamp (the box moved by its velocity times camera stamp - `stamp`)."""
    boxes = at_camera_stamps(track_boxes, track_velocity, cameras, stamp) if time_shift else track_boxes
    return project_into(boxes, cameras, integer)


def match_projected(projected: tuple[np.ndarray, np.ndarray], track_label: np.ndarray,
                    dets2d: tuple[Detections2D, ...], limit: np.ndarray,
                    stats: Counter | None = None) -> CameraMatches:
    """`match_2d` of tracks already projected (`project_tracks`) into the cameras of `dets2d`."""
    box2d, valid = projected
    dets = concat_dets(dets2d)
    rows, cols, cam = match_image_boxes(box2d, valid, track_label, limit[track_label], dets, limit[dets.label],
                                        stats)
    return CameraMatches(rows, cam, cols, dets.score[dets.start[cam] + cols])
