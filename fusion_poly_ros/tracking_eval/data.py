"""Ground truth and submission as flat box arrays, filtered and turned into tracks as the devkit does.

The devkit's steps, reproduced on arrays: GT of the split's samples (tracking classes, annotation table
order); the BEV range cut per class measured from the ego pose at the LIDAR_TOP keyframe; GT boxes without
LiDAR or radar points removed; bicycles and motorcycles inside a bicycle rack removed; each predicted box's
score replaced by the mean score of its track (per scene and tracking_id); and holes inside every track
filled by linear interpolation (with the devkit's weights, appended after the frame's own boxes).
"""
from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from fusion_poly_ros.core.types import CLASS_INDEX, CLASSES
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.nuscenes.splits import split_scene_names
from fusion_poly_ros.nuscenes.tables import CATEGORY_TO_CLASS, LIDAR

from .settings import BIKE_RACK, CLASS_RANGE, RACK_FILTERED

_RANGE = np.array([CLASS_RANGE[c] for c in CLASSES], dtype=np.float64)
_RACK_CLASSES = np.array([CLASS_INDEX[c] for c in RACK_FILTERED])
_APPENDED = 1 << 20          # in-frame order of interpolated boxes starts here (after the frame's own boxes)


@dataclass(frozen=True)
class Frames:
    """The evaluated scenes: per scene its keyframe stamps in order; per sample token its place and ego pose."""

    scene_names: tuple[str, ...]
    scene_tokens: tuple[str, ...]
    timestamps: tuple[np.ndarray, ...]              # per scene, int64 microseconds in `next` order
    place: Mapping[str, tuple[int, int]]            # sample token -> (scene index, frame index)
    ego: Mapping[str, tuple[float, float, float]]   # sample token -> ego translation at the LiDAR keyframe
    sample_tokens: frozenset[str]                   # the split's samples: what a submission must cover


@dataclass(frozen=True)
class Boxes:
    """Boxes as columns. `track` is unique per (scene, tracking id); `order` sorts boxes within a frame."""

    scene: np.ndarray      # int64
    frame: np.ndarray      # int64
    label: np.ndarray      # int64 class index
    track: np.ndarray      # int64
    order: np.ndarray      # int64
    xy: np.ndarray         # (N, 2) float64, global BEV centre
    score: np.ndarray      # float64 (track mean for predictions, -1 for GT)

    def __len__(self) -> int:
        return len(self.scene)

    def take(self, index: np.ndarray) -> "Boxes":
        return Boxes(self.scene[index], self.frame[index], self.label[index], self.track[index],
                     self.order[index], self.xy[index], self.score[index])

    @staticmethod
    def concat(parts: Sequence["Boxes"]) -> "Boxes":
        return Boxes(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                       ("scene", "frame", "label", "track", "order", "xy", "score")))


@dataclass(frozen=True)
class RawBoxes:
    """Boxes as loaded, before filtering: what the range, points and bike-rack filters need."""

    sample: list[str]
    label: np.ndarray
    track_key: list          # per box, a hashable id unique within the scene
    xyz: np.ndarray          # (N, 3)
    num_pts: np.ndarray      # int64; -1 when unknown (predictions)
    score: np.ndarray


def _read(root: Path, table: str) -> list[dict]:
    path = root / f"{table}.json"
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise UserError(f"{path}: nuScenes table not found") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: not valid JSON ({exc})") from exc


@dataclass(frozen=True)
class Tables:
    frames: Frames
    gt: RawBoxes
    racks: Mapping[str, np.ndarray]     # sample token -> (K, 10) translation, size (w, l, h), rotation (w, x, y, z)


