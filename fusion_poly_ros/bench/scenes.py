"""Deterministic synthetic detection streams for `fusion-poly bench`.

A world of moving objects around a driving ego is observed by a noisy 3D detector (true positives, near
duplicates and many low-score false positives) at 2 Hz and by the six nuScenes cameras (projected boxes with
edge noise, plus 2D false positives) at 4 Hz: one async tick between two sync ticks, every camera with its own
stamp. Everything is drawn from one numpy Generator with a fixed seed.
"""
from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fusion_poly_ros.core.projection import project_boxes
from fusion_poly_ros.core.types import CAMERAS, CLASS_INDEX, CLASSES, CameraView, Detections2D, Detections3D, Tick
from fusion_poly_ros.nuscenes.geometry import quaternion_matrix
from fusion_poly_ros.nuscenes.rig import CAMERA_RIG, IMAGE_HEIGHT, IMAGE_WIDTH

SYNC_PERIOD = 0.5          # s, LiDAR keyframes
LIDAR_SWEEP = 0.05         # s, one LiDAR revolution: cameras fire as the sweep passes them

IMAGE_SIZE = (IMAGE_WIDTH, IMAGE_HEIGHT)

# Per class: mean size (w, l, h), speed range of moving ones (m/s), share of parked / standing ones.
_SIZE = {"bicycle": (0.6, 1.7, 1.3), "bus": (2.9, 11.0, 3.5), "car": (1.95, 4.6, 1.75),
         "motorcycle": (0.8, 2.1, 1.5), "pedestrian": (0.68, 0.73, 1.77), "trailer": (2.9, 12.0, 3.9),
         "truck": (2.5, 7.0, 2.9)}
_SPEED = {"bicycle": (2.0, 6.0), "bus": (3.0, 10.0), "car": (3.0, 12.0), "motorcycle": (3.0, 12.0),
          "pedestrian": (0.5, 1.8), "trailer": (2.0, 8.0), "truck": (3.0, 10.0)}
_STILL = {"bicycle": 0.5, "bus": 0.3, "car": 0.45, "motorcycle": 0.5, "pedestrian": 0.2, "trailer": 0.7,
          "truck": 0.5}

# A detector's duplicates are mostly class confusions at the same place (car <-> truck, pedestrian -> bicycle).
_CONFUSED = np.array([CLASS_INDEX[c] for c in (
    "motorcycle", "truck", "truck", "bicycle", "bicycle", "truck", "car")])     # indexed by CLASSES


@dataclass(frozen=True)
class SceneSpec:
    """Densities and ranges of one benchmark scenario."""

    name: str
    objects: int                   # live objects kept around the ego
    class_mix: dict[str, float]    # class -> share of the objects
    false_mix: dict[str, float]    # class -> share of the 3D and 2D false positives
    ego_speed: float               # m/s along world +x
    lifetime: float                # s, mean object lifetime
    spawn_radius: float            # m, objects are born within this distance of the ego ...
    kill_radius: float             # ... and removed beyond this one
    detect_range: float            # m, 3D and 2D detectors see objects this close
    p_detect_3d: float             # recall of the 3D detector
    duplicates: float              # mean low-score class-confused duplicates per true positive
    false_3d: int                  # mean low-score 3D false positives per sync tick
    p_detect_2d: float             # recall of the 2D detector for projected objects
    false_2d: int                  # mean 2D false positives per camera and frame
    highway: bool = False          # objects drive along lanes parallel to the ego


# Class shares of the nuScenes tracking annotations (true objects) and of a detector's low-score boxes.
CITY_MIX = {"car": 0.58, "pedestrian": 0.25, "truck": 0.1, "trailer": 0.025, "bus": 0.02, "motorcycle": 0.015,
            "bicycle": 0.015}
FALSE_MIX = {"car": 0.5, "pedestrian": 0.35, "truck": 0.08, "trailer": 0.003, "bus": 0.02, "motorcycle": 0.02,
             "bicycle": 0.02}
