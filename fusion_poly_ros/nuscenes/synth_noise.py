"""Detector simulators of the synthetic dataset: noisy 3D boxes at keyframes and 2D boxes per image.

Per-class arrays follow the tracker class order (bicycle, bus, car, motorcycle, pedestrian, trailer,
truck). Pedestrians and bicycles get the largest yaw and position noise, the most yaw flips and the
most duplicates; the camera detector keeps a higher recall at long range than the 3D detector.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion_poly_ros.core.types import CLASS_INDEX, Detections2D, Detections3D

from .synth_world import MEAN_SIZE

# 3D detector. Recall p0 / (1 + (r / r_half)^4), then scaled by visibility.
P3 = np.array([0.82, 0.93, 0.96, 0.86, 0.90, 0.78, 0.91])
R3 = np.array([38.0, 75.0, 70.0, 48.0, 42.0, 65.0, 70.0])
POS3 = np.array([0.15, 0.18, 0.10, 0.12, 0.10, 0.25, 0.15])      # m, grows with range
SIZE3 = np.array([0.10, 0.06, 0.05, 0.08, 0.10, 0.10, 0.08])     # relative
YAW3 = np.array([0.15, 0.04, 0.04, 0.10, 0.30, 0.08, 0.05])      # rad
FLIP3 = np.array([0.06, 0.02, 0.02, 0.04, 0.12, 0.05, 0.03])     # yaw off by pi
VEL3 = np.array([0.30, 0.20, 0.15, 0.30, 0.25, 0.15, 0.20])      # m/s, grows with speed
LOGIT3 = np.array([0.6, 1.4, 2.0, 0.9, 1.3, 0.5, 1.2])           # score miscalibration per class
DUP3 = np.array([0.06, 0.05, 0.03, 0.05, 0.08, 0.05, 0.04])
FP3_RATE = 6.0
FP_CLASS_WEIGHT = np.array([0.08, 0.03, 0.35, 0.05, 0.32, 0.05, 0.12])

# 2D detector.
P2 = np.array([0.86, 0.95, 0.96, 0.88, 0.91, 0.86, 0.93])
R2 = np.array([60.0, 110.0, 100.0, 70.0, 65.0, 100.0, 105.0])
PIX2 = np.array([0.06, 0.03, 0.03, 0.05, 0.06, 0.04, 0.03])       # pixel noise per box dimension
LOGIT2 = np.array([0.8, 1.6, 2.0, 1.0, 1.2, 0.8, 1.4])
FP2_RATE = 0.7
SCORE2_MIN = 0.05     # the 2D detector's test score threshold

# Class confusion: true class -> [(reported class, probability)].
_CONFUSION = {
    "bicycle": [("motorcycle", 0.06)], "motorcycle": [("bicycle", 0.05)], "bus": [("truck", 0.05)],
    "truck": [("car", 0.03), ("bus", 0.02)], "car": [("truck", 0.02)], "trailer": [("truck", 0.06)],
}
CONFUSION = np.eye(7)
for _true, _alts in _CONFUSION.items():
    for _alt, _p in _alts:
        CONFUSION[CLASS_INDEX[_true], CLASS_INDEX[_alt]] = _p
        CONFUSION[CLASS_INDEX[_true], CLASS_INDEX[_true]] -= _p

ATTRIBUTE_DEFAULT = ("cycle.with_rider", "vehicle.moving", "vehicle.moving", "cycle.with_rider",
                     "pedestrian.moving", "vehicle.parked", "vehicle.moving")


@dataclass(frozen=True)
class Snapshot:
    """Ground truth seen by a detector at one instant."""

    boxes: np.ndarray      # (N, 7)
    velocity: np.ndarray   # (N, 2)
    label: np.ndarray      # (N,)
    dist: np.ndarray       # (N,) from the sensor
    visible: np.ndarray    # (N,) visible fraction
    points: np.ndarray     # (N,) LiDAR points (3D only; zeros otherwise)
    attribute: tuple[str, ...]


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def _relabel(rng: np.random.Generator, label: np.ndarray) -> np.ndarray:
    cum = np.cumsum(CONFUSION[label], axis=1)
    return np.minimum((rng.random(len(label))[:, None] > cum).sum(1), 6)


def detect_3d(rng: np.random.Generator, gt: Snapshot, ego_xy: np.ndarray) -> tuple[Detections3D, list[str]]:
    """Noisy 3D detections (with attribute names), sorted by descending score."""
    c = gt.label
    p = P3[c] / (1 + (gt.dist / R3[c]) ** 4) * (0.3 + 0.7 * gt.visible)
    p = np.where(gt.points == 0, 0.1 * p, p)
    hit = rng.random(len(c)) < p
    tp = _noisy_3d(rng, gt, hit)
    attrs = [gt.attribute[i] for i in np.flatnonzero(hit)]
    dup = rng.random(len(tp)) < DUP3[tp.label]
    dups = _duplicates(rng, tp.subset(dup))
    fps = _false_positives_3d(rng, ego_xy)
    dets = _concat_3d([tp, dups, fps])
    attrs += [a for a, d in zip(attrs, dup) if d] + [ATTRIBUTE_DEFAULT[k] for k in fps.label]
    order = np.argsort(-dets.score, kind="stable")
    return dets.subset(order), [attrs[i] for i in order]


def _noisy_3d(rng, gt: Snapshot, hit: np.ndarray) -> Detections3D:
    b, v, c = gt.boxes[hit].copy(), gt.velocity[hit].copy(), gt.label[hit]
    r, vis, pts = gt.dist[hit], gt.visible[hit], gt.points[hit]
    n = len(c)
    sigma = POS3[c] * (1 + r / 30) * (1 + 1.5 / np.sqrt(pts + 1))
    b[:, :2] += rng.normal(0, 1, (n, 2)) * sigma[:, None]
    b[:, 2] += rng.normal(0, 0.08, n)
    b[:, 3:6] *= np.exp(rng.normal(0, 1, (n, 3)) * SIZE3[c][:, None])
    b[:, 6] += rng.normal(0, 1, n) * YAW3[c] + np.pi * (rng.random(n) < FLIP3[c])
    b[:, 6] = np.mod(b[:, 6] + np.pi, 2 * np.pi) - np.pi
    speed = np.hypot(v[:, 0], v[:, 1])
    v += rng.normal(0, 1, (n, 2)) * (VEL3[c] + 0.03 * speed)[:, None]
    score = _sigmoid(LOGIT3[c] + 1.2 * (vis - 0.5) - r / 25 + rng.normal(0, 0.9, n))
    return Detections3D(b, v, score, _relabel(rng, c))


def _duplicates(rng, src: Detections3D) -> Detections3D:
    b = src.boxes.copy()
    b[:, :2] += rng.normal(0, 0.5, (len(b), 2))
    b[:, 6] += rng.normal(0, 0.2, len(b))
    return Detections3D(b, src.velocity, src.score * rng.uniform(0.2, 0.6, len(b)), src.label)


def _false_positives_3d(rng, ego_xy: np.ndarray) -> Detections3D:
    n = rng.poisson(FP3_RATE)
    c = rng.choice(7, size=n, p=FP_CLASS_WEIGHT)
    r, a = rng.uniform(3.0, 55.0, n), rng.uniform(-np.pi, np.pi, n)
    b = np.zeros((n, 7))
    b[:, 0], b[:, 1] = ego_xy[0] + r * np.cos(a), ego_xy[1] + r * np.sin(a)
    b[:, 3:6] = MEAN_SIZE[c] * np.exp(rng.normal(0, 0.1, (n, 3)))
    b[:, 2] = b[:, 5] / 2
    b[:, 6] = rng.uniform(-np.pi, np.pi, n)
    return Detections3D(b, rng.normal(0, 0.5, (n, 2)), _sigmoid(-2.2 + rng.normal(0, 1.0, n)), c)


def _concat_3d(parts: list[Detections3D]) -> Detections3D:
    return Detections3D(np.concatenate([p.boxes for p in parts]), np.concatenate([p.velocity for p in parts]),
                        np.concatenate([p.score for p in parts]), np.concatenate([p.label for p in parts]))


def detect_statics(rng: np.random.Generator, statics: np.ndarray,
                   ego_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Detections of the untracked static objects: (indices into `statics`, noisy boxes, scores)."""
    d = np.hypot(statics[:, 0] - ego_xy[0], statics[:, 1] - ego_xy[1])
    idx = np.flatnonzero((d < 45.0) & (rng.random(len(statics)) < 0.7))
    boxes = statics[idx].copy()
    boxes[:, :2] += rng.normal(0, 0.1, (len(idx), 2))
    return idx, boxes, _sigmoid(rng.normal(0.0, 1.0, len(idx)))