def load_tables(dataroot: str | Path, version: str, split: str) -> Tables:
    """The split's frames, GT boxes and bike racks from `<dataroot>/<version>/*.json`."""
    root = Path(dataroot) / version
    if not root.is_dir():
        raise UserError(f"{root}: nuScenes table directory not found (check --dataroot and --version)")
    names = set(split_scene_names(split, version))
    try:
        scenes = [s for s in _read(root, "scene") if s["name"] in names]
        samples = {s["token"]: s for s in _read(root, "sample")}
        frames = _frames(root, scenes, samples)
        gt, racks = _ground_truth(root, frames)
    except (KeyError, TypeError, IndexError) as exc:
        raise UserError(f"{root}: malformed nuScenes table record (missing or bad field {exc})") from exc
    if not frames.place:
        raise UserError(f"{root}: no sample of split {split!r} in the tables")
    return Tables(frames, gt, racks)


def split_sample_tokens(dataroot: str | Path, version: str, split: str) -> set[str]:
    """Tokens of every sample of the split's scenes (what a submission must cover), from two small tables."""
    root = Path(dataroot) / version
    if not root.is_dir():
        raise UserError(f"{root}: nuScenes table directory not found (check --dataroot and --version)")
    names = set(split_scene_names(split, version))
    try:
        chosen = {s["token"] for s in _read(root, "scene") if s["name"] in names}
        return {s["token"] for s in _read(root, "sample") if s["scene_token"] in chosen}
    except (KeyError, TypeError) as exc:
        raise UserError(f"{root}: malformed nuScenes table record (missing or bad field {exc})") from exc


def _frames(root: Path, scenes: list[dict], samples: dict) -> Frames:
    channel = {s["token"]: s["channel"] for s in _read(root, "sensor")}
    lidar_calib = {c["token"] for c in _read(root, "calibrated_sensor") if channel.get(c["sensor_token"]) == LIDAR}
    chosen = {s["token"] for s in scenes}
    wanted = {tok for tok, s in samples.items() if s["scene_token"] in chosen}
    pose_of_sample: dict[str, str] = {}
    for sd in _read(root, "sample_data"):      # the last LIDAR_TOP keyframe of a sample wins, as in the devkit
        if sd["is_key_frame"] and sd["calibrated_sensor_token"] in lidar_calib and sd["sample_token"] in wanted:
            pose_of_sample[sd["sample_token"]] = sd["ego_pose_token"]
    needed = set(pose_of_sample.values())
    poses = {p["token"]: tuple(float(v) for v in p["translation"]) for p in _read(root, "ego_pose")
             if p["token"] in needed}
    place, stamps = {}, []
    for i, scene in enumerate(scenes):
        chain, tok = [], scene["first_sample_token"]
        while True:
            chain.append(tok)
            if tok == scene["last_sample_token"] or len(chain) > len(samples):
                break
            tok = samples[tok]["next"]
        stamps.append(np.array([samples[t]["timestamp"] for t in chain], dtype=np.int64))
        place.update((t, (i, k)) for k, t in enumerate(chain))
    unlinked = sorted(wanted - set(place))
    if unlinked:
        raise UserError(f"{root / 'sample.json'}: sample {unlinked[0]!r} is not on its scene's next-chain")
    missing = sorted(wanted - set(pose_of_sample))
    if missing:
        raise UserError(f"{root / 'sample_data.json'}: sample {missing[0]!r} has no {LIDAR} keyframe")
    ego = {t: poses[pose_of_sample[t]] for t in place}
    return Frames(tuple(s["name"] for s in scenes), tuple(s["token"] for s in scenes), tuple(stamps), place, ego,
                  frozenset(wanted))


def _ground_truth(root: Path, frames: Frames) -> tuple[RawBoxes, dict[str, np.ndarray]]:
    category = {c["token"]: c["name"] for c in _read(root, "category")}
    inst_category = {i["token"]: category[i["category_token"]] for i in _read(root, "instance")}
    rows, racks = [], defaultdict(list)
    for a in _read(root, "sample_annotation"):
        if a["sample_token"] not in frames.place:
            continue
        name = inst_category[a["instance_token"]]
        cls = CATEGORY_TO_CLASS.get(name)
        if cls is not None:
            rows.append((a, CLASS_INDEX[cls]))
        elif name == BIKE_RACK:
            racks[a["sample_token"]].append([*a["translation"], *a["size"], *a["rotation"]])
    gt = RawBoxes(
        sample=[a["sample_token"] for a, _ in rows],
        label=np.array([c for _, c in rows], dtype=np.int64),
        track_key=[a["instance_token"] for a, _ in rows],
        xyz=np.array([a["translation"] for a, _ in rows], dtype=np.float64).reshape(-1, 3),
        num_pts=np.array([a["num_lidar_pts"] + a["num_radar_pts"] for a, _ in rows], dtype=np.int64),
        score=np.full(len(rows), -1.0))
    return gt, {t: np.array(r, dtype=np.float64) for t, r in racks.items()}


