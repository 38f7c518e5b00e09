"""Fast reader for the nuScenes tables a tracker needs, without the devkit's NuScenes class.

Reads `<dataroot>/<version>/*.json` with plain json and dict indexing, keeps only the scenes of one
split, and returns per scene the ordered keyframes (LIDAR_TOP stamp and ego pose) and, per camera,
every sample_data frame (keyframe or not) with the ego pose at its own stamp and its calibration.
"""
from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from fusion_poly_ros.core.types import CAMERAS, CLASS_INDEX
from fusion_poly_ros.errors import UserError

from .formats import CameraTokens
from .geometry import invert_rigid, pose_matrix, record_boxes
from .splits import split_scene_names

LIDAR = "LIDAR_TOP"

# nuScenes category -> tracking class (the devkit's tracking mapping).
CATEGORY_TO_CLASS: dict[str, str] = {
    "vehicle.bicycle": "bicycle",
    "vehicle.bus.bendy": "bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.car": "car",
    "vehicle.motorcycle": "motorcycle",
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "pedestrian",
    "human.pedestrian.construction_worker": "pedestrian",
    "human.pedestrian.police_officer": "pedestrian",
    "vehicle.trailer": "trailer",
    "vehicle.truck": "truck",
}

@dataclass(frozen=True)
class Pose:
    """A rigid transform child -> parent from a nuScenes record."""

    translation: np.ndarray   # (3,)
    rotation: np.ndarray      # (4,) w, x, y, z

    def matrix(self) -> np.ndarray:
        """4x4 child -> parent."""
        return pose_matrix(self.translation, self.rotation)

    @classmethod
    def of(cls, record: Mapping) -> "Pose":
        return cls(np.asarray(record["translation"], dtype=np.float64).reshape(3),
                   np.asarray(record["rotation"], dtype=np.float64).reshape(4))


@dataclass(frozen=True)
class CameraFrame:
    """One camera sample_data record (keyframe or not) with everything needed to project into it."""

    token: str
    camera: str
    timestamp: int            # microseconds
    is_key_frame: bool
    sample_token: str         # for a non-keyframe: the next keyframe's sample
    ego_pose: Pose            # ego -> global at this image's own stamp
    sensor: Pose              # camera -> ego (calibrated_sensor)
    intrinsic: np.ndarray     # (3, 3)
    width: int
    height: int

    @property
    def stamp(self) -> float:
        """Capture time in seconds."""
        return self.timestamp * 1e-6

    def world_to_cam(self) -> np.ndarray:
        """4x4 global -> camera optical frame: T_cs^-1 · T_pose^-1."""
        return invert_rigid(self.sensor.matrix()) @ invert_rigid(self.ego_pose.matrix())


@dataclass(frozen=True)
class Keyframe:
    """One sample: the LIDAR_TOP keyframe stamp and pose and the keyframe image of each camera."""

    token: str
    index: int                          # position in the scene, from 0
    timestamp: int                      # LIDAR_TOP keyframe stamp, microseconds
    lidar_token: str
    ego_pose: Pose                      # ego -> global at the LiDAR stamp
    lidar_sensor: Pose                  # lidar -> ego
    cameras: Mapping[str, str]          # camera -> keyframe camera sample_data token

    @property
    def stamp(self) -> float:
        return self.timestamp * 1e-6


@dataclass(frozen=True)
class GroundTruth:
    """Tracking-class annotations of one sample (global frame)."""

    annotation_tokens: tuple[str, ...]
    instance_tokens: tuple[str, ...]
    boxes: np.ndarray          # (N, 7) [x, y, z, w, l, h, yaw]
    velocity: np.ndarray       # (N, 2) centred difference as the devkit computes it; NaN if unknown
    label: np.ndarray          # (N,) class index
    num_lidar_pts: np.ndarray  # (N,)
    visibility: np.ndarray     # (N,) visibility level 1..4 (0 if unset)

    def __len__(self) -> int:
        return len(self.boxes)


@dataclass(frozen=True)
class Scene:
    token: str
    name: str
    keyframes: tuple[Keyframe, ...]
    cameras: Mapping[str, tuple[CameraFrame, ...]]   # camera -> all its frames, by timestamp


@dataclass(frozen=True)
class NuScenesTables:
    """The scenes of one split, in split order, with lookups by token."""

    dataroot: str
    version: str
    split: str | None
    scenes: tuple[Scene, ...]
    missing_scenes: tuple[str, ...]               # split scene names absent from the tables
    ground_truth: Mapping[str, GroundTruth] = field(default_factory=dict)   # sample token -> GT (with_gt)
    _frames: dict = field(default_factory=dict, repr=False, compare=False)
    _keyframes: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        for scene in self.scenes:
            for kf in scene.keyframes:
                self._keyframes[kf.token] = (scene, kf)
            for frames in scene.cameras.values():
                self._frames.update((f.token, f) for f in frames)

    def camera_frame(self, token: str) -> CameraFrame:
        """The camera frame of a sample_data token (KeyError if not a camera frame of these scenes)."""
        return self._frames[token]

    def keyframe(self, sample_token: str) -> Keyframe:
        return self._keyframes[sample_token][1]

    def scene_of(self, sample_token: str) -> Scene:
        return self._keyframes[sample_token][0]

    def sample_tokens(self) -> list[str]:
        """All keyframe tokens in stream order."""
        return [kf.token for scene in self.scenes for kf in scene.keyframes]

    def camera_tokens(self) -> CameraTokens:
        """Lookups the 2D-detection loaders need."""
        keyframe = {kf.token: dict(kf.cameras) for s in self.scenes for kf in s.keyframes}
        channel = {tok: f.camera for tok, f in self._frames.items()}
        return CameraTokens(keyframe=keyframe, channel=channel)


