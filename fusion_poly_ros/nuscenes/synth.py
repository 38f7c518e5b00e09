"""Synthetic nuScenes-format dataset that the unmodified devkit loads as v1.0-trainval.

Writes the 13 tables (scenes named after the official val split), a map record with its PNG, a noisy
3D detection submission (`detections_3d.json`) and noisy 2D detections in the Fusion-Poly 4 Hz layout
(`detections_2d.json`); with camera_rate 12 also the 2D detections of every camera image in the EagerMOT
layout (`detections_2d_12hz.json`), whose keyframe and mid images carry the very detections of the 4 Hz file. Everything is drawn from numpy Generators seeded by (seed, scene index), and
tokens are hashes of (seed, record identity), so a seed reproduces the files byte for byte.
"""
from __future__ import annotations

import hashlib
import json
import struct
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from fusion_poly_ros.core.geometry import corners
from fusion_poly_ros.core.projection import camera_points, project_boxes
from fusion_poly_ros.core.types import CAMERAS, CLASSES, Detections2D, Detections3D
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.faults import SensorFaults

from .formats import (MID_SUFFIX, Frame2D, detection_records, write_eagermot_2d, write_fusion_poly_2d,
                      write_submission)
from .geometry import invert_rigid, pose_matrix, yaw_quaternion
from .rig import CAMERA_RIG, IMAGE_HEIGHT, IMAGE_WIDTH, LIDAR_ROTATION, LIDAR_TRANSLATION
from .synth_noise import Snapshot, detect_2d, detect_3d, detect_statics, lidar_points
from .synth_sensors import SensorTimes, sensor_times
from .synth_world import CATEGORY, World, make_world, visible_fraction
from .splits import split_scene_names
from .tables import LIDAR

VERSION = "v1.0-trainval"
DETECTIONS_3D = "detections_3d.json"
DETECTIONS_2D = "detections_2d.json"
DETECTIONS_2D_12HZ = "detections_2d_12hz.json"
CAMERA_RATES = (4, 12)      # Hz of the 2D detection streams written
KEYFRAMES = (39, 41)        # keyframes per scene: inclusive range
ANNOTATION_RANGE = 60.0     # m from the LiDAR: objects are annotated while within it
CAMERA_RANGE = 90.0         # m: farther objects get no 2D detection
START_US = 1_533_151_600_000_000
SCENE_SPACING_US = 1_800_000_000
SYNTH_VEHICLE = "synth"     # log.vehicle of every generated log (marks a directory as ours)

ATTRIBUTES = ("vehicle.moving", "vehicle.stopped", "vehicle.parked", "cycle.with_rider", "cycle.without_rider",
              "pedestrian.sitting_lying_down", "pedestrian.standing", "pedestrian.moving")
VISIBILITY = (("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100"))


@dataclass(frozen=True)
class SynthSummary:
    out: Path
    scenes: tuple[str, ...]
    samples: int
    annotations: int
    boxes_3d: int
    frames_2d: int
    boxes_2d: int
    frames_12hz: int = 0


@dataclass
class _Tables:
    """Table records being collected, and the detections."""

    seed: int
    faults: SensorFaults = field(default_factory=SensorFaults)
    rows: dict[str, list] = field(default_factory=lambda: {name: [] for name in _TABLE_NAMES})
    results_3d: dict[str, list] = field(default_factory=dict)
    frames_2d: list = field(default_factory=list)
    frames_12hz: list | None = None         # every camera image (camera_rate 12)

    def token(self, *parts) -> str:
        return hashlib.md5("/".join(map(str, (self.seed,) + parts)).encode()).hexdigest()

    def add(self, table: str, **record) -> str:
        self.rows[table].append(record)
        return record["token"]


_TABLE_NAMES = ("attribute", "calibrated_sensor", "category", "ego_pose", "instance", "log", "map", "sample",
                "sample_annotation", "sample_data", "scene", "sensor", "visibility")


