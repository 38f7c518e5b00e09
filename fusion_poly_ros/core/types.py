"""Array containers passed into and out of the tracking core (no ROS types)."""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

CLASSES: tuple[str, ...] = ("bicycle", "bus", "car", "motorcycle", "pedestrian", "trailer", "truck")
CLASS_INDEX: dict[str, int] = {name: i for i, name in enumerate(CLASSES)}
CAMERAS: tuple[str, ...] = (
    "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT",
)


class UpdateKind(IntEnum):
    """What last updated a track at the reported tick."""

    BIRTH = 0
    MIX = 1           # stage 1: 3D box with a 2D partner
    LIDAR = 2         # stage 2: pure 3D
    CAMERA_SYNC = 3   # stage 3: 2D only, at a sync tick
    CAMERA_ASYNC = 4  # 2D only, at an async tick
    PREDICTED = 5     # no observation this tick


def _f64(a, cols: int | None) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if cols is None:
        return arr.reshape(-1)
    return arr.reshape(-1, cols)


def _unchecked(cls, **fields):
    """An instance of the frozen dataclass `cls` with `fields` set as given (no __post_init__): for fields
    taken from valid instances, such as the rows of one."""
    out = object.__new__(cls)
    for name, value in fields.items():
        object.__setattr__(out, name, value)
    return out


@dataclass(frozen=True)
class Detections3D:
    """N 3D boxes in the world frame: [x, y, z, w, l, h, yaw]; l is along the heading."""

    boxes: np.ndarray
    velocity: np.ndarray
    score: np.ndarray
    label: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "boxes", _f64(self.boxes, 7))
        n = len(self.boxes)
        vel = np.zeros((n, 2)) if self.velocity is None else _f64(self.velocity, 2)
        object.__setattr__(self, "velocity", vel)
        object.__setattr__(self, "score", _f64(self.score, None))
        object.__setattr__(self, "label", np.asarray(self.label, dtype=np.int64).reshape(-1))
        if not (len(self.velocity) == len(self.score) == len(self.label) == n):
            raise ValueError(
                f"Detections3D: inconsistent lengths boxes={n} velocity={len(self.velocity)} "
                f"score={len(self.score)} label={len(self.label)}")

    def __len__(self) -> int:
        return len(self.boxes)

    @classmethod
    def empty(cls) -> "Detections3D":
        return cls(np.zeros((0, 7)), np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64))

    def subset(self, idx) -> "Detections3D":
        """The rows `idx` (a mask, indices or a slice)."""
        if isinstance(idx, np.ndarray) and idx.ndim == 1:      # rows of valid arrays: valid, not checked again
            return _unchecked(Detections3D, boxes=self.boxes[idx], velocity=self.velocity[idx],
                              score=self.score[idx], label=self.label[idx])
        return Detections3D(self.boxes[idx], self.velocity[idx], self.score[idx], self.label[idx])


@dataclass(frozen=True)
class Detections2D:
    """M image boxes [x1, y1, x2, y2] in pixels, with score and class index."""

    boxes: np.ndarray
    score: np.ndarray
    label: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "boxes", _f64(self.boxes, 4))
        object.__setattr__(self, "score", _f64(self.score, None))
        object.__setattr__(self, "label", np.asarray(self.label, dtype=np.int64).reshape(-1))
        if not (len(self.boxes) == len(self.score) == len(self.label)):
            raise ValueError(
                f"Detections2D: inconsistent lengths boxes={len(self.boxes)} score={len(self.score)} "
                f"label={len(self.label)}")

    def __len__(self) -> int:
        return len(self.boxes)

    @classmethod
    def empty(cls) -> "Detections2D":
        return cls(np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64))

    def subset(self, idx) -> "Detections2D":
        """The rows `idx` (a mask, indices or a slice)."""
        if isinstance(idx, np.ndarray) and idx.ndim == 1:      # as Detections3D.subset
            return _unchecked(Detections2D, boxes=self.boxes[idx], score=self.score[idx], label=self.label[idx])
        return Detections2D(self.boxes[idx], self.score[idx], self.label[idx])


@dataclass(frozen=True)
class CameraView:
    """One camera's 2D detections with the calibration valid at that camera's own stamp."""

    name: str
    stamp: float                 # seconds, capture time of this image
    K: np.ndarray                # (3, 3) intrinsics
    world_to_cam: np.ndarray     # (4, 4) world -> camera optical frame at `stamp`
    width: int
    height: int
    dets: Detections2D = field(default_factory=Detections2D.empty)

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", np.asarray(self.K, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "world_to_cam", np.asarray(self.world_to_cam, dtype=np.float64).reshape(4, 4))


@dataclass(frozen=True)
class Tick:
    """One tracker step: sync (LiDAR + cameras) or async (cameras only)."""

    stamp: float                                   # seconds; the LiDAR stamp at sync ticks
    sync: bool
    dets3d: Detections3D = field(default_factory=Detections3D.empty)
    cameras: tuple[CameraView, ...] = ()
    token: str = ""                                # e.g. the nuScenes sample token at keyframes


@dataclass(frozen=True)
class Tracks:
    """Reported tracks at one tick, in the world frame."""

    id: np.ndarray           # (N,) int64
    label: np.ndarray        # (N,) int64
    score: np.ndarray        # (N,) float64
    boxes: np.ndarray        # (N, 7)
    velocity: np.ndarray     # (N, 2)
    age: np.ndarray          # (N,) int64, ticks since birth
    hits: np.ndarray         # (N,) int64
    update_kind: np.ndarray  # (N,) int8, UpdateKind

    def __len__(self) -> int:
        return len(self.id)

    @classmethod
    def empty(cls) -> "Tracks":
        z = np.zeros(0)
        zi = np.zeros(0, np.int64)
        return cls(zi, zi, z, np.zeros((0, 7)), np.zeros((0, 2)), zi, zi, np.zeros(0, np.int8))