def prediction_boxes(results: Mapping[str, list]) -> RawBoxes:
    """The submission's boxes in file order, each under the sample it is listed for (validated beforehand)."""
    flat = [b for boxes in results.values() for b in boxes]
    return RawBoxes(
        sample=[token for token, boxes in results.items() for _ in boxes],
        label=np.array([CLASS_INDEX[b["tracking_name"]] for b in flat], dtype=np.int64),
        track_key=[b["tracking_id"] for b in flat],
        xyz=np.array([b["translation"] for b in flat], dtype=np.float64).reshape(-1, 3),
        num_pts=np.array([int(b.get("num_pts", -1)) for b in flat], dtype=np.int64),
        score=np.array([float(b["tracking_score"]) for b in flat], dtype=np.float64))


def _in_rack(xyz: np.ndarray, racks: np.ndarray) -> np.ndarray:
    """(N,) whether each point lies inside (boundary included) any of the (K, 10) rack boxes."""
    if len(racks) == 0 or len(xyz) == 0:
        return np.zeros(len(xyz), dtype=bool)
    q = racks[:, 6:10] / np.linalg.norm(racks[:, 6:10], axis=1, keepdims=True)
    w, x, y, z = q.T
    rot = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                    np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                    np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)
    local = np.einsum("kji,nkj->nki", rot, xyz[:, None, :] - racks[None, :, :3])   # (N, K, 3) in box axes
    half = racks[None, :, [4, 3, 5]] / 2                                              # l, w, h halves
    return np.any(np.all(np.abs(local) <= half, axis=-1), axis=1)


def keep_mask(raw: RawBoxes, frames: Frames, racks: Mapping[str, np.ndarray]) -> np.ndarray:
    """The devkit's filters: BEV range per class (strict), boxes with zero points, bikes in bike racks."""
    n = len(raw.sample)
    if n == 0:
        return np.zeros(0, dtype=bool)
    ego = np.array([frames.ego[t] for t in raw.sample], dtype=np.float64)
    rel = raw.xyz - ego
    dist = np.sqrt(np.sum(rel[:, :2] ** 2, axis=1))
    keep = (dist < _RANGE[raw.label]) & (raw.num_pts != 0)
    bikes = np.flatnonzero(keep & np.isin(raw.label, _RACK_CLASSES))
    by_sample: dict[str, list[int]] = defaultdict(list)
    for i in bikes:
        if raw.sample[i] in racks:
            by_sample[raw.sample[i]].append(i)
    for token, idx in by_sample.items():
        idx = np.array(idx)
        keep[idx[_in_rack(raw.xyz[idx], racks[token])]] = False
    return keep


def build_tracks(raw: RawBoxes, frames: Frames, racks: Mapping[str, np.ndarray], average_scores: bool,
                 track_ids: dict | None = None) -> Boxes:
    """Filter, (for predictions) average scores per track, and interpolate holes; returns all boxes."""
    keep = np.flatnonzero(keep_mask(raw, frames, racks))
    ids = {} if track_ids is None else track_ids
    place = np.array([frames.place[raw.sample[i]] for i in keep], dtype=np.int64).reshape(-1, 2)
    scene, frame = place[:, 0], place[:, 1]
    track = np.array([ids.setdefault((s, raw.track_key[i]), len(ids)) for s, i in zip(scene.tolist(), keep)],
                     dtype=np.int64)
    order = _order_in_sample(scene, frame)
    boxes = Boxes(scene, frame, raw.label[keep], track, order, raw.xyz[keep, :2].copy(), raw.score[keep].copy())
    if average_scores:
        boxes = _average_scores(boxes)
    return _interpolate(boxes, frames)