def generate(out: str | Path, scenes: int = 3, seed: int = 0, progress: bool = False,
             camera_rate: int = 4, faults: SensorFaults | None = None) -> SynthSummary:
    """Write a synthetic dataset of `scenes` val-named scenes under `out` (see the module docstring).

    `faults` (sensor faults: wrong extrinsics in the tables, dead cameras, no 2D) leave every other draw as
    without them, so the same seed gives the same world and detections."""
    names = split_scene_names("val", VERSION)
    if not 1 <= scenes <= len(names):
        raise UserError(f"--scenes must be between 1 and {len(names)} (the number of val scenes), got {scenes}")
    if camera_rate not in CAMERA_RATES:
        raise UserError(f"--camera-rate must be one of {', '.join(map(str, CAMERA_RATES))}, got {camera_rate}")
    out = Path(out)
    _check_target(out)
    faults = SensorFaults() if faults is None else faults
    faults.check(CAMERAS)
    tables = _Tables(seed, faults, frames_12hz=[] if camera_rate == 12 else None)
    _static_tables(tables)
    for i in tqdm(range(scenes), desc="synth scenes", disable=not progress, file=sys.stderr):
        _scene(tables, i, names[i])
    _map(tables, out)
    root = out / VERSION
    root.mkdir(parents=True, exist_ok=True)
    for name in _TABLE_NAMES:
        (root / f"{name}.json").write_text(json.dumps(tables.rows[name], separators=(",", ":")), encoding="utf-8")
    write_submission(out / DETECTIONS_3D, tables.results_3d)
    write_fusion_poly_2d(out / DETECTIONS_2D, tables.frames_2d)
    if tables.frames_12hz is not None:
        write_eagermot_2d(out / DETECTIONS_2D_12HZ, tables.frames_12hz)
    return SynthSummary(out, tuple(names[:scenes]), len(tables.rows["sample"]), len(tables.rows["sample_annotation"]),
                        sum(map(len, tables.results_3d.values())), len(tables.frames_2d),
                        sum(len(f.dets) for f in tables.frames_2d), len(tables.frames_12hz or ()))


def _check_target(out: Path) -> None:
    """Refuse to write over anything but an earlier synthetic dataset."""
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not a directory")
    logs = out / VERSION / "log.json"
    if (out / VERSION).exists():
        try:
            ours = all(log.get("vehicle") == SYNTH_VEHICLE for log in json.loads(logs.read_text(encoding="utf-8")))
        except (OSError, ValueError, AttributeError):
            ours = False
        if not ours:
            raise UserError(f"{out / VERSION}: holds tables that this generator did not write; refusing to "
                            "overwrite them (choose another --out)")


def _static_tables(t: _Tables) -> None:
    for channel in (LIDAR,) + CAMERAS:
        t.add("sensor", token=t.token("sensor", channel), channel=channel,
              modality="lidar" if channel == LIDAR else "camera")
    for cls in CLASSES:
        t.add("category", token=t.token("category", cls), name=CATEGORY[cls], description=f"synthetic {cls}")
    for name in ATTRIBUTES:
        t.add("attribute", token=t.token("attribute", name), name=name, description=name)
    for token, level in VISIBILITY:
        t.add("visibility", token=token, level=level, description=f"visibility of the object is {level[1:]}%")


def _map(t: _Tables, out: Path) -> None:
    """One semantic-prior map covering every log, with a small blank PNG (the devkit checks it exists)."""
    token = t.token("map")
    filename = f"maps/{token}.png"
    (out / "maps").mkdir(parents=True, exist_ok=True)
    (out / filename).write_bytes(_blank_png(64, 64))
    t.add("map", token=token, category="semantic_prior", filename=filename,
          log_tokens=[log["token"] for log in t.rows["log"]])


def _blank_png(width: int, height: int) -> bytes:
    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
    raw = b"".join(b"\x00" + bytes(width) for _ in range(height))
    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


# ------------------------------------------------------------------------------------------- scene
@dataclass(frozen=True)
class _SceneCtx:
    index: int
    logfile: str
    t0_us: int                  # world time zero
    times: SensorTimes
    world: World
    sample_tokens: tuple[str, ...]
    calib: dict[str, str]       # channel -> calibrated_sensor token

    def seconds(self, us) -> float:
        return (int(us) - self.t0_us) * 1e-6


