"""nuScenes-style detection and tracking files: loaders with errors that name the file and field, and writers.

3D: the nuScenes detection submission, loaded into one `Detections3D` per sample token (global frame).
2D: the Fusion-Poly 4 Hz layout or the EagerMOT per-scene mmdetection layout, both loaded into an ordered
list of `Frame2D` (one camera image each). Out: tracking / detection submissions and both 2D layouts.
"""
from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from fusion_poly_ros.core.types import CAMERAS, CLASS_INDEX, CLASSES, Detections2D, Detections3D, Tracks
from fusion_poly_ros.errors import UserError

from .geometry import quaternion_yaw, yaw_quaternion

# nuScenes detection classes that are not tracked: dropped (and counted) on load.
UNTRACKED_DETECTION_NAMES: tuple[str, ...] = ("barrier", "construction_vehicle", "traffic_cone")
# mmdetection nuImages class id -> tracker class index; ids in MMDET_DROPPED are untracked classes.
MMDET_TO_CLASS: dict[int, int] = {0: 2, 1: 6, 2: 5, 3: 1, 5: 0, 6: 3, 7: 4}
MMDET_DROPPED: dict[int, str] = {4: "construction_vehicle", 8: "traffic_cone", 9: "barrier"}
CLASS_TO_MMDET: dict[int, int] = {c: m for m, c in MMDET_TO_CLASS.items()}
MAX_BOXES_PER_SAMPLE = 500
DEFAULT_META: dict[str, bool] = {"use_camera": True, "use_lidar": True, "use_radar": False,
                                 "use_map": False, "use_external": False}
FUSION_POLY = "fusion_poly"
EAGERMOT = "eagermot"
FORMATS_2D = ("auto", FUSION_POLY, EAGERMOT)
MID_SUFFIX = "_mid"

_FIELDS_3D = (("translation", 3), ("size", 3), ("rotation", 4), ("velocity", 2), ("detection_score", 0))


class FormatError(UserError):
    """A file that does not follow its format; the message names the file and the offending field."""

    def __init__(self, path: str | Path, where: str, problem: str) -> None:
        self.path, self.where = str(path), where
        super().__init__(f"{path}: {where}: {problem}" if where else f"{path}: {problem}")


@dataclass(frozen=True)
class Detections3DFile:
    path: str
    meta: dict
    by_sample: dict[str, Detections3D]   # sample token -> detections (global frame), file order
    dropped: dict[str, int]              # untracked detection_name -> boxes dropped


@dataclass(frozen=True)
class Frame2D:
    """The 2D detections of one camera image."""

    key: str                  # the frame key: the sample token, or "<sample token>_mid" for a mid frame
    sample_token: str         # the keyframe this image belongs to (a mid frame: the keyframe after it)
    is_key_frame: bool
    camera: str
    sample_data_token: str    # camera sample_data token; "" for a Fusion-Poly keyframe loaded without tables
    dets: Detections2D        # labels in tracker class indices


@dataclass(frozen=True)
class Detections2DFile:
    path: str
    fmt: str                  # FUSION_POLY or EAGERMOT
    frames: tuple[Frame2D, ...]   # stream order (file order)
    dropped: dict[str, int]   # reason or untracked class -> boxes (or frames, for unknown_*) dropped


@dataclass(frozen=True)
class CameraTokens:
    """Camera sample_data lookups that resolve 2D files (see NuScenesTables.camera_tokens)."""

    keyframe: Mapping[str, Mapping[str, str]]   # sample token -> camera -> keyframe sample_data token
    channel: Mapping[str, str]                  # camera sample_data token -> camera name


# ----------------------------------------------------------------------------------------------- 3D
def load_detections_3d(path: str | Path) -> Detections3DFile:
    """Load a nuScenes detection submission; boxes of untracked classes are dropped and counted."""
    data = _read_json(path)
    if not isinstance(data, dict) or "results" not in data:
        raise FormatError(path, "results", "missing field (expected {\"meta\": ..., \"results\": {...}})")
    results, meta = data["results"], data.get("meta", {})
    if not isinstance(results, dict):
        raise FormatError(path, "results", f"expected an object keyed by sample token, got {_kind(results)}")
    if not isinstance(meta, dict):
        raise FormatError(path, "meta", f"expected an object, got {_kind(meta)}")
    dropped: Counter = Counter()
    by_sample = {tok: _sample_3d(path, f"results[{tok!r}]", boxes, dropped) for tok, boxes in results.items()}
    return Detections3DFile(str(path), meta, by_sample, dict(dropped))