def load_tables(dataroot: str | Path, version: str = "v1.0-trainval", split: str | None = "val",
                with_gt: bool = False) -> NuScenesTables:
    """Read the scenes of `split` (None: every scene in the tables) from `<dataroot>/<version>/`."""
    root = Path(dataroot) / version
    if not root.is_dir():
        raise UserError(f"{root}: nuScenes table directory not found (check --dataroot and --version)")
    scene_tab = _read(root, "scene")
    by_name = {_get(s, "name", root, "scene"): s for s in scene_tab}
    if split is None:
        names, missing = [s["name"] for s in scene_tab], []
    else:
        official = split_scene_names(split, version)
        names = [n for n in official if n in by_name]
        missing = [n for n in official if n not in by_name]
    chosen = [by_name[n] for n in names]
    try:
        samples = {s["token"]: s for s in _read(root, "sample")}
        ctx = _Context(root, samples, {s["token"] for s in chosen})
        scenes = tuple(_build_scene(s, ctx) for s in chosen)
        gt = _ground_truth(root, ctx) if with_gt else {}
    except (KeyError, TypeError) as exc:
        raise UserError(f"{root}: malformed nuScenes table record (missing or bad field {exc})") from exc
    return NuScenesTables(str(dataroot), version, split, scenes, tuple(missing), gt)


def _read(root: Path, table: str) -> list[dict]:
    path = root / f"{table}.json"
    if not path.is_file():
        raise UserError(f"{path}: nuScenes table not found")
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(data, list):
        raise UserError(f"{path}: expected a JSON list of records, got {type(data).__name__}")
    return data


def _get(record: Mapping, key: str, root: Path, table: str):
    try:
        return record[key]
    except (KeyError, TypeError):
        raise UserError(f"{root / (table + '.json')}: record {record.get('token', '?')!r} has no field "
                        f"{key!r}") from None


class _Context:
    """Indexes shared by the per-scene builders, restricted to the chosen scenes."""

    def __init__(self, root: Path, samples: dict, scene_tokens: set) -> None:
        self.root = root
        self.samples = samples
        self.sample_scene = {t: s["scene_token"] for t, s in samples.items() if s["scene_token"] in scene_tokens}
        sensors = {s["token"]: s["channel"] for s in _read(root, "sensor")}
        self.calib = {c["token"]: c for c in _read(root, "calibrated_sensor")}
        self.channel = {tok: sensors[_get(c, "sensor_token", root, "calibrated_sensor")]
                        for tok, c in self.calib.items()}
        wanted = set(CAMERAS) | {LIDAR}
        self.by_scene: dict[str, list[dict]] = defaultdict(list)
        for sd in _read(root, "sample_data"):
            scene = self.sample_scene.get(sd["sample_token"])
            if scene is not None and self.channel.get(sd["calibrated_sensor_token"]) in wanted:
                self.by_scene[scene].append(sd)
        needed = {sd["ego_pose_token"] for rows in self.by_scene.values() for sd in rows}
        self.poses = {p["token"]: Pose.of(p) for p in _read(root, "ego_pose") if p["token"] in needed}
        self._sensor_cache: dict[str, tuple[Pose, np.ndarray]] = {}

    def sensor(self, calib_token: str) -> tuple[Pose, np.ndarray]:
        """(sensor -> ego pose, intrinsic or empty) of a calibrated_sensor token, shared across frames."""
        if calib_token not in self._sensor_cache:
            rec = self.calib[calib_token]
            K = np.asarray(rec.get("camera_intrinsic") or np.zeros((0, 0)), dtype=np.float64)
            self._sensor_cache[calib_token] = (Pose.of(rec), K)
        return self._sensor_cache[calib_token]

    def pose(self, sd: dict) -> Pose:
        try:
            return self.poses[sd["ego_pose_token"]]
        except KeyError:
            raise UserError(f"{self.root / 'sample_data.json'}: record {sd['token']!r} refers to a missing "
                            f"ego_pose {sd['ego_pose_token']!r}") from None