def _scene(t: _Tables, i: int, name: str) -> None:
    rng = np.random.default_rng([t.seed, i])
    start = START_US + i * SCENE_SPACING_US
    keyframes = int(rng.integers(KEYFRAMES[0], KEYFRAMES[1] + 1))
    times = sensor_times(rng, start, keyframes)
    t0 = start - 100_000
    duration = (max(int(c.stamps[-1]) for c in times.cameras.values()) - t0) * 1e-6 + 0.1
    world = make_world(rng, duration, rng.uniform(300.0, 1800.0, 2), rng.uniform(-np.pi, np.pi))
    log = t.add("log", token=t.token("log", i), logfile=f"synth-{t.seed}-{i:04d}", vehicle=SYNTH_VEHICLE,
                date_captured="2018-08-01", location="boston-seaport")
    calib = {ch: _calibrated_sensor(t, i, ch) for ch in (LIDAR,) + CAMERAS}
    samples = tuple(t.token("sample", i, k) for k in range(keyframes))
    ctx = _SceneCtx(i, f"synth-{t.seed}-{i:04d}", t0, times, world, samples, calib)
    t.add("scene", token=t.token("scene", i), log_token=log, nbr_samples=keyframes, first_sample_token=samples[0],
          last_sample_token=samples[-1], name=name, description="synthetic scene: drive, turn, stop")
    for k, tok in enumerate(samples):
        t.add("sample", token=tok, timestamp=int(times.lidar[k]), prev=samples[k - 1] if k else "",
              next=samples[k + 1] if k + 1 < keyframes else "", scene_token=t.token("scene", i))
    _lidar_data(t, ctx)
    cam_tokens = {cam: _camera_data(t, ctx, cam) for cam in CAMERAS}
    annotated = _annotations(t, ctx, rng)
    _detections_3d(t, ctx, rng, annotated)
    _detections_2d(t, ctx, rng, annotated, cam_tokens)


def _calibrated_sensor(t: _Tables, i: int, channel: str) -> str:
    if channel == LIDAR:
        trans, rot, K = LIDAR_TRANSLATION, LIDAR_ROTATION, []
    else:
        cal = CAMERA_RIG[channel]
        trans, rot, K = cal.translation, cal.rotation, cal.intrinsic.tolist()
        if t.faults.miscalibrated:
            m = t.faults.perturb(pose_matrix(cal.translation, cal.rotation), t.seed, i, channel)
            trans, rot = m[:3, 3].tolist(), Rotation.from_matrix(m[:3, :3]).as_quat()[[3, 0, 1, 2]].tolist()
    return t.add("calibrated_sensor", token=t.token("calib", i, channel), sensor_token=t.token("sensor", channel),
                 translation=list(trans), rotation=list(rot), camera_intrinsic=K)


def _ego_pose(t: _Tables, ctx: _SceneCtx, token: str, stamp_us: int) -> str:
    xy, yaw = ctx.world.ego_at(ctx.seconds(stamp_us))
    return t.add("ego_pose", token=token, timestamp=int(stamp_us), translation=[float(xy[0]), float(xy[1]), 0.0],
                 rotation=yaw_quaternion(yaw).tolist())


def _sample_data(t: _Tables, ctx: _SceneCtx, channel: str, tokens: list[str], stamps, keys, samples) -> None:
    """sample_data records (and their ego poses) of one sensor stream, linked by prev/next."""
    lidar = channel == LIDAR
    for j, (tok, us, key, sample) in enumerate(zip(tokens, stamps, keys, samples)):
        folder = "samples" if key else "sweeps"
        ext = "pcd.bin" if lidar else "jpg"
        t.add("sample_data", token=tok, sample_token=sample, ego_pose_token=_ego_pose(t, ctx, tok, us),
              calibrated_sensor_token=ctx.calib[channel], timestamp=int(us), fileformat="pcd" if lidar else "jpg",
              is_key_frame=bool(key), height=0 if lidar else IMAGE_HEIGHT, width=0 if lidar else IMAGE_WIDTH,
              filename=f"{folder}/{channel}/{ctx.logfile}__{channel}__{int(us)}.{ext}",
              prev=tokens[j - 1] if j else "", next=tokens[j + 1] if j + 1 < len(tokens) else "")