def _sample_3d(path, where: str, boxes, dropped: Counter) -> Detections3D:
    if not isinstance(boxes, list):
        raise FormatError(path, where, f"expected a list of boxes, got {_kind(boxes)}")
    try:
        names = [b["detection_name"] for b in boxes]
        keep = [b for b, name in zip(boxes, names) if name in CLASS_INDEX]
        cols = {name: _numeric([b[name] for b in keep], width) for name, width in _FIELDS_3D}
    except (KeyError, TypeError):
        cols = None
    if cols is None or any(v is None for v in cols.values()) or \
            not all(n in CLASS_INDEX or n in UNTRACKED_DETECTION_NAMES for n in names):
        _diagnose_3d(path, where, boxes)
        raise FormatError(path, where, "malformed boxes")
    dropped.update(n for n in names if n not in CLASS_INDEX)
    n = len(keep)
    if n == 0:
        return Detections3D.empty()
    with np.errstate(invalid="ignore", divide="ignore"):
        yaw = quaternion_yaw(cols["rotation"])
    box = np.concatenate([cols["translation"], cols["size"], yaw[:, None]], axis=1)
    label = np.array([CLASS_INDEX[b["detection_name"]] for b in keep], dtype=np.int64)
    return Detections3D(box, cols["velocity"], cols["detection_score"], label)


def _diagnose_3d(path, where: str, boxes: list) -> None:
    """Raise a FormatError for the first malformed box field (slow path, only after the fast path failed)."""
    for i, b in enumerate(boxes):
        at = f"{where}[{i}]"
        if not isinstance(b, dict):
            raise FormatError(path, at, f"expected a box object, got {_kind(b)}")
        name = _require(path, at, b, "detection_name")
        if not isinstance(name, str):
            raise FormatError(path, f"{at}.detection_name", f"expected a string, got {_kind(name)}")
        if name not in CLASS_INDEX and name not in UNTRACKED_DETECTION_NAMES:
            known = ", ".join(CLASSES + UNTRACKED_DETECTION_NAMES)
            raise FormatError(path, f"{at}.detection_name", f"unknown class {name!r} (expected one of {known})")
        if name not in CLASS_INDEX:
            continue
        for field, width in _FIELDS_3D:
            _check_number_field(path, at, b, field, width)


# ----------------------------------------------------------------------------------------------- 2D
def detect_2d_format(data: Mapping) -> str:
    """FUSION_POLY if the per-frame objects are keyed by camera names, else EAGERMOT."""
    for entry in data.values():
        if isinstance(entry, dict) and entry:
            return FUSION_POLY if any(str(k).startswith("CAM_") for k in entry) else EAGERMOT
    return FUSION_POLY


def load_detections_2d(path: str | Path, fmt: str = "auto", cameras: CameraTokens | None = None) -> Detections2DFile:
    """Load 2D detections (a Fusion-Poly file, an EagerMOT file, or a directory of EagerMOT per-scene files).

    `cameras` resolves camera sample_data tokens: required for EagerMOT (which names no camera); for
    Fusion-Poly it fills the keyframe images' tokens and checks the mid-frame tokens. Frames whose sample
    or sample_data token is not in `cameras` are dropped and counted.
    """
    if fmt not in FORMATS_2D:
        raise UserError(f"unknown 2D detection format {fmt!r}; expected one of {', '.join(FORMATS_2D)}")
    path = Path(path)
    files = sorted(path.glob("*.json")) if path.is_dir() else [path]
    if path.is_dir() and not files:
        raise UserError(f"{path}: directory holds no *.json 2D detection files")
    frames: list[Frame2D] = []
    dropped: Counter = Counter()
    found = None
    for file in files:
        data = _read_json(file)
        if not isinstance(data, dict):
            raise FormatError(file, "", f"expected an object keyed by frame or sample token, got {_kind(data)}")
        kind = detect_2d_format(data) if fmt == "auto" else fmt
        if found is not None and kind != found:
            raise FormatError(file, "", f"looks like the {kind} layout, unlike the other files ({found})")
        found = kind
        if kind == FUSION_POLY:
            frames += _load_fusion_poly(file, data, cameras, dropped)
        else:
            frames += _load_eagermot(file, data, cameras, dropped)
    return Detections2DFile(str(path), found or FUSION_POLY, tuple(frames), dict(dropped))


