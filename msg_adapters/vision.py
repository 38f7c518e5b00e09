"""Optional vision_msgs support (Detection3DArray / Detection2DArray), duck-typed for either backend.

vision_msgs has no PyPI wheel; with rclpy it is used only if `vision_msgs.msg` is importable. For rosbags the
definitions below (vision_msgs 4.x, ROS 2) can be registered with `register_vision_msgs`.
Conventions: BoundingBox3D.size = (l, w, h) along the box (x, y, z) axes; the class of a detection is its
highest-scoring hypothesis, whose class_id is a class name (a decimal wire id is also accepted); velocity is
not carried (decoded as 0).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from fusion_poly_ros.core.types import CLASSES, Detections2D, Detections3D, Tracks

from .backend import RosbagsTypes, from_time, make_header, resolve_types
from .classes import ClassMap, get_class_map
from .decoded import Decoded2D, Decoded3D, finish_2d, finish_3d
from .errors import DecodeError
from .transforms import quat_to_yaw, yaw_to_quat

VISION_MSGS_DEFS: dict[str, str] = {
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose":
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n",
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/Detection3D": "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
                                   "vision_msgs/BoundingBox3D bbox\nstring id\n",
    "vision_msgs/msg/Detection3DArray": "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n",
    "vision_msgs/msg/Detection2D": "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
                                   "vision_msgs/BoundingBox2D bbox\nstring id\n",
    "vision_msgs/msg/Detection2DArray": "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n",
}


def register_vision_msgs(types: RosbagsTypes) -> None:
    """Register the vision_msgs definitions in a rosbags typestore (no-op if already present)."""
    from rosbags.typesys import get_types_from_msg
    missing = {}
    for name, text in VISION_MSGS_DEFS.items():
        if name not in types.store.types:
            missing.update(get_types_from_msg(text, name))
    if missing:
        types.store.register(missing)


def has_vision_msgs(types: Any = None) -> bool:
    """True if Detection3DArray/Detection2DArray are available in this backend."""
    t = resolve_types(types)
    return t.has("vision_msgs/msg/Detection3DArray") and t.has("vision_msgs/msg/Detection2DArray")


def decode_detection3d_array(msg: Any, classes: ClassMap | None = None) -> Decoded3D:
    """Decoded3D from a Detection3DArray (rows without hypotheses are dropped as "no_hypothesis")."""
    classes = classes or get_class_map()
    try:
        dets = list(msg.detections)
        rows = [_row3d(d) for d in dets]
        stamp, frame_id = from_time(msg.header.stamp), str(msg.header.frame_id)
    except (AttributeError, TypeError, ValueError) as exc:
        raise DecodeError(f"Detection3DArray: unreadable message ({exc})") from exc
    arr = np.array([r[:8] for r in rows], dtype=np.float64).reshape(-1, 8)
    names = [r[8] for r in rows]
    boxes = np.column_stack([arr[:, :3], arr[:, 4], arr[:, 3], arr[:, 5], arr[:, 6]])
    labels = np.array([classes.label_of_name(n) if n is not None else -1 for n in names], dtype=np.int64)
    no_hyp = np.array([n is None for n in names], dtype=bool)
    return finish_3d(boxes, np.zeros((len(rows), 2)), arr[:, 7], labels, stamp, frame_id,
                     extra_drops={"no_hypothesis": no_hyp})


def decode_detection2d_array(msg: Any, classes: ClassMap | None = None) -> Decoded2D:
    """Decoded2D from a Detection2DArray (centre/size boxes become x1 y1 x2 y2)."""
    classes = classes or get_class_map()
    try:
        rows = [_row2d(d) for d in msg.detections]
        stamp, frame_id = from_time(msg.header.stamp), str(msg.header.frame_id)
    except (AttributeError, TypeError, ValueError) as exc:
        raise DecodeError(f"Detection2DArray: unreadable message ({exc})") from exc
    arr = np.array([r[:5] for r in rows], dtype=np.float64).reshape(-1, 5)
    names = [r[5] for r in rows]
    half = 0.5 * arr[:, 2:4]
    boxes = np.column_stack([arr[:, :2] - half, arr[:, :2] + half])
    labels = np.array([classes.label_of_name(n) if n is not None else -1 for n in names], dtype=np.int64)
    no_hyp = np.array([n is None for n in names], dtype=bool)
    return finish_2d(boxes, arr[:, 4], labels, stamp, frame_id, extra_drops={"no_hypothesis": no_hyp})


def _best(results: Any) -> tuple[str | None, float]:
    best = max(results, key=lambda r: r.hypothesis.score, default=None)
    return (None, np.nan) if best is None else (str(best.hypothesis.class_id), float(best.hypothesis.score))


def _row3d(d: Any) -> tuple:
    c, s = d.bbox.center, d.bbox.size
    o = c.orientation
    name, score = _best(d.results)
    yaw = float(quat_to_yaw(np.array([o.x, o.y, o.z, o.w], dtype=np.float64)))
    return (c.position.x, c.position.y, c.position.z, s.x, s.y, s.z, yaw, score, name)


def _row2d(d: Any) -> tuple:
    c = d.bbox.center.position
    name, score = _best(d.results)
    return (c.x, c.y, d.bbox.size_x, d.bbox.size_y, score, name)


def encode_detection3d_array(boxes: np.ndarray, score: np.ndarray, label: np.ndarray, stamp: float,
                             frame_id: str, ids: np.ndarray | None = None, types: Any = None) -> Any:
    """Detection3DArray: one Detection3D per box [x y z w l h yaw] with one hypothesis (class name, score)."""
    types = resolve_types(types)
    header = make_header(types, stamp, frame_id)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    quat = yaw_to_quat(boxes[:, 6]).tolist()
    b = boxes.tolist()
    names = [CLASSES[c] for c in np.asarray(label, dtype=np.int64).tolist()]
    id_str = [""] * len(b) if ids is None else [str(i) for i in np.asarray(ids).tolist()]
    new = types.new
    dets = []
    for k, (row, q, name, s) in enumerate(zip(b, quat, names, np.asarray(score, dtype=np.float64).tolist())):
        pose = new("geometry_msgs/msg/Pose",
                   position=new("geometry_msgs/msg/Point", x=row[0], y=row[1], z=row[2]),
                   orientation=new("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]))
        hyp = new("vision_msgs/msg/ObjectHypothesisWithPose",
                  hypothesis=new("vision_msgs/msg/ObjectHypothesis", class_id=name, score=s),
                  pose=new("geometry_msgs/msg/PoseWithCovariance", pose=pose))
        bbox = new("vision_msgs/msg/BoundingBox3D", center=pose,
                   size=new("geometry_msgs/msg/Vector3", x=row[4], y=row[3], z=row[5]))
        dets.append(new("vision_msgs/msg/Detection3D", header=header, results=[hyp], bbox=bbox, id=id_str[k]))
    return new("vision_msgs/msg/Detection3DArray", header=header, detections=dets)


def encode_tracks_detection3d_array(tracks: Tracks, stamp: float, frame_id: str, types: Any = None) -> Any:
    """Tracks as a Detection3DArray (id = track id as a string; velocity/age/hits are not carried)."""
    return encode_detection3d_array(tracks.boxes, tracks.score, tracks.label, stamp, frame_id, tracks.id, types)


def encode_detections3d_array(dets: Detections3D, stamp: float, frame_id: str, types: Any = None) -> Any:
    """Detections3D as a Detection3DArray (velocity not carried)."""
    return encode_detection3d_array(dets.boxes, dets.score, dets.label, stamp, frame_id, None, types)


def encode_detection2d_array(dets: Detections2D, stamp: float, frame_id: str, types: Any = None) -> Any:
    """Detections2D as a Detection2DArray (centre + size, one hypothesis per box)."""
    types = resolve_types(types)
    new = types.new
    header = make_header(types, stamp, frame_id)
    b = dets.boxes
    rows = np.column_stack([(b[:, :2] + b[:, 2:]) / 2, b[:, 2:] - b[:, :2]]).tolist()
    names = [CLASSES[c] for c in dets.label.tolist()]
    out = []
    for row, name, s in zip(rows, names, dets.score.tolist()):
        hyp = new("vision_msgs/msg/ObjectHypothesisWithPose",
                  hypothesis=new("vision_msgs/msg/ObjectHypothesis", class_id=name, score=s))
        center = new("vision_msgs/msg/Pose2D", position=new("vision_msgs/msg/Point2D", x=row[0], y=row[1]))
        bbox = new("vision_msgs/msg/BoundingBox2D", center=center, size_x=row[2], size_y=row[3])
        out.append(new("vision_msgs/msg/Detection2D", header=header, results=[hyp], bbox=bbox))
    return new("vision_msgs/msg/Detection2DArray", header=header, detections=out)
