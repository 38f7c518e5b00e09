"""Camera intrinsics (CameraInfo), camera extrinsics (TransformStamped) and ego pose (Odometry)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .backend import from_time, make_header, resolve_types
from .cdr import Header, Reader
from .errors import DecodeError
from .transforms import matrix_to_quat, pose_matrix


@dataclass(frozen=True)
class CameraCalib:
    """Intrinsics K (3x3, pixels), image size and the camera (optical) frame id."""

    K: np.ndarray
    width: int
    height: int
    frame_id: str
    stamp: float = 0.0


@dataclass(frozen=True)
class Extrinsics:
    """`matrix` = T_parent<-child (4x4): maps points in `child_frame` (camera) into `parent_frame` (ego)."""

    parent_frame: str
    child_frame: str
    matrix: np.ndarray
    stamp: float = 0.0


@dataclass(frozen=True)
class EgoPose:
    """`matrix` = T_world<-ego (4x4) at `stamp`; frames from the Odometry header / child_frame_id."""

    stamp: float
    matrix: np.ndarray
    frame_id: str
    child_frame_id: str


def encode_camera_info(K: np.ndarray, width: int, height: int, frame_id: str, stamp: float = 0.0,
                       types: Any = None) -> Any:
    """CameraInfo for an undistorted pinhole camera (plumb_bob, D = 0, R = I, P = [K | 0])."""
    types = resolve_types(types)
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    P = np.hstack([K, np.zeros((3, 1))])
    return types.new(
        "sensor_msgs/msg/CameraInfo", header=make_header(types, stamp, frame_id), width=int(width),
        height=int(height), distortion_model="plumb_bob", d=np.zeros(5), k=K.reshape(-1),
        r=np.eye(3).reshape(-1), p=P.reshape(-1))


def decode_camera_info(msg: Any) -> CameraCalib:
    """CameraCalib from a CameraInfo; DecodeError if K is missing, non-finite or uncalibrated."""
    try:
        k = np.asarray(msg.k, dtype=np.float64).reshape(-1)
        width, height = int(msg.width), int(msg.height)
        frame_id, stamp = str(msg.header.frame_id), from_time(msg.header.stamp)
    except (AttributeError, TypeError, ValueError) as exc:
        raise DecodeError(f"CameraInfo: unreadable message ({exc})") from exc
    if k.size != 9 or not np.isfinite(k).all():
        raise DecodeError(f"CameraInfo {frame_id!r}: k must be 9 finite numbers")
    K = k.reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise DecodeError(f"CameraInfo {frame_id!r}: uncalibrated or invalid K {K.tolist()}")
    if width <= 0 or height <= 0:
        raise DecodeError(f"CameraInfo {frame_id!r}: image size {width}x{height} is not positive")
    return CameraCalib(K, width, height, frame_id, stamp)


def encode_extrinsics(cam_to_ego: np.ndarray, parent_frame: str, child_frame: str, stamp: float = 0.0,
                      types: Any = None) -> Any:
    """TransformStamped parent (ego) -> child (camera optical frame); its transform is T_parent<-child."""
    types = resolve_types(types)
    m = np.asarray(cam_to_ego, dtype=np.float64).reshape(4, 4)
    t, q = m[:3, 3], matrix_to_quat(m[:3, :3])
    transform = types.new(
        "geometry_msgs/msg/Transform",
        translation=types.new("geometry_msgs/msg/Vector3", x=float(t[0]), y=float(t[1]), z=float(t[2])),
        rotation=_quat(types, q))
    return types.new("geometry_msgs/msg/TransformStamped", header=make_header(types, stamp, parent_frame),
                     child_frame_id=str(child_frame), transform=transform)


def decode_extrinsics(msg: Any) -> Extrinsics:
    """Extrinsics (T_parent<-child) from a TransformStamped."""
    try:
        tr, rot = msg.transform.translation, msg.transform.rotation
        t, q = [tr.x, tr.y, tr.z], [rot.x, rot.y, rot.z, rot.w]
        parent, child = str(msg.header.frame_id), str(msg.child_frame_id)
        stamp = from_time(msg.header.stamp)
    except AttributeError as exc:
        raise DecodeError(f"TransformStamped: unreadable message ({exc})") from exc
    return Extrinsics(parent, child, pose_matrix(t, q, f"TransformStamped {parent!r}->{child!r}"), stamp)


def encode_odometry(stamp: float, world_from_ego: np.ndarray, frame_id: str, child_frame_id: str,
                    types: Any = None) -> Any:
    """Odometry with pose = T_world<-ego (twist and covariances left zero)."""
    types = resolve_types(types)
    m = np.asarray(world_from_ego, dtype=np.float64).reshape(4, 4)
    pose = types.new("geometry_msgs/msg/Pose", position=_point(types, m[:3, 3]),
                     orientation=_quat(types, matrix_to_quat(m[:3, :3])))
    return types.new("nav_msgs/msg/Odometry", header=make_header(types, stamp, frame_id),
                     child_frame_id=str(child_frame_id),
                     pose=types.new("geometry_msgs/msg/PoseWithCovariance", pose=pose))


def decode_odometry(msg: Any) -> EgoPose:
    """EgoPose (stamp, T_world<-ego) from an Odometry (a message, or its CDR bytes)."""
    if isinstance(msg, (bytes, bytearray, memoryview)):
        header, child, t, q = _odometry_from_cdr(msg)
        frame_id, stamp = header.frame_id, from_time(header.stamp)
    else:
        try:
            p, o = msg.pose.pose.position, msg.pose.pose.orientation
            t, q = [p.x, p.y, p.z], [o.x, o.y, o.z, o.w]
            frame_id, child = str(msg.header.frame_id), str(msg.child_frame_id)
            stamp = from_time(msg.header.stamp)
        except AttributeError as exc:
            raise DecodeError(f"Odometry: unreadable message ({exc})") from exc
    return EgoPose(stamp, pose_matrix(t, q, f"Odometry {frame_id!r}->{child!r}"), frame_id, child)


_ODOMETRY_REST = 8 * (36 + 6 + 36)      # bytes after the pose: its covariance, the twist and its covariance


def _odometry_from_cdr(data: Any) -> tuple[Header, str, tuple, tuple]:
    """Header, child frame, position and orientation (x, y, z, w) of an Odometry's CDR bytes."""
    r = Reader(data, "Odometry")
    header, child = r.header(), r.string()
    pose = r.unpack("7d", 8)
    r.need(_ODOMETRY_REST)
    return header, child, pose[:3], pose[3:]


def _point(types: Any, xyz: np.ndarray) -> Any:
    return types.new("geometry_msgs/msg/Point", x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _quat(types: Any, q: np.ndarray) -> Any:
    return types.new("geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]), z=float(q[2]),
                     w=float(q[3]))