def _lidar_data(t: _Tables, ctx: _SceneCtx) -> None:
    tokens = [t.token("sd", ctx.index, LIDAR, k) for k in range(len(ctx.sample_tokens))]
    _sample_data(t, ctx, LIDAR, tokens, ctx.times.lidar, [True] * len(tokens), ctx.sample_tokens)


def _camera_data(t: _Tables, ctx: _SceneCtx, cam: str) -> list[str]:
    ct = ctx.times.cameras[cam]
    tokens = [t.token("sd", ctx.index, cam, j) for j in range(len(ct.stamps))]
    samples = [ctx.sample_tokens[k] for k in ct.keyframe_of()]
    _sample_data(t, ctx, cam, tokens, ct.stamps, ct.is_key, samples)
    return tokens


# --------------------------------------------------------------------------------------- ground truth
@dataclass(frozen=True)
class _Annotated:
    """Per keyframe k the GT state of every object, and which objects are annotated there."""

    mask: np.ndarray            # (K, N) bool
    snapshots: list             # K Snapshots over all N objects
    origins: np.ndarray         # (K, 2) LiDAR position


def _annotations(t: _Tables, ctx: _SceneCtx, rng: np.random.Generator) -> _Annotated:
    world = ctx.world
    snaps, origins = [], []
    for us in ctx.times.lidar:
        snap, origin = _snapshot(rng, world, ctx.seconds(us))
        snaps.append(snap)
        origins.append(origin)
    in_range = np.array([s.dist <= ANNOTATION_RANGE for s in snaps])
    mask = np.zeros_like(in_range)
    for o in range(len(world)):
        k0, k1 = _longest_run(in_range[:, o])
        if k1 > k0:
            mask[k0:k1, o] = True
            _instance(t, ctx, o, range(k0, k1), snaps)
    return _Annotated(mask, snaps, np.asarray(origins))


def _snapshot(rng: np.random.Generator, world: World, time: float) -> tuple[Snapshot, np.ndarray]:
    """Every object's GT at `time` as seen from the LiDAR."""
    boxes, vel = world.boxes_at(time)
    ego_xy, ego_yaw = world.ego_at(time)
    origin = ego_xy + LIDAR_TRANSLATION[0] * np.array([np.cos(ego_yaw), np.sin(ego_yaw)])
    vis = visible_fraction(boxes, origin)
    pts = lidar_points(rng, boxes, origin, vis)
    dist = np.hypot(boxes[:, 0] - origin[0], boxes[:, 1] - origin[1])
    speed = np.hypot(vel[:, 0], vel[:, 1])
    attrs = tuple(_attribute(int(c), bool(p), float(s)) for c, p, s in zip(world.label, world.parked, speed))
    return Snapshot(boxes, vel, world.label, dist, vis, pts, attrs), origin


def _attribute(label: int, parked: bool, speed: float) -> str:
    cls = CLASSES[label]
    if cls == "pedestrian":
        return "pedestrian.moving" if speed > 0.3 else "pedestrian.standing"
    if cls in ("bicycle", "motorcycle"):
        return "cycle.without_rider" if parked else "cycle.with_rider"
    if speed > 0.5:
        return "vehicle.moving"
    return "vehicle.parked" if parked else "vehicle.stopped"


def _longest_run(flags: np.ndarray) -> tuple[int, int]:
    """[start, end) of the longest run of True (end == start if none)."""
    best, start = (0, 0), None
    for k, f in enumerate(list(flags) + [False]):
        if f and start is None:
            start = k
        elif not f and start is not None:
            if k - start > best[1] - best[0]:
                best = (start, k)
            start = None
    return best


