"""Keyframe pre-processing: input validation, 3D-2D fusion into mixed / pure-3D / pure-2D, score filter, scale-NMS."""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from .assignment import CameraDetections, concat_dets, match_image_boxes
from .config import ClassParams
from .coverage import covered_from_valid
from .association_kernels import nms_keep_kernel
from .kernels import rows_valid_kernel
from .projection import project_into
from .types import CLASSES, CameraView, Detections2D, Detections3D


@dataclass
class FusedDetections:
    """The three detection groups of a sync tick."""

    mix: Detections3D
    mix_s2d: np.ndarray          # (K,) max 2D score over the camera partners
    mix_camera: np.ndarray       # (K,) index into the tick's cameras of the largest-area partner
    mix_box2d: np.ndarray        # (K, 4) that partner's 2D box
    pure3d: Detections3D
    pure2d: tuple[Detections2D, ...]   # per camera, unmatched 2D detections
    pure3d_covered: np.ndarray | None = None   # (P,) some tick camera could have seen the pure-3D row


def invalid_rows_3d(boxes: np.ndarray, velocity: np.ndarray, score: np.ndarray,
                    label: np.ndarray) -> dict[str, np.ndarray]:
    """The failing rows per reason, in the order a row is attributed (the reasons of docs/node.md)."""
    return {"non_finite": ~(np.isfinite(boxes).all(1) & np.isfinite(velocity).all(1) & np.isfinite(score)),
            "non_positive_size": ~(boxes[:, 3:6] > 0).all(1),
            "unknown_class": ~((label >= 0) & (label < len(CLASSES))),
            "score_out_of_range": ~((score >= 0) & (score <= 1))}


def invalid_rows_2d(boxes: np.ndarray, score: np.ndarray, label: np.ndarray) -> dict[str, np.ndarray]:
    """The failing 2D rows per reason, in the order a row is attributed (the reasons of docs/node.md)."""
    return {"non_finite": ~(np.isfinite(boxes).all(1) & np.isfinite(score)),
            "empty_box": ~((boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])),
            "unknown_class": ~((label >= 0) & (label < len(CLASSES))),
            "score_out_of_range": ~((score >= 0) & (score <= 1))}


def rows_valid_3d(boxes: np.ndarray, velocity: np.ndarray, score: np.ndarray, label: np.ndarray) -> bool:
    """Whether no row fails a check of invalid_rows_3d (one compiled pass; the usual case). False for arrays of
    inconsistent shapes, which the caller's numpy path then handles."""
    n = len(boxes)
    if np.shape(boxes) != (n, 7) or np.shape(velocity) != (n, 2) or np.shape(score) != (n,) or np.shape(label) != (n,):
        return False
    return rows_valid_kernel(np.ascontiguousarray(boxes, np.float64), np.ascontiguousarray(velocity, np.float64),
                             np.ascontiguousarray(score, np.float64), np.ascontiguousarray(label, np.int64),
                             len(CLASSES), False)


def rows_valid_2d(boxes: np.ndarray, score: np.ndarray, label: np.ndarray) -> bool:
    """Whether no row fails a check of invalid_rows_2d (one compiled pass; the usual case; False for
    inconsistent shapes, as rows_valid_3d)."""
    n = len(boxes)
    if np.shape(boxes) != (n, 4) or np.shape(score) != (n,) or np.shape(label) != (n,):
        return False
    return rows_valid_kernel(np.ascontiguousarray(boxes, np.float64), np.empty((len(boxes), 0)),
                             np.ascontiguousarray(score, np.float64), np.ascontiguousarray(label, np.int64),
                             len(CLASSES), True)


def drop_rows(n: int, checks: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, int]]:
    """Rows failing no check, and per reason the count of rows whose first failing check it is (dict order)."""
    remaining = np.ones(n, dtype=bool)
    dropped: dict[str, int] = {}
    if not np.logical_or.reduce(list(checks.values()), initial=False).any():   # the usual case: all rows pass
        return remaining, dropped
    for reason, bad in checks.items():
        hit = remaining & bad
        count = int(np.count_nonzero(hit))
        if count:
            dropped[reason] = count
            remaining &= ~hit
    return remaining, dropped


def validate_3d(dets: Detections3D, drops: Counter) -> Detections3D:
    """Drop invalid rows (invalid_rows_3d), counted in `drops` as 3d_<reason>."""
    if rows_valid_3d(dets.boxes, dets.velocity, dets.score, dets.label):
        return dets
    keep, dropped = drop_rows(len(dets), invalid_rows_3d(dets.boxes, dets.velocity, dets.score, dets.label))
    drops.update({f"3d_{reason}": n for reason, n in dropped.items()})
    return dets if keep.all() else dets.subset(keep)


def validate_2d(dets: Detections2D, drops: Counter) -> Detections2D:
    """Drop invalid 2D rows (invalid_rows_2d), counted in `drops` as 2d_<reason>."""
    if rows_valid_2d(dets.boxes, dets.score, dets.label):
        return dets
    keep, dropped = drop_rows(len(dets), invalid_rows_2d(dets.boxes, dets.score, dets.label))
    drops.update({f"2d_{reason}": n for reason, n in dropped.items()})
    return dets if keep.all() else dets.subset(keep)


