"""Sensor faults for robustness tests: miscalibrated camera extrinsics, dead cameras, no 2D detector.

Used by `synth` (the tables carry the wrong rig, the 2D boxes come from the true one) and by `robustness`
(the same faults applied to the messages of existing bags). Each camera's error is drawn once per scene
from a Generator of its own, (seed, scene key, camera): a rotation by a vector of N(0, rot_std) per axis of
the camera's own frame, and a translation of N(0, trans_std) per ego axis.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from fusion_poly_ros.errors import UserError

_STREAM = 0x0E4715      # keeps the fault draws apart from every other stream of (seed, scene)


@dataclass(frozen=True)
class SensorFaults:
    """What is wrong with the sensors (default: nothing)."""

    rot_std: float = 0.0                    # rad, per camera axis
    trans_std: float = 0.0                  # m, per ego axis
    drop_cameras: tuple[str, ...] = ()      # cameras that deliver no 2D message at all
    no_2d: bool = False                     # no camera delivers 2D messages

    def check(self, cameras: Sequence[str]) -> None:
        """UserError for a negative noise level or an unknown camera name."""
        if not (self.rot_std >= 0 and self.trans_std >= 0):
            raise UserError(f"extrinsic noise must be >= 0, got {self.rot_std} {self.trans_std}")
        unknown = [c for c in self.drop_cameras if c not in cameras]
        if unknown:
            raise UserError(f"unknown camera {', '.join(unknown)} (known: {', '.join(cameras)})")

    @property
    def miscalibrated(self) -> bool:
        return self.rot_std > 0 or self.trans_std > 0

    def delivers(self, camera: str) -> bool:
        """Whether this camera's 2D detections are delivered."""
        return not self.no_2d and camera not in self.drop_cameras

    def extrinsic_error(self, seed: int, scene: int | str, camera: str) -> tuple[np.ndarray, np.ndarray]:
        """(rotation vector in the camera's axes, translation in ego axes) of this scene's camera."""
        key = scene if isinstance(scene, int) else zlib.crc32(str(scene).encode())
        rng = np.random.default_rng([seed, key, _STREAM, zlib.crc32(camera.encode())])
        return rng.normal(0.0, 1.0, 3) * self.rot_std, rng.normal(0.0, 1.0, 3) * self.trans_std

    def perturb(self, cam_to_ego: np.ndarray, seed: int, scene: int | str, camera: str) -> np.ndarray:
        """T_ego<-cam as the faulty calibration states it."""
        m = np.array(cam_to_ego, dtype=np.float64).reshape(4, 4)
        if not self.miscalibrated:
            return m
        rot, trans = self.extrinsic_error(seed, scene, camera)
        m[:3, :3] = m[:3, :3] @ Rotation.from_rotvec(rot).as_matrix()       # right-multiplied: camera axes
        m[:3, 3] += trans
        return m
