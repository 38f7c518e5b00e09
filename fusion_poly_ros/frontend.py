"""RawTick + calibration + ego poses -> core Tick (pure numpy/scipy, no ROS).

Frames
- world: fixed frame of the ego pose (`world_frame`, e.g. "map"; nuScenes "global").
- ego: vehicle body frame (`ego_frame`, e.g. "base_link"). Ego pose = T_world<-ego (nuScenes ego2global).
- camera: optical frame (z forward, x right, y down). Extrinsics = T_ego<-cam (nuScenes cam2ego, ROS
  TransformStamped ego -> camera).
3D detections arrive in the frame named by their header: world (used as is) or ego (moved to world with the pose
at the LiDAR stamp: centre transformed, yaw += pose heading, velocity rotated: velocities are over-ground
velocities expressed in the message frame's axes). Each camera view gets
world_to_cam = inv(T_ego<-cam) @ inv(T_world<-ego(t_cam)), using the pose at THAT camera's own stamp.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Sequence

import numpy as np

from fusion_poly_ros.core.kalman import wrap_angle
from fusion_poly_ros.core.kernels import pose_at_kernel
from fusion_poly_ros.core.types import CameraView, Detections2D, Detections3D, Tick
from fusion_poly_ros.sync import RawTick
from msg_adapters.transforms import invert

# per-message row caps (bounded work per tick): 2x the nuScenes detection challenge's 500 boxes per sample,
# and 7x the ~40 boxes of a nuScenes-density camera image
MAX_ROWS_3D = 1000
MAX_ROWS_2D = 300


class PoseBuffer:
    """Ego poses T_world<-ego by stamp; linear translation + slerp rotation between samples (kernels.pose_at_kernel).

    Beyond the first/last sample the end segment is extrapolated (a single sample is held constant) up to
    `max_extrapolation` seconds; further away the query has no pose. Poses older than the newest - `max_age`
    are pruned; a pose older than that (the input looped back in time) clears the buffer first ("jumps").
    Counters in `stats`.
    """

    def __init__(self, max_extrapolation: float = 0.1, max_age: float = 60.0) -> None:
        self.max_extrapolation, self.max_age = float(max_extrapolation), float(max_age)
        self._stamps: list[float] = []
        self._trans: list[np.ndarray] = []
        self._rot: list[np.ndarray] = []                   # rotation matrices (quaternions only where queried)
        self.stats = {"added": 0, "interpolated": 0, "extrapolated": 0, "no_pose": 0, "rejected": 0, "jumps": 0}

    def __len__(self) -> int:
        return len(self._stamps)

    def clear(self) -> None:
        """Forget all poses (e.g. when the input loops)."""
        self._stamps, self._trans, self._rot = [], [], []

    def add(self, stamp: float, world_from_ego: np.ndarray) -> bool:
        """Store a pose (a pose at an existing stamp replaces it); False (counted) if not finite."""
        m = np.asarray(world_from_ego, dtype=np.float64).reshape(4, 4)
        if not (np.isfinite(m).all() and np.isfinite(stamp)):
            self.stats["rejected"] += 1
            return False
        r = m[:3, :3].copy()
        if self._stamps and stamp < self._stamps[-1] - self.max_age:
            self.clear()
            self.stats["jumps"] += 1
        i = bisect.bisect_left(self._stamps, stamp)
        if i < len(self._stamps) and self._stamps[i] == stamp:
            self._trans[i], self._rot[i] = m[:3, 3].copy(), r
        else:
            self._stamps.insert(i, float(stamp))
            self._trans.insert(i, m[:3, 3].copy())
            self._rot.insert(i, r)
        self._prune()
        self.stats["added"] += 1
        return True

    def at(self, stamp: float) -> np.ndarray | None:
        """T_world<-ego at `stamp`, or None (counted as no_pose)."""
        poses, ok = self.at_many([stamp])
        return poses[0] if ok[0] else None

    def at_many(self, stamps: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """(n, 4, 4) poses (NaN where unavailable) and the (n,) validity mask."""
        s = np.asarray(stamps, dtype=np.float64).reshape(-1)
        out = np.full((len(s), 4, 4), np.nan)
        if not len(self._stamps) or not len(s):
            self.stats["no_pose"] += len(s)
            return out, np.zeros(len(s), dtype=bool)
        ok, counts = np.zeros(len(s), dtype=bool), np.zeros(3, dtype=np.int64)
        pose_at_kernel(*self._window(s), s, self.max_extrapolation, out, ok, counts)
        for key, n in zip(("interpolated", "extrapolated", "no_pose"), counts.tolist()):
            self.stats[key] += n
        return out, ok

    def _window(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stamps, translations and rotations of the samples that bracket every query stamp `s` (at least
        the two end samples' segment): the same segments as over all samples, without copying them all."""
        n = len(self._stamps)
        lo, hi = 0, n - 1
        if n > 2 and np.isfinite(s).all():
            lo = min(max(bisect.bisect_right(self._stamps, float(s.min())) - 1, 0), n - 2)
            hi = max(min(bisect.bisect_right(self._stamps, float(s.max())), n - 1), lo + 1)
        return (np.array(self._stamps[lo:hi + 1]), np.array(self._trans[lo:hi + 1]),
                np.array(self._rot[lo:hi + 1]))

    def _prune(self) -> None:
        cut = bisect.bisect_left(self._stamps, self._stamps[-1] - self.max_age)
        if cut:
            del self._stamps[:cut], self._trans[:cut], self._rot[:cut]


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics K (3x3), image size, T_ego<-cam and the camera frame id (from CameraInfo)."""

    name: str
    K: np.ndarray
    width: int
    height: int
    cam_to_ego: np.ndarray
    frame_id: str = ""

    @cached_property
    def ego_to_cam(self) -> np.ndarray:
        """T_cam<-ego (computed once per model)."""
        return invert(self.cam_to_ego)


class CameraRegistry:
    """Latest intrinsics and extrinsics per camera name; a camera is usable once it has both."""

    def __init__(self) -> None:
        self._intrinsics: dict[str, tuple[np.ndarray, int, int, str]] = {}
        self._extrinsics: dict[str, np.ndarray] = {}
        self._models: dict[str, CameraModel] = {}          # built from the latest calibration, per camera

    def set_intrinsics(self, name: str, K: np.ndarray, width: int, height: int, frame_id: str = "") -> None:
        """Store K (3x3), image size and the camera's frame id."""
        self._intrinsics[name] = (np.asarray(K, dtype=np.float64).reshape(3, 3), int(width), int(height),
                                  norm_frame(frame_id))
        self._models.pop(name, None)

    def set_extrinsics(self, name: str, cam_to_ego: np.ndarray) -> None:
        """Store T_ego<-cam (4x4)."""
        self._extrinsics[name] = np.asarray(cam_to_ego, dtype=np.float64).reshape(4, 4)
        self._models.pop(name, None)

    def get(self, name: str) -> CameraModel | None:
        """The camera's model, or None while intrinsics or extrinsics are missing."""
        model = self._models.get(name)
        if model is None:
            if name not in self._intrinsics or name not in self._extrinsics:
                return None
            K, w, h, frame = self._intrinsics[name]
            model = self._models[name] = CameraModel(name, K, w, h, self._extrinsics[name], frame)
        return model