def _build_scene(scene: dict, ctx: _Context) -> Scene:
    rows = ctx.by_scene.get(scene["token"], [])
    per_camera: dict[str, list[CameraFrame]] = defaultdict(list)
    lidar_key: dict[str, dict] = {}
    for sd in rows:
        channel = ctx.channel[sd["calibrated_sensor_token"]]
        if channel == LIDAR:
            if sd["is_key_frame"]:
                lidar_key[sd["sample_token"]] = sd
        else:
            per_camera[channel].append(_camera_frame(sd, channel, ctx))
    cameras = {cam: tuple(sorted(per_camera[cam], key=lambda f: f.timestamp)) for cam in CAMERAS
               if cam in per_camera}
    key_cams: dict[str, dict[str, str]] = defaultdict(dict)
    for cam, frames in cameras.items():
        for f in frames:
            if f.is_key_frame:
                key_cams[f.sample_token][cam] = f.token
    keyframes = tuple(_keyframe(tok, i, lidar_key, key_cams, scene, ctx)
                      for i, tok in enumerate(_sample_chain(scene, ctx)))
    return Scene(scene["token"], scene["name"], keyframes, cameras)


def _camera_frame(sd: dict, channel: str, ctx: _Context) -> CameraFrame:
    sensor, K = ctx.sensor(sd["calibrated_sensor_token"])
    if K.shape != (3, 3):
        raise UserError(f"{ctx.root / 'calibrated_sensor.json'}: record {sd['calibrated_sensor_token']!r} "
                        f"({channel}) has no 3x3 camera_intrinsic")
    return CameraFrame(sd["token"], channel, int(sd["timestamp"]), bool(sd["is_key_frame"]), sd["sample_token"],
                       ctx.pose(sd), sensor, K, int(sd["width"]), int(sd["height"]))


def _sample_chain(scene: dict, ctx: _Context) -> list[str]:
    """Sample tokens of a scene from first_sample_token along `next`."""
    tokens, tok = [], scene["first_sample_token"]
    while tok:
        if tok not in ctx.samples:
            raise UserError(f"{ctx.root / 'sample.json'}: scene {scene['name']!r} links to a missing sample {tok!r}")
        tokens.append(tok)
        tok = ctx.samples[tok]["next"]
        if len(tokens) > len(ctx.samples):
            raise UserError(f"{ctx.root / 'sample.json'}: scene {scene['name']!r} has a cycle in 'next'")
    return tokens


def _keyframe(token: str, index: int, lidar_key: dict, key_cams: dict, scene: dict, ctx: _Context) -> Keyframe:
    sd = lidar_key.get(token)
    if sd is None:
        raise UserError(f"{ctx.root / 'sample_data.json'}: sample {token!r} of scene {scene['name']!r} has no "
                        f"{LIDAR} keyframe")
    lidar_sensor, _ = ctx.sensor(sd["calibrated_sensor_token"])
    return Keyframe(token, index, int(sd["timestamp"]), sd["token"], ctx.pose(sd), lidar_sensor,
                    dict(key_cams.get(token, {})))


def _ground_truth(root: Path, ctx: _Context) -> dict[str, GroundTruth]:
    """Tracking-class annotations per sample of the chosen scenes (empty GroundTruth for samples without)."""
    category = {c["token"]: c["name"] for c in _read(root, "category")}
    inst_class = {i["token"]: CATEGORY_TO_CLASS.get(category.get(i["category_token"], ""))
                  for i in _read(root, "instance")}
    anns = {a["token"]: a for a in _read(root, "sample_annotation")
            if a["sample_token"] in ctx.sample_scene and inst_class.get(a["instance_token"])}
    grouped: dict[str, list[dict]] = defaultdict(list)
    for a in anns.values():
        grouped[a["sample_token"]].append(a)
    return {tok: _gt_arrays(grouped.get(tok, []), anns, inst_class, ctx) for tok in ctx.sample_scene}


def _gt_arrays(rows: list[dict], anns: dict, inst_class: dict, ctx: _Context) -> GroundTruth:
    n = len(rows)
    boxes = record_boxes(rows)
    velocity = np.array([_velocity(a, anns, ctx.samples) for a in rows]).reshape(n, 2)
    label = np.array([CLASS_INDEX[inst_class[a["instance_token"]]] for a in rows], dtype=np.int64)
    pts = np.array([a.get("num_lidar_pts", 0) for a in rows], dtype=np.int64)
    vis = np.array([int(a.get("visibility_token") or 0) for a in rows], dtype=np.int64)
    return GroundTruth(tuple(a["token"] for a in rows), tuple(a["instance_token"] for a in rows),
                       boxes, velocity, label, pts, vis)


def _velocity(ann: dict, anns: dict, samples: dict, max_dt: float = 1.5) -> tuple[float, float]:
    """XY velocity by centred (or one-sided) difference over prev/next, as the devkit's box_velocity."""
    prev, nxt = anns.get(ann["prev"]), anns.get(ann["next"])
    if prev is None and nxt is None:
        return (np.nan, np.nan)
    first, last = prev or ann, nxt or ann
    dt = 1e-6 * (samples[last["sample_token"]]["timestamp"] - samples[first["sample_token"]]["timestamp"])
    if dt <= 0 or dt > (2 * max_dt if prev is not None and nxt is not None else max_dt):
        return (np.nan, np.nan)
    return ((last["translation"][0] - first["translation"][0]) / dt,
            (last["translation"][1] - first["translation"][1]) / dt)