def detect_2d(rng: np.random.Generator, gt: Snapshot, box2d: np.ndarray, truncation: np.ndarray,
              width: int, height: int) -> Detections2D:
    """Noisy image boxes of the GT boxes projected into one image, plus false positives.

    `box2d` is the clipped projection (N, 4); `truncation` the fraction of the unclipped box inside the image.
    """
    c = gt.label
    size = np.stack([box2d[:, 2] - box2d[:, 0], box2d[:, 3] - box2d[:, 1]], axis=1)
    p = P2[c] / (1 + (gt.dist / R2[c]) ** 4) * (0.2 + 0.8 * gt.visible) * (0.5 + 0.5 * truncation)
    p = np.where(size[:, 1] < 8.0, 0.3 * p, p)
    hit = rng.random(len(c)) < p
    b, c, size = box2d[hit].copy(), c[hit], size[hit]
    sigma = 1.0 + PIX2[c][:, None] * size
    b += rng.normal(0, 1, b.shape) * np.concatenate([sigma, sigma], axis=1)
    logit = LOGIT2[c] + 0.8 * np.log(np.maximum(size[:, 1], 1.0) / 40) + 1.5 * (gt.visible[hit] - 0.5)
    score = _sigmoid(logit + rng.normal(0, 0.7, len(c)))
    fb, fs, fc = _false_positives_2d(rng, width, height)
    boxes = _clip_boxes(np.concatenate([b, fb]), width, height)
    dets = Detections2D(boxes, np.concatenate([score, fs]), np.concatenate([_relabel(rng, c), fc]))
    ok = (dets.score >= SCORE2_MIN) & (boxes[:, 2] - boxes[:, 0] >= 2) & (boxes[:, 3] - boxes[:, 1] >= 2)
    return dets.subset(ok)


