"""Sensor timing of the synthetic dataset: 2 Hz LiDAR keyframes on the 20 Hz sweep grid, 12 Hz cameras.

Keyframes sit 9-11 sweeps apart (0.45-0.55 s, as in nuScenes). Each camera's keyframe image is taken
at the LiDAR stamp plus its trigger offset; the images between two keyframe images are spread evenly
at about 12 Hz, with a little jitter. All stamps are integer microseconds.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion_poly_ros.core.types import CAMERAS

from .rig import CAMERA_OFFSET_US

SWEEP_US = 50_000
CAMERA_PERIOD_US = 1e6 / 12


@dataclass(frozen=True)
class CameraTimes:
    stamps: np.ndarray        # (F,) int64 microseconds, strictly increasing
    key_index: np.ndarray     # (K,) index in `stamps` of the image of each keyframe
    mid_index: np.ndarray     # (K,) index of the mid image before keyframe k (-1 for k = 0 or none)

    @property
    def is_key(self) -> np.ndarray:
        key = np.zeros(len(self.stamps), dtype=bool)
        key[self.key_index] = True
        return key

    def keyframe_of(self) -> np.ndarray:
        """(F,) index of the keyframe each image belongs to (a non-keyframe image: the next keyframe)."""
        return np.searchsorted(self.key_index, np.arange(len(self.stamps)))


@dataclass(frozen=True)
class SensorTimes:
    lidar: np.ndarray                     # (K,) int64 keyframe LiDAR stamps
    cameras: dict[str, CameraTimes]


def sensor_times(rng: np.random.Generator, start_us: int, keyframes: int) -> SensorTimes:
    """Stamps of one scene starting at `start_us` with `keyframes` keyframes."""
    gaps = rng.choice([9, 10, 11], size=keyframes - 1, p=[0.2, 0.6, 0.2])
    sweeps = np.concatenate([[0], np.cumsum(gaps)])
    lidar = start_us + sweeps * SWEEP_US + rng.integers(-300, 300, keyframes)
    cams = {cam: _camera(rng, lidar, CAMERA_OFFSET_US[cam]) for cam in CAMERAS}
    return SensorTimes(lidar.astype(np.int64), cams)


def _camera(rng: np.random.Generator, lidar: np.ndarray, offset_us: int) -> CameraTimes:
    key = lidar + offset_us + rng.integers(-1_000, 1_000, len(lidar))
    stamps, key_index = [int(key[0])], [0]
    for a, b in zip(key[:-1], key[1:]):
        n = max(1, int(round((b - a) / CAMERA_PERIOD_US)))
        inner = a + (b - a) * np.arange(1, n) / n + rng.integers(-800, 800, n - 1)
        stamps += [int(x) for x in inner] + [int(b)]
        key_index.append(len(stamps) - 1)
    stamps_arr, key_arr = np.asarray(stamps, dtype=np.int64), np.asarray(key_index, dtype=np.int64)
    return CameraTimes(stamps_arr, key_arr, _mid_images(stamps_arr, key_arr, lidar))


def _mid_images(stamps: np.ndarray, key_index: np.ndarray, lidar: np.ndarray) -> np.ndarray:
    """Per keyframe k >= 1: the non-keyframe image between the camera's keyframe images k-1 and k that is
    closest to the LiDAR midpoint t_{k-1} + (t_k - t_{k-1}) / 2 (reference §2.3); -1 if there is none."""
    mid = np.full(len(key_index), -1, dtype=np.int64)
    for k in range(1, len(key_index)):
        lo, hi = key_index[k - 1] + 1, key_index[k]
        if hi > lo:
            target = lidar[k - 1] + 0.5 * (lidar[k] - lidar[k - 1])
            mid[k] = lo + int(np.argmin(np.abs(stamps[lo:hi] - target)))
    return mid