def _load_fusion_poly(path, data: dict, cameras: CameraTokens | None, dropped: Counter) -> list[Frame2D]:
    frames = []
    for key, entry in data.items():
        where = f"[{key!r}]"
        if not isinstance(entry, dict):
            raise FormatError(path, where, f"expected an object keyed by camera name, got {_kind(entry)}")
        sample_token, sep, _ = key.partition("_")
        for cam, value in entry.items():
            at = f"{where}[{cam!r}]"
            if cam not in CAMERAS:
                raise FormatError(path, at, f"unknown camera (expected one of {', '.join(CAMERAS)})")
            if sep:
                rows, token = _mid_value(path, at, value)
                known = _check_mid_token(path, at, cam, token, cameras)
            else:
                rows, token = value, _keyframe_token(sample_token, cam, cameras)
                known = token is not None
            dets = _boxes_2d(path, at if not sep else f"{at}.np_boxes", rows)
            if not known:
                dropped["unknown_sample" if not sep else "unknown_sample_data"] += 1
                continue
            frames.append(Frame2D(key, sample_token, not sep, cam, token or "", dets))
    return frames


def _mid_value(path, at: str, value) -> tuple[list, str]:
    if not isinstance(value, dict):
        raise FormatError(path, at, f"a mid frame needs {{\"np_boxes\": [...], \"sample_data_token\": ...}}, "
                                    f"got {_kind(value)}")
    rows = _require(path, at, value, "np_boxes")
    token = _require(path, at, value, "sample_data_token")
    if not isinstance(token, str) or not token:
        raise FormatError(path, f"{at}.sample_data_token", f"expected a non-empty string, got {token!r}")
    return rows, token


def _check_mid_token(path, at: str, cam: str, token: str, cameras: CameraTokens | None) -> bool:
    if cameras is None:
        return True
    channel = cameras.channel.get(token)
    if channel is not None and channel != cam:
        raise FormatError(path, f"{at}.sample_data_token", f"{token!r} is an image of {channel}, not {cam}")
    return channel is not None


def _keyframe_token(sample_token: str, cam: str, cameras: CameraTokens | None) -> str | None:
    """The keyframe image token of `cam` ("" without tables, None if the tables do not know it)."""
    if cameras is None:
        return ""
    return cameras.keyframe.get(sample_token, {}).get(cam)


def _load_eagermot(path, data: dict, cameras: CameraTokens | None, dropped: Counter) -> list[Frame2D]:
    if cameras is None:
        raise UserError(f"{path}: the EagerMOT 2D layout names no cameras; the nuScenes tables are needed "
                        "to resolve its camera sample_data tokens")
    frames = []
    for sample_token, images in data.items():
        where = f"[{sample_token!r}]"
        if not isinstance(images, dict):
            raise FormatError(path, where, f"expected an object keyed by camera sample_data token, "
                                           f"got {_kind(images)}")
        for token, per_label in images.items():
            dets = _eagermot_image(path, f"{where}[{token!r}]", per_label, dropped)
            camera = cameras.channel.get(token)
            if camera is None:
                dropped["unknown_sample_data"] += 1
                continue
            is_key = cameras.keyframe.get(sample_token, {}).get(camera) == token
            frames.append(Frame2D(sample_token, sample_token, is_key, camera, token, dets))
    return frames