def _instance(t: _Tables, ctx: _SceneCtx, o: int, ks: range, snaps: list) -> None:
    label = int(ctx.world.label[o])
    inst = t.token("instance", ctx.index, o)
    tokens = [t.token("ann", ctx.index, o, k) for k in ks]
    for j, k in enumerate(ks):
        s = snaps[k]
        level = int(np.digitize(s.visible[o], [0.4, 0.6, 0.8])) + 1
        t.add("sample_annotation", token=tokens[j], sample_token=ctx.sample_tokens[k], instance_token=inst,
              visibility_token=str(level), attribute_tokens=[t.token("attribute", s.attribute[o])],
              translation=np.round(s.boxes[o, :3], 4).tolist(), size=np.round(s.boxes[o, 3:6], 4).tolist(),
              rotation=np.round(yaw_quaternion(s.boxes[o, 6]), 8).tolist(),
              prev=tokens[j - 1] if j else "", next=tokens[j + 1] if j + 1 < len(tokens) else "",
              num_lidar_pts=int(s.points[o]), num_radar_pts=0)
    t.add("instance", token=inst, category_token=t.token("category", CLASSES[label]), nbr_annotations=len(tokens),
          first_annotation_token=tokens[0], last_annotation_token=tokens[-1])


# ----------------------------------------------------------------------------------------- detections
def _subset(s: Snapshot, sel: np.ndarray) -> Snapshot:
    return Snapshot(s.boxes[sel], s.velocity[sel], s.label[sel], s.dist[sel], s.visible[sel], s.points[sel],
                    tuple(s.attribute[i] for i in np.flatnonzero(sel)))


def _detections_3d(t: _Tables, ctx: _SceneCtx, rng: np.random.Generator, ann: _Annotated) -> None:
    statics, names = ctx.world.statics, ctx.world.static_names
    for k, tok in enumerate(ctx.sample_tokens):
        dets, attrs = detect_3d(rng, _subset(ann.snapshots[k], ann.mask[k]), ann.origins[k])
        dets = Detections3D(np.round(dets.boxes, 3), np.round(dets.velocity, 3), np.round(dets.score, 4), dets.label)
        records = detection_records(tok, dets, attrs)
        idx, boxes, scores = detect_statics(rng, statics, ann.origins[k])
        for j, box, score in zip(idx, boxes, scores):
            records.append({"sample_token": tok, "translation": np.round(box[:3], 3).tolist(),
                            "size": box[3:6].tolist(), "rotation": yaw_quaternion(box[6]).tolist(),
                            "velocity": [0.0, 0.0], "detection_name": names[j],
                            "detection_score": round(float(score), 4), "attribute_name": ""})
        for r in records:
            r["rotation"] = [round(v, 6) for v in r["rotation"]]
        t.results_3d[tok] = records


