"""Sensor rig of the synthetic dataset: the real nuScenes camera calibration of one sample (1600x900 images).

Camera values come from one keyframe of the nuScenes val set (cam -> ego translation, rotation w, x, y, z,
and pinhole intrinsics). Trigger offsets follow the order in which the rotating LiDAR sweeps past each
camera (front-left first), so every keyframe image lies within 40 ms of the LiDAR stamp.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

IMAGE_WIDTH = 1600
IMAGE_HEIGHT = 900


@dataclass(frozen=True)
class CameraCalibration:
    translation: tuple[float, float, float]          # camera -> ego, metres
    rotation: tuple[float, float, float, float]      # camera -> ego, w, x, y, z
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def intrinsic(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


CAMERA_RIG: dict[str, CameraCalibration] = {
    "CAM_FRONT": CameraCalibration(
        translation=(1.70079118954, 0.0159456324149, 1.51095763913),
        rotation=(0.4998015430569128, -0.5030316162024876, 0.4997798114386805, -0.49737083824542755),
        fx=1266.417203046554, fy=1266.417203046554, cx=816.2670197447984, cy=491.50706579294757),
    "CAM_FRONT_RIGHT": CameraCalibration(
        translation=(1.5508477543, -0.493404796419, 1.49574800619),
        rotation=(0.2060347966337182, -0.2026940577919598, 0.6824507824531167, -0.6713610884174485),
        fx=1260.8474446004698, fy=1260.8474446004698, cx=807.968244525554, cy=495.3344268742088),
    "CAM_BACK_RIGHT": CameraCalibration(
        translation=(1.0148780988, -0.480568219723, 1.56239545128),
        rotation=(0.12280980120078765, -0.132400842670559, -0.7004305821388234, 0.690496031265798),
        fx=1259.5137405846733, fy=1259.5137405846733, cx=807.2529053838625, cy=501.19579884916527),
    "CAM_BACK": CameraCalibration(
        translation=(0.0283260309358, 0.00345136761476, 1.57910346144),
        rotation=(0.5037872666382278, -0.49740249788611096, -0.4941850223835201, 0.5045496097725578),
        fx=809.2209905677063, fy=809.2209905677063, cx=829.2196003259838, cy=481.77842384512485),
    "CAM_BACK_LEFT": CameraCalibration(
        translation=(1.03569100218, 0.484795032713, 1.59097014818),
        rotation=(0.6924185592174665, -0.7031619420114925, -0.11648342771943819, 0.11203317912370753),
        fx=1256.7414812095406, fy=1256.7414812095406, cx=792.1125740759628, cy=492.7757465151356),
    "CAM_FRONT_LEFT": CameraCalibration(
        translation=(1.52387798135, 0.494631336551, 1.50932822144),
        rotation=(0.6757265034669446, -0.6736266522251881, 0.21214015046209478, -0.21122827103904068),
        fx=1272.5979470598488, fy=1272.5979470598488, cx=826.6154927353808, cy=479.75165386361925),
}

# Keyframe image stamp minus LiDAR stamp, microseconds (before a per-frame jitter of about ±1 ms).
CAMERA_OFFSET_US: dict[str, int] = {
    "CAM_FRONT_LEFT": -37_500, "CAM_FRONT": -29_900, "CAM_FRONT_RIGHT": -22_000,
    "CAM_BACK_RIGHT": -14_400, "CAM_BACK": -4_800, "CAM_BACK_LEFT": 5_100,
}

LIDAR_TRANSLATION = (0.943713, 0.0, 1.84023)            # LIDAR_TOP -> ego
LIDAR_ROTATION = (0.7071067811865476, 0.0, 0.0, -0.7071067811865476)   # x axis to the ego's right