def _eagermot_image(path, at: str, per_label, dropped: Counter) -> Detections2D:
    if not isinstance(per_label, dict):
        raise FormatError(path, at, f"expected an object keyed by mmdet class id, got {_kind(per_label)}")
    parts = []
    for key, rows in per_label.items():
        field = f"{at}[{key!r}]"
        try:
            mmdet = int(key)
        except ValueError:
            raise FormatError(path, field, "class key must be an mmdet nuImages class id (0..9)") from None
        if mmdet not in MMDET_TO_CLASS and mmdet not in MMDET_DROPPED:
            raise FormatError(path, field, f"unknown mmdet nuImages class id {mmdet} (expected 0..9)")
        arr = _rows(path, field, rows, 5)
        if mmdet in MMDET_DROPPED:
            dropped[MMDET_DROPPED[mmdet]] += len(arr)
            continue
        parts.append(Detections2D(arr[:, :4], arr[:, 4], np.full(len(arr), MMDET_TO_CLASS[mmdet])))
    if not parts:
        return Detections2D.empty()
    return Detections2D(np.concatenate([p.boxes for p in parts]), np.concatenate([p.score for p in parts]),
                        np.concatenate([p.label for p in parts]))


def _boxes_2d(path, at: str, rows) -> Detections2D:
    """Fusion-Poly rows [x1, y1, x2, y2, score, label] with labels already in tracker indices."""
    arr = _rows(path, at, rows, 6)
    label = arr[:, 5]
    bad = (label != np.round(label)) | (label < 0) | (label >= len(CLASSES))
    if bad.any():
        i = int(np.argmax(bad))
        raise FormatError(path, f"{at}[{i}][5]", f"unknown class label {label[i]:g} (expected an integer 0..6: "
                                                 f"{', '.join(CLASSES)})")
    return Detections2D(arr[:, :4], arr[:, 4], label.astype(np.int64))


def _rows(path, at: str, rows, width: int) -> np.ndarray:
    """(M, width) float array of a list of numeric rows, or a FormatError naming the bad row."""
    if not isinstance(rows, list):
        raise FormatError(path, at, f"expected a list of boxes, got {_kind(rows)}")
    if not rows:
        return np.zeros((0, width))
    arr = _numeric(rows, width)
    if arr is not None:
        return arr
    for i, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != width or not all(_is_number(v) for v in row):
            raise FormatError(path, f"{at}[{i}]", f"expected a list of {width} numbers, got {row!r}")
    raise FormatError(path, at, "malformed boxes")


# ------------------------------------------------------------------------------------------ writers
def tracking_records(sample_token: str, tracks: Tracks) -> list[dict]:
    """Tracking-submission boxes of one keyframe, sorted by descending score and capped at 500."""
    order = np.argsort(-tracks.score, kind="stable")[:MAX_BOXES_PER_SAMPLE]
    quat = yaw_quaternion(tracks.boxes[order, 6])
    return [{
        "sample_token": sample_token,
        "translation": tracks.boxes[i, :3].tolist(),
        "size": tracks.boxes[i, 3:6].tolist(),
        "rotation": q.tolist(),
        "velocity": tracks.velocity[i].tolist(),
        "tracking_id": str(int(tracks.id[i])),
        "tracking_name": CLASSES[int(tracks.label[i])],
        "tracking_score": float(tracks.score[i]),
    } for i, q in zip(order, quat)]


def detection_records(sample_token: str, dets: Detections3D, attributes: Sequence[str] | None = None) -> list[dict]:
    """Detection-submission boxes of one sample, in the given order (`attributes`: one name per box)."""
    quat = yaw_quaternion(dets.boxes[:, 6])
    attrs = attributes if attributes is not None else [""] * len(dets)
    return [{
        "sample_token": sample_token,
        "translation": dets.boxes[i, :3].tolist(),
        "size": dets.boxes[i, 3:6].tolist(),
        "rotation": quat[i].tolist(),
        "velocity": dets.velocity[i].tolist(),
        "detection_name": CLASSES[int(dets.label[i])],
        "detection_score": float(dets.score[i]),
        "attribute_name": attrs[i],
    } for i in range(len(dets))]