SCENARIOS: dict[str, SceneSpec] = {
    "nuscenes": SceneSpec("nuscenes", objects=90, class_mix=CITY_MIX, false_mix=FALSE_MIX, ego_speed=1.0,
                          lifetime=200.0,
                          spawn_radius=55.0, kill_radius=70.0, detect_range=54.0, p_detect_3d=0.9,
                          duplicates=0.4, false_3d=205, p_detect_2d=0.9, false_2d=26),
    "sparse": SceneSpec("sparse", objects=14, class_mix={"car": 0.75, "truck": 0.2, "bus": 0.05},
                        false_mix={"car": 0.7, "truck": 0.2, "bus": 0.05, "motorcycle": 0.05},
                        ego_speed=28.0, lifetime=60.0, spawn_radius=80.0, kill_radius=100.0, detect_range=70.0,
                        p_detect_3d=0.95, duplicates=0.3, false_3d=25, p_detect_2d=0.9, false_2d=3, highway=True),
}
SCENARIOS["dense"] = replace(SCENARIOS["nuscenes"], name="dense", objects=3 * 90, false_3d=3 * 205,
                             false_2d=3 * 26)


@dataclass(frozen=True)
class RigCamera:
    name: str
    K: np.ndarray
    cam_to_ego: np.ndarray
    offset: float                   # s, exposure time relative to the LiDAR stamp


def load_rig(path: str | Path | None = None) -> tuple[RigCamera, ...]:
    """The six cameras in CAMERAS order: the synthetic dataset's nuScenes rig (nuscenes/rig.py), or one read
    from a rig JSON file."""
    if path is None:
        entries = [(n, CAMERA_RIG[n].intrinsic, CAMERA_RIG[n].rotation, CAMERA_RIG[n].translation) for n in CAMERAS]
    else:
        images = json.loads(Path(path).read_text())["images"]
        entries = [(im["file_name"].split("/")[1], np.array(im["cam_intrinsic"], dtype=np.float64),
                    im["cam2ego_rotation"], im["cam2ego_translation"]) for im in images]
        order = {name: i for i, name in enumerate(CAMERAS)}
        entries.sort(key=lambda e: order[e[0]])
    out = []
    for name, K, q, t in entries:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = quaternion_matrix(q), t
        azimuth = np.arctan2(T[1, 2], T[0, 2]) % (2 * np.pi)      # optical axis in the ego frame
        out.append(RigCamera(name, K, T, LIDAR_SWEEP * (azimuth / (2 * np.pi) - 0.5)))
    return tuple(out)