def _order_in_sample(scene: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Position of each box among the kept boxes of its sample (input order is file order)."""
    n = len(scene)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    key = scene * (1 << 32) + frame
    idx = np.argsort(key, kind="stable")
    sorted_key = key[idx]
    starts = np.r_[0, np.flatnonzero(np.diff(sorted_key)) + 1]
    run_start = np.repeat(starts, np.diff(np.r_[starts, n]))
    order = np.empty(n, dtype=np.int64)
    order[idx] = np.arange(n) - run_start
    return order


def _track_sorted(boxes: Boxes) -> tuple[np.ndarray, np.ndarray]:
    """Indices sorted by (track, frame, order) and the start of each track's run in that order."""
    idx = np.lexsort((boxes.order, boxes.frame, boxes.track))
    starts = np.r_[0, np.flatnonzero(np.diff(boxes.track[idx])) + 1] if len(idx) else np.zeros(0, dtype=np.int64)
    return idx, starts


def _average_scores(boxes: Boxes) -> Boxes:
    """Each box's score becomes np.mean of its track's scores (in time order, as the devkit sums them)."""
    idx, starts = _track_sorted(boxes)
    scores = np.ascontiguousarray(boxes.score[idx])
    ends = np.r_[starts[1:], len(idx)]
    means = np.array([scores[s:e].mean() for s, e in zip(starts.tolist(), ends.tolist())])
    out = np.empty_like(boxes.score)
    out[idx] = np.repeat(means, ends - starts)
    return Boxes(boxes.scene, boxes.frame, boxes.label, boxes.track, boxes.order, boxes.xy, out)


def _interpolate(boxes: Boxes, frames: Frames) -> Boxes:
    """Fill every missing frame strictly inside a track by the devkit's linear interpolation."""
    if len(boxes) == 0:
        return boxes
    idx, starts = _track_sorted(boxes)
    b = boxes.take(idx)
    same = b.track[1:] == b.track[:-1]
    gap = np.flatnonzero(same & (b.frame[1:] - b.frame[:-1] > 1))        # left box index of each hole
    if len(gap) == 0:
        return boxes
    missing = b.frame[gap + 1] - b.frame[gap] - 1
    left = np.repeat(gap, missing)
    right = left + 1
    step = np.arange(len(left)) - np.repeat(np.cumsum(missing) - missing, missing) + 1
    frame = b.frame[left] + step
    scene = b.scene[left]
    stamps = _stamps(frames, scene, np.stack([b.frame[left], frame, b.frame[right]]))
    ratio = (stamps[2] - stamps[1]).astype(np.float64) / (stamps[2] - stamps[0]).astype(np.float64)
    xy = (1.0 - ratio)[:, None] * b.xy[left] + ratio[:, None] * b.xy[right]
    score = (1.0 - ratio) * b.score[left] + ratio * b.score[right]
    rank = _first_seen_rank(b, starts)
    added = Boxes(scene, frame, b.label[right], b.track[left], _APPENDED + rank[b.track[left]], xy, score)
    return Boxes.concat([boxes, added])


def _stamps(frames: Frames, scene: np.ndarray, frame_idx: np.ndarray) -> np.ndarray:
    offsets = np.cumsum([0] + [len(t) for t in frames.timestamps])
    flat = np.concatenate(frames.timestamps)
    return flat[offsets[scene][None, :] + frame_idx]


def _first_seen_rank(b: Boxes, starts: np.ndarray) -> np.ndarray:
    """Per track id: its rank among the scene's tracks by first box (frame, then order): the devkit's dict order."""
    first = starts
    key = np.lexsort((b.order[first], b.frame[first], b.scene[first]))
    rank = np.zeros(int(b.track.max()) + 1, dtype=np.int64)
    rank[b.track[first][key]] = np.arange(len(first))
    return rank