def _false_positives_2d(rng, width: int, height: int):
    n = rng.poisson(FP2_RATE)
    c = rng.choice(7, size=n, p=FP_CLASS_WEIGHT)
    h = rng.uniform(20.0, 220.0, n)
    w = h * np.where(c == CLASS_INDEX["pedestrian"], 0.45, rng.uniform(0.8, 2.2, n))
    cx, cy = rng.uniform(0, width, n), rng.uniform(0.35 * height, 0.75 * height, n)
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    return boxes, _sigmoid(-1.8 + rng.normal(0, 1.0, n)), c


def _clip_boxes(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    out = boxes.copy()
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0, width)
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0, height)
    return out


def lidar_points(rng: np.random.Generator, boxes: np.ndarray, origin: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """(N,) LiDAR points on each box: its side profile over range squared, times the visible fraction.

    A box less than 10% visible gets none (so the devkit drops it from the evaluation).
    """
    rel = boxes[:, :2] - origin[:2]
    dist = np.maximum(np.hypot(rel[:, 0], rel[:, 1]), 2.0)
    alpha = boxes[:, 6] - np.arctan2(rel[:, 1], rel[:, 0])
    profile = boxes[:, 5] * (boxes[:, 4] * np.abs(np.sin(alpha)) + boxes[:, 3] * np.abs(np.cos(alpha)))
    pts = rng.poisson(9000.0 * profile / dist ** 2 * visible)
    return np.where(visible < 0.1, 0, pts)