def transform_detections(dets: Detections3D, world_from_frame: np.ndarray) -> Detections3D:
    """Boxes [x y z w l h yaw] and velocities moved by a rigid transform (yaw += its heading)."""
    m = np.asarray(world_from_frame, dtype=np.float64)
    r, t = m[:3, :3], m[:3, 3]
    boxes = dets.boxes.copy()
    boxes[:, :3] = dets.boxes[:, :3] @ r.T + t
    boxes[:, 6] = wrap_outside(dets.boxes[:, 6] + np.arctan2(r[1, 0], r[0, 0]))
    vel = np.zeros((len(dets), 3))
    vel[:, :2] = dets.velocity
    vel = vel @ r.T
    return Detections3D(boxes, vel[:, :2], dets.score, dets.label)


def wrap_outside(a: np.ndarray) -> np.ndarray:
    """core.kalman.wrap_angle of a 1-D float array, run only on the angles outside [-pi, pi) (it returns the
    others unchanged)."""
    outside = ~((a >= -np.pi) & (a < np.pi))
    if outside.any():
        a = a.copy()
        a[outside] = wrap_angle(a[outside])
    return a


class TickBuilder:
    """Builds core Ticks from RawTicks (payloads with `.dets` and `.frame_id`, e.g. msg_adapters Decoded3D/2D).

    Returns None (counted) when a sync tick's detections are in an unknown frame or need a missing pose, and for
    async ticks without any usable camera. Cameras without calibration or pose are skipped (counted per camera).
    Bounded work: a 3D table keeps its `max_rows_3d` best-scored rows, a camera message its `max_rows_2d`; the
    rows cut are counted (rows_over_cap_3d, rows_over_cap_2d[cam]).
    """

    def __init__(self, poses: PoseBuffer, cameras: CameraRegistry, world_frame: str = "map",
                 ego_frame: str = "base_link", max_rows_3d: int = MAX_ROWS_3D, max_rows_2d: int = MAX_ROWS_2D) -> None:
        if min(max_rows_3d, max_rows_2d) < 1:
            raise ValueError(f"max_rows_3d and max_rows_2d must be >= 1, got {max_rows_3d}, {max_rows_2d}")
        self.poses, self.cameras = poses, cameras
        self.world_frame, self.ego_frame = norm_frame(world_frame), norm_frame(ego_frame)
        self.max_rows_3d, self.max_rows_2d = int(max_rows_3d), int(max_rows_2d)
        self._counts: dict[str, int] = {}
        self._per_camera: dict[str, dict[str, int]] = {
            "no_camera_info": {}, "camera_no_pose": {}, "camera_frame_mismatch": {}, "rows_over_cap_2d": {}}
        self.drop_total = 0                 # every count of `stats` but sync_built / async_built, summed

    @property
    def stats(self) -> dict[str, Any]:
        """Counters: sync_built, async_built, no_pose, unknown_frame, empty_async, rows_over_cap_3d and
        per-camera dicts no_camera_info, camera_no_pose, camera_frame_mismatch, rows_over_cap_2d."""
        out: dict[str, Any] = {k: self._counts.get(k, 0) for k in (
            "sync_built", "async_built", "no_pose", "unknown_frame", "empty_async", "rows_over_cap_3d")}
        out.update({k: dict(v) for k, v in self._per_camera.items()})
        return out

    def build(self, raw: RawTick, token: str = "") -> Tick | None:
        """The core Tick for `raw`, or None (counted)."""
        names = list(raw.cameras)
        stamps = [raw.cameras[n][0] for n in names]
        needs_ego_pose = raw.sync and norm_frame(raw.lidar.frame_id) == self.ego_frame
        poses, ok = self.poses.at_many(stamps + ([raw.stamp] if needs_ego_pose else []))
        dets3d = Detections3D.empty()
        if raw.sync:
            dets3d = self._world_detections(raw.lidar, poses[-1] if needs_ego_pose else None,
                                            bool(ok[-1]) if needs_ego_pose else True)
            if dets3d is None:
                return None
        ego_from_world = invert(poses[:len(names)])
        views = tuple(v for v in (self._view(n, stamps[k], raw.cameras[n][1], ego_from_world[k], bool(ok[k]))
                                  for k, n in enumerate(names)) if v is not None)
        if not raw.sync and not views:
            self._count("empty_async")
            return None
        self._count("sync_built" if raw.sync else "async_built")
        return Tick(stamp=raw.stamp, sync=raw.sync, dets3d=dets3d, cameras=views, token=token)

    def _world_detections(self, payload: Any, pose: np.ndarray | None, pose_ok: bool) -> Detections3D | None:
        frame = norm_frame(payload.frame_id)
        if frame not in (self.world_frame, self.ego_frame):
            self._count("unknown_frame")
            return None
        if frame == self.ego_frame and not pose_ok:
            self._count("no_pose")
            return None
        dets, cut = top_k(payload.dets, self.max_rows_3d)
        self._count("rows_over_cap_3d", cut)
        return dets if frame == self.world_frame else transform_detections(dets, pose)

    def _view(self, name: str, stamp: float, payload: Any, ego_from_world: np.ndarray,
              pose_ok: bool) -> CameraView | None:
        model = self.cameras.get(name)
        if model is None:
            return self._skip("no_camera_info", name)
        frame = norm_frame(getattr(payload, "frame_id", ""))
        if model.frame_id and frame and frame != model.frame_id:
            return self._skip("camera_frame_mismatch", name)
        if not pose_ok:
            return self._skip("camera_no_pose", name)
        dets, cut = top_k(payload.dets, self.max_rows_2d)
        if cut:
            self._skip("rows_over_cap_2d", name, cut)
        return CameraView(name=name, stamp=stamp, K=model.K, world_to_cam=model.ego_to_cam @ ego_from_world,
                          width=model.width, height=model.height, dets=dets)

    def _skip(self, reason: str, name: str, n: int = 1) -> None:
        counts = self._per_camera[reason]
        counts[name] = counts.get(name, 0) + n
        self.drop_total += n
        return None

    def _count(self, key: str, n: int = 1) -> None:
        if n:
            self._counts[key] = self._counts.get(key, 0) + n
            self.drop_total += 0 if key.endswith("_built") else n


def top_k(dets: Detections3D | Detections2D, k: int) -> tuple[Detections3D | Detections2D, int]:
    """The `k` best-scored rows of `dets` in their original order (ties: the earlier row), and how many were cut."""
    n = len(dets)
    if n <= k:
        return dets, 0
    keep = np.sort(np.argsort(-dets.score, kind="stable")[:k])
    return dets.subset(keep), n - k


def norm_frame(frame_id: str) -> str:
    """A frame id without its leading slashes ("/map" and "map" name one frame)."""
    return str(frame_id).lstrip("/")