def fuse(dets: Detections3D, cameras: tuple[CameraView, ...], params: ClassParams,
         integer_projection: bool, stats: Counter | None = None) -> FusedDetections:
    """Per camera, match projected 3D boxes to 2D boxes by IoU (per-class cost limits); group the results."""
    box2d, valid = project_into(dets.boxes, cameras, integer_projection)     # (C, N, 4), (C, N)
    d2 = concat_dets([cam.dets for cam in cameras])
    start = d2.start
    rows, cols, cam = match_image_boxes(box2d, valid, dets.label, params.fusion_thre[dets.label], d2,
                                        params.fusion_thre[d2.label], stats)
    order = np.lexsort((rows, dets.label[rows], cam))   # per camera: class order, then 3D index, as the reference
    pairs = np.stack([rows[order], cam[order], (start[cam] + cols)[order]], axis=1)
    matched = np.zeros(len(d2.label), dtype=bool)
    matched[pairs[:, 2]] = True
    pure2d = tuple(cam.dets.subset(~matched[start[c]:start[c + 1]]) if len(dets) else cam.dets
                   for c, cam in enumerate(cameras))
    out = _group(dets, d2, pairs, pure2d)
    is_mix = np.zeros(len(dets), dtype=bool)
    is_mix[pairs[:, 0]] = True
    out.pure3d_covered = covered_from_valid(valid.reshape(len(cameras), len(dets)))[~is_mix]
    return out


def _group(dets: Detections3D, d2: CameraDetections, pairs: np.ndarray, pure2d: tuple[Detections2D, ...]
           ) -> FusedDetections:
    """Mix rows keep every partner (pairs of (3D row, camera, row of the cameras' concatenated 2D detections
    `d2`)): max 2D score, and the largest-area partner for GAAM."""
    n = len(dets)
    det_idx, cam_idx, d2_idx = pairs.T
    box2d, score2d = d2.boxes[d2_idx], d2.score[d2_idx]
    area = (box2d[:, 2] - box2d[:, 0]) * (box2d[:, 3] - box2d[:, 1])
    uniq, first = np.unique(det_idx, return_index=True)
    mix_ids = uniq[np.argsort(first, kind="stable")]   # first-insertion order
    s2d = np.zeros(n)
    np.maximum.at(s2d, det_idx, score2d)
    best = np.lexsort((np.arange(len(pairs)), -area, det_idx))   # per det: largest area, first on ties
    best = best[np.r_[True, det_idx[best][1:] != det_idx[best][:-1]]] if len(best) else best
    best_of = np.zeros(n, np.int64)
    best_of[det_idx[best]] = best
    is_mix = np.zeros(n, dtype=bool)
    is_mix[mix_ids] = True
    pick = best_of[mix_ids]
    return FusedDetections(
        mix=dets.subset(mix_ids), mix_s2d=s2d[mix_ids], mix_camera=cam_idx[pick] if len(pick) else pick,
        mix_box2d=box2d[pick], pure3d=dets.subset(~is_mix), pure2d=pure2d)


def score_filter(dets: Detections3D, params: ClassParams, covered: np.ndarray | None = None) -> Detections3D:
    """Keep rows with score strictly above the class threshold (see `score_mask`)."""
    return dets.subset(score_mask(dets, params, covered))


def score_mask(dets: Detections3D, params: ClassParams, covered: np.ndarray | None = None) -> np.ndarray:
    """Rows scoring strictly above `sf_thre_3d`, or above `sf_thre_3d_uncovered` where `covered` is False
    (rows that no camera of the tick could have confirmed); all rows count as covered if it is None."""
    thre = params.sf_thre_3d[dets.label]
    if covered is not None:
        thre = np.where(covered, thre, params.sf_thre_3d_uncovered[dets.label])
    return dets.score > thre


def scale_nms(dets: Detections3D, params: ClassParams, gate: float) -> Detections3D:
    """Per-class greedy NMS on boxes scaled by the class factor; rows ordered by class, then score."""
    return dets.subset(scale_nms_index(dets, params, gate))


def scale_nms_index(dets: Detections3D, params: ClassParams, gate: float) -> np.ndarray:
    """Indices of the rows `scale_nms` keeps, in its order: per class, by falling score, a row is dropped when
    a kept row ranked before it has its centre within `gate` and a similarity above `nms_thre` (boxes scaled by
    `nms_scale`; `nms_metric`: A-gIoU or exact IoU in BEV)."""
    order = np.lexsort((-dets.score, dets.label))
    boxes, label = dets.boxes[order], dets.label[order].astype(np.int64)
    boxes[:, 3:6] *= params.nms_scale[label][:, None]
    exact = np.array([m == "iou_bev" for m in params.nms_metric])
    thre = np.array(params.nms_thre, dtype=np.float64)                  # writeable, as the warmed signature
    return order[nms_keep_kernel(boxes, label, float(gate), exact, thre)]