class Scene:
    """An endless deterministic stream of ticks: sync, async, sync, ... starting at stamp 0."""

    def __init__(self, spec: SceneSpec, seed: int = 0, rig: tuple[RigCamera, ...] | None = None):
        self.spec = spec
        self.rng = np.random.default_rng(seed)
        self.rig = load_rig() if rig is None else rig
        self.width, self.height = IMAGE_SIZE
        self.mix = _shares(spec.class_mix)
        self.false_mix = _shares(spec.false_mix)
        self.time = 0.0
        self.pos = np.zeros((0, 3))
        self.size = np.zeros((0, 3))
        self.yaw = np.zeros(0)
        self.speed = np.zeros(0)
        self.turn = np.zeros(0)
        self.follow = np.zeros(0, dtype=bool)
        self.label = np.zeros(0, np.int64)
        self.death = np.zeros(0)
        self._spawn(spec.objects)

    # ------------------------------------------------------------------ world
    def ego_xy(self, t: float) -> np.ndarray:
        return np.array([self.spec.ego_speed * t, 0.0])

    def ego_to_world(self, t: float) -> np.ndarray:
        T = np.eye(4)
        T[:2, 3] = self.ego_xy(t)
        return T

    def _spawn(self, n: int) -> None:
        if n <= 0:
            return
        sp, rng = self.spec, self.rng
        label = rng.choice(self.mix[0], size=n, p=self.mix[1])
        size = np.array([_SIZE[CLASSES[c]] for c in label]) * rng.normal(1.0, 0.08, (n, 3))
        lo, hi = np.array([_SPEED[CLASSES[c]] for c in label]).T
        speed = np.where(rng.random(n) < np.array([_STILL[CLASSES[c]] for c in label]), 0.0, rng.uniform(lo, hi))
        if sp.highway:
            xy = np.stack([rng.uniform(-sp.spawn_radius, sp.spawn_radius, n),
                           rng.integers(-2, 3, n) * 3.7], axis=1)
            yaw = rng.normal(0.0, 0.02, n)
            speed = sp.ego_speed + rng.uniform(-8.0, 6.0, n)
            turn, follow = np.zeros(n), np.zeros(n, dtype=bool)
        else:
            r = np.sqrt(rng.uniform(4.0 ** 2, sp.spawn_radius ** 2, n))
            a = rng.uniform(-np.pi, np.pi, n)
            xy = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
            yaw, speed, turn = self._city_motion(label, speed, r, a)
            follow = (label != CLASS_INDEX["pedestrian"]) & (speed > 0)
        z = 0.2 * rng.standard_normal(n) + size[:, 2] / 2
        self.pos = np.concatenate([self.pos, np.column_stack([xy + self.ego_xy(self.time), z])])
        self.size = np.concatenate([self.size, size])
        self.yaw = np.concatenate([self.yaw, yaw])
        self.speed = np.concatenate([self.speed, speed])
        self.turn = np.concatenate([self.turn, turn])
        self.follow = np.concatenate([self.follow, follow])
        self.label = np.concatenate([self.label, label])
        self.death = np.concatenate([self.death, self.time + rng.exponential(sp.lifetime, n)])

    def _city_motion(self, label, speed, r, a) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Heading, speed and turn rate: pedestrians walk straight-ish in any direction; moving vehicles drive
        circles about the ego (lateral acceleration <= 2.5 m/s^2; the centre follows the ego, see `velocity`),
        so they stay near the ego instead of leaving the range after a few seconds."""
        rng, n = self.rng, len(label)
        walker = label == CLASS_INDEX["pedestrian"]
        side = rng.choice([-1.0, 1.0], n)
        speed = np.where(walker, speed, np.minimum(speed, np.sqrt(2.5 * r)))
        yaw = np.where(walker, rng.uniform(-np.pi, np.pi, n), a + side * np.pi / 2)
        turn = np.where(walker, rng.normal(0.0, 0.05, n), side * speed / r)
        return yaw, speed, turn

    def advance(self, t: float) -> None:
        """Move the objects to time t, remove the expired and far ones, and spawn replacements."""
        dt = t - self.time
        self.time = t
        self.yaw = self.yaw + self.turn * dt
        self.pos[:, :2] += self.velocity() * dt
        far = np.hypot(*(self.pos[:, :2] - self.ego_xy(t)).T) > self.spec.kill_radius
        keep = ~far & (self.death > t)
        for name in ("pos", "size", "yaw", "speed", "turn", "follow", "label", "death"):
            setattr(self, name, getattr(self, name)[keep])
        self._spawn(self.spec.objects - len(self.label))

    def velocity(self) -> np.ndarray:
        """(N, 2) world velocity: own motion, plus the ego's for vehicles circling it."""
        own = self.speed[:, None] * np.stack([np.cos(self.yaw), np.sin(self.yaw)], axis=1)
        return own + np.outer(self.follow, [self.spec.ego_speed, 0.0])

    def boxes_at(self, t: float) -> np.ndarray:
        """(N, 7) true boxes extrapolated from the current time to t."""
        pos = self.pos.copy()
        pos[:, :2] += self.velocity() * (t - self.time)
        return np.column_stack([pos, self.size, self.yaw])

    def _in_range(self, boxes: np.ndarray, t: float) -> np.ndarray:
        return np.hypot(*(boxes[:, :2] - self.ego_xy(t)).T) < self.spec.detect_range

    # ------------------------------------------------------------------ sensors
    def detections_3d(self) -> Detections3D:
        """True positives with noise, near duplicates and low-score false positives at the current time."""
        sp, rng = self.spec, self.rng
        boxes, vel, label = self.boxes_at(self.time), self.velocity(), self.label
        seen = self._in_range(boxes, self.time) & (rng.random(len(boxes)) < sp.p_detect_3d)
        boxes, vel, label = boxes[seen], vel[seen], label[seen]
        n = len(boxes)
        boxes = boxes + np.column_stack([rng.normal(0, 0.15, (n, 3)), boxes[:, 3:6] * rng.normal(0, 0.04, (n, 3)),
                                         rng.normal(0, 0.05, n)])
        vel = vel + rng.normal(0, 0.3, (n, 2))
        score = np.clip(rng.beta(5.0, 2.0, n), 0.05, 0.99)
        dup = rng.choice(n, size=rng.poisson(sp.duplicates * n), replace=True) if n else np.zeros(0, np.int64)
        dup_boxes = boxes[dup] + np.column_stack([rng.normal(0, 0.2, (len(dup), 2)), np.zeros((len(dup), 4)),
                                                  rng.normal(0, 0.1, len(dup))])
        fp_boxes, fp_label = self._false_boxes(rng.poisson(sp.false_3d))
        fp_score = 0.01 + 0.5 * rng.beta(1.0, 9.0, len(fp_label))
        return Detections3D(
            np.concatenate([boxes, dup_boxes, fp_boxes]),
            np.concatenate([vel, vel[dup] + rng.normal(0, 0.5, (len(dup), 2)), rng.normal(0, 1.0, (len(fp_label), 2))]),
            np.concatenate([score, score[dup] * rng.uniform(0.05, 0.3, len(dup)), fp_score]),
            np.concatenate([label, _CONFUSED[label[dup]], fp_label]))

    def _false_boxes(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        sp, rng = self.spec, self.rng
        label = rng.choice(self.false_mix[0], size=n, p=self.false_mix[1])
        size = np.array([_SIZE[CLASSES[c]] for c in label]).reshape(n, 3) * rng.normal(1.0, 0.15, (n, 3))
        if sp.highway:
            xy = np.stack([rng.uniform(-sp.detect_range, sp.detect_range, n), rng.uniform(-12, 12, n)], axis=1)
        else:
            r = sp.detect_range * np.sqrt(rng.random(n))
            a = rng.uniform(-np.pi, np.pi, n)
            xy = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
        xy = xy + self.ego_xy(self.time)
        z = size[:, 2] / 2 + rng.normal(0, 0.3, n)
        return np.column_stack([xy, z, np.abs(size), rng.uniform(-np.pi, np.pi, n)]), label

    def cameras(self, t: float) -> tuple[CameraView, ...]:
        """Every camera's 2D detections, each camera exposed at t + its own offset."""
        sp, rng = self.spec, self.rng
        out = []
        for cam in self.rig:
            stamp = t + cam.offset
            w2c = np.linalg.inv(self.ego_to_world(stamp) @ cam.cam_to_ego)
            boxes = self.boxes_at(stamp)
            near = np.flatnonzero(self._in_range(boxes, stamp) & (camera_depth(boxes, w2c) > 0.5))
            box2d, valid = project_boxes(boxes[near], cam.K, w2c, self.width, self.height)
            hit = valid & (rng.random(len(near)) < sp.p_detect_2d)
            box2d, label = box2d[hit], self.label[near[hit]]
            span = np.tile(box2d[:, 2:] - box2d[:, :2], 2)
            box2d = box2d + span * rng.normal(0, 0.03, box2d.shape)
            fp_box, fp_label = self._false_boxes_2d(rng.poisson(sp.false_2d))
            dets = Detections2D(
                _clip(np.concatenate([box2d, fp_box]), self.width, self.height),
                np.concatenate([np.clip(rng.beta(6.0, 2.0, len(label)), 0.05, 0.99),
                                0.05 + 0.6 * rng.beta(1.5, 6.0, len(fp_label))]),
                np.concatenate([label, fp_label]))
            out.append(CameraView(cam.name, stamp, cam.K, w2c, self.width, self.height, dets))
        return tuple(out)

    def _false_boxes_2d(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        rng = self.rng
        wh = np.exp(rng.uniform(np.log(15), np.log(400), (n, 2)))
        xy = rng.uniform(0, 1, (n, 2)) * (np.array([self.width, self.height]) - wh)
        return np.concatenate([xy, xy + wh], axis=1), rng.choice(self.false_mix[0], size=n, p=self.false_mix[1])

    # ------------------------------------------------------------------ stream
    def ticks(self) -> Iterator[Tick]:
        """sync at k * 0.5 s, async at k * 0.5 + 0.25 s, forever."""
        k = 0
        while True:
            t = k * SYNC_PERIOD
            self.advance(t)
            yield Tick(t, True, self.detections_3d(), self.cameras(t), token=f"{self.spec.name}-{k}")
            yield Tick(t + SYNC_PERIOD / 2, False, cameras=self.cameras(t + SYNC_PERIOD / 2))
            k += 1


def _shares(mix: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """(class indices, probabilities) of a class -> share mapping."""
    return np.array([CLASS_INDEX[c] for c in mix]), np.array(list(mix.values())) / sum(mix.values())


def camera_depth(boxes: np.ndarray, world_to_cam: np.ndarray) -> np.ndarray:
    """Camera-frame depth of the box centres (a cheap visibility pre-filter for the generator)."""
    return boxes[:, :3] @ world_to_cam[2, :3] + world_to_cam[2, 3]


def _clip(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """Clip to the image and keep boxes at least one pixel wide and high."""
    b = boxes.copy()
    b[:, [0, 2]] = np.clip(b[:, [0, 2]], 0, width)
    b[:, [1, 3]] = np.clip(b[:, [1, 3]], 0, height)
    b[:, 2] = np.maximum(b[:, 2], b[:, 0] + 1)
    b[:, 3] = np.maximum(b[:, 3], b[:, 1] + 1)
    return b