def write_submission(path: str | Path, results: Mapping[str, list[dict]], meta: Mapping | None = None) -> None:
    """Write `{"meta": ..., "results": ...}`; raises ValueError if a sample has more than 500 boxes."""
    for token, boxes in results.items():
        if len(boxes) > MAX_BOXES_PER_SAMPLE:
            raise ValueError(f"sample {token}: {len(boxes)} boxes, nuScenes allows at most {MAX_BOXES_PER_SAMPLE}")
    _write_json(path, {"meta": dict(DEFAULT_META if meta is None else meta), "results": dict(results)})


def write_tracking_submission(path: str | Path, tracks_by_sample: Mapping[str, Tracks],
                              sample_tokens: Iterable[str] | None = None, meta: Mapping | None = None) -> None:
    """Write a nuScenes tracking submission; tokens in `sample_tokens` without tracks get an empty list."""
    results = {tok: tracking_records(tok, tr) for tok, tr in tracks_by_sample.items()}
    for tok in sample_tokens or ():
        results.setdefault(tok, [])
    write_submission(path, results, meta)


def write_fusion_poly_2d(path: str | Path, frames: Iterable[Frame2D]) -> None:
    """Write frames in the Fusion-Poly layout, one entry per frame key in first-seen order.

    Raises ValueError for a mid frame without its camera sample_data token (the layout requires it).
    """
    out: dict[str, dict] = {}
    for f in frames:
        if f.key != f.sample_token and not f.sample_data_token:
            raise ValueError(f"mid frame {f.key} {f.camera}: no camera sample_data token")
        rows = np.concatenate([f.dets.boxes, f.dets.score[:, None]], axis=1).tolist()
        rows = [r + [int(lab)] for r, lab in zip(rows, f.dets.label)]
        entry = out.setdefault(f.key, {})
        if f.key == f.sample_token:
            entry[f.camera] = rows
        else:
            entry[f.camera] = {"np_boxes": rows, "sample_data_token": f.sample_data_token}
    _write_json(path, out)


def write_eagermot_2d(path: str | Path, frames: Iterable[Frame2D]) -> None:
    """Write frames in the EagerMOT layout: sample -> camera sample_data token -> mmdet id -> rows."""
    out: dict[str, dict] = {}
    for f in frames:
        per_label: dict[str, list] = {}
        for lab in np.unique(f.dets.label):
            sel = f.dets.label == lab
            rows = np.concatenate([f.dets.boxes[sel], f.dets.score[sel, None]], axis=1).tolist()
            per_label[str(CLASS_TO_MMDET[int(lab)])] = rows
        out.setdefault(f.sample_token, {})[f.sample_data_token] = per_label
    _write_json(path, out)


# ---------------------------------------------------------------------------------------- helpers
def _read_json(path) -> object:
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise UserError(f"{path}: file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: not valid JSON ({exc})") from None


def _write_json(path, data) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(data, separators=(",", ":")), encoding="utf-8")


def _numeric(values: list, width: int) -> np.ndarray | None:
    """Strictly numeric (n, width) array ((n,) if width == 0), or None if types or shape are wrong."""
    try:
        arr = np.asarray(values)
    except ValueError:
        return None
    expected = (len(values),) if width == 0 else (len(values), width)
    if len(values) == 0:
        return np.zeros(expected)
    if arr.shape != expected or arr.dtype.kind not in "iuf":
        return None
    return arr.astype(np.float64)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _kind(v) -> str:
    return {dict: "an object", list: "a list", str: "a string", type(None): "null"}.get(type(v), type(v).__name__)


def _require(path, at: str, obj: dict, field: str):
    if field not in obj:
        raise FormatError(path, f"{at}.{field}", "missing field")
    return obj[field]


def _check_number_field(path, at: str, box: dict, field: str, width: int) -> None:
    value = _require(path, at, box, field)
    if width == 0:
        if not _is_number(value):
            raise FormatError(path, f"{at}.{field}", f"expected a number, got {value!r}")
    elif not isinstance(value, list) or len(value) != width or not all(_is_number(v) for v in value):
        raise FormatError(path, f"{at}.{field}", f"expected a list of {width} numbers, got {value!r}")