def _detections_2d(t: _Tables, ctx: _SceneCtx, rng: np.random.Generator, ann: _Annotated,
                   cam_tokens: dict[str, list[str]]) -> None:
    """The 4 Hz stream: per keyframe k >= 1 the mid images (key `<token k>_mid`), then keyframe k's images.

    Occlusion is taken once per stream frame (from the LiDAR at the keyframe, or at the LiDAR midpoint
    for a mid frame) with every object as a potential occluder.
    """
    lidar = ctx.times.lidar
    drawn: dict[tuple[str, int], Frame2D] = {}
    for k, tok in enumerate(ctx.sample_tokens):
        if k:
            mid_time = ctx.seconds(lidar[k - 1] + (lidar[k] - lidar[k - 1]) // 2)
            visible = _snapshot(rng, ctx.world, mid_time)[0].visible
            present = ann.mask[k - 1] & ann.mask[k]
            for cam in CAMERAS:
                j = int(ctx.times.cameras[cam].mid_index[k])
                if j >= 0:               # drawn even for a dead camera: the other draws stay the same
                    drawn[cam, j] = _image(ctx, rng, cam, j, present, visible, tok + MID_SUFFIX, tok,
                                           cam_tokens[cam][j])
                    if t.faults.delivers(cam):
                        t.frames_2d.append(drawn[cam, j])
        for cam in CAMERAS:
            j = int(ctx.times.cameras[cam].key_index[k])
            drawn[cam, j] = _image(ctx, rng, cam, j, ann.mask[k], ann.snapshots[k].visible, tok, tok,
                                   cam_tokens[cam][j])
            if t.faults.delivers(cam):
                t.frames_2d.append(drawn[cam, j])
    if t.frames_12hz is not None:
        _detections_12hz(t, ctx, ann, cam_tokens, drawn)


def _detections_12hz(t: _Tables, ctx: _SceneCtx, ann: _Annotated, cam_tokens: dict[str, list[str]],
                     drawn: dict[tuple[str, int], Frame2D]) -> None:
    """Every camera image: the 4 Hz stream's images as drawn, the others from a generator of their own (so the
    4 Hz files do not depend on the rate). Occlusion per image at its own stamp. Dead cameras are drawn (the
    other draws stay the same) but not written."""
    rng = np.random.default_rng([t.seed, ctx.index, 12])
    for cam in CAMERAS:
        times = ctx.times.cameras[cam]
        for j, k in enumerate(times.keyframe_of()):
            frame = drawn.get((cam, j))
            if frame is None:
                visible = _snapshot(rng, ctx.world, ctx.seconds(times.stamps[j]))[0].visible
                present = ann.mask[k - 1] & ann.mask[k] if k else ann.mask[k]
                tok = ctx.sample_tokens[k]
                frame = _image(ctx, rng, cam, j, present, visible, tok, tok, cam_tokens[cam][j])
            if t.faults.delivers(cam):
                t.frames_12hz.append(frame)


def _image(ctx: _SceneCtx, rng: np.random.Generator, cam: str, j: int, present: np.ndarray, visible: np.ndarray,
           key: str, sample: str, sd_token: str) -> Frame2D:
    """2D detections of one image: present objects at the image's own stamp, projected with the real rig."""
    time = ctx.seconds(ctx.times.cameras[cam].stamps[j])
    boxes, vel = ctx.world.boxes_at(time)
    boxes, vel, label, visible = boxes[present], vel[present], ctx.world.label[present], visible[present]
    ego_xy, ego_yaw = ctx.world.ego_at(time)
    cal = CAMERA_RIG[cam]
    ego = pose_matrix([ego_xy[0], ego_xy[1], 0.0], yaw_quaternion(ego_yaw))
    cam_to_world = ego @ pose_matrix(cal.translation, cal.rotation)
    world_to_cam = invert_rigid(cam_to_world)
    box2d, valid = project_boxes(boxes, cal.intrinsic, world_to_cam, IMAGE_WIDTH, IMAGE_HEIGHT)
    dist = np.hypot(boxes[:, 0] - cam_to_world[0, 3], boxes[:, 1] - cam_to_world[1, 3])
    valid &= dist < CAMERA_RANGE
    inside = _inside_fraction(boxes[valid], box2d[valid], cal.intrinsic, world_to_cam)
    n = int(valid.sum())
    snap = Snapshot(boxes[valid], vel[valid], label[valid], dist[valid], visible[valid], np.zeros(n, np.int64),
                    ("",) * n)
    dets = detect_2d(rng, snap, box2d[valid], inside, IMAGE_WIDTH, IMAGE_HEIGHT)
    dets = Detections2D(np.round(dets.boxes, 2), np.round(dets.score, 4), dets.label)
    return Frame2D(key, sample, key == sample, cam, sd_token, dets)


def _inside_fraction(boxes: np.ndarray, box2d: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray) -> np.ndarray:
    """Area of the clipped 2D box over the area of the unclipped projected box (0 for invalid rows)."""
    if len(boxes) == 0:
        return np.zeros(0)
    pc = camera_points(corners(boxes), world_to_cam)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc @ K.T)[..., :2] / np.maximum(pc[..., 2:3], 1e-3)
    full = (uv[..., 0].max(1) - uv[..., 0].min(1)) * (uv[..., 1].max(1) - uv[..., 1].min(1))
    clipped = np.clip(box2d[:, 2] - box2d[:, 0], 0, None) * np.clip(box2d[:, 3] - box2d[:, 1], 0, None)
    return np.where(full > 0, np.clip(clipped / np.maximum(full, 1e-9), 0.0, 1.0), 0.0)

