"""Custom-message-free wire formats: ROS messages <-> numpy/core containers, for rclpy or rosbags classes."""
from .backend import (MsgTypes, RclpyTypes, RosbagsTypes, from_time, get_msg_types, make_header,
                      resolve_types, to_time, type_name)
from .calib import (CameraCalib, EgoPose, Extrinsics, decode_camera_info, decode_extrinsics, decode_odometry,
                    encode_camera_info, encode_extrinsics, encode_odometry)
from .classes import ClassMap, get_class_map, set_class_names
from .detections import (CLASS_ID_DATATYPE, Decoded2D, Decoded3D, decode_detections2d, decode_detections3d,
                         encode_detections2d, encode_detections3d)
from .errors import DecodeError
from .markers import MarkerPublisherState
from .tracks import DecodedTracks, decode_tracks, encode_tracks, encode_tracks_cdr
from .vision import (decode_detection2d_array, decode_detection3d_array, encode_detection2d_array,
                     encode_detections3d_array, encode_tracks_detection3d_array, has_vision_msgs,
                     register_vision_msgs)

__all__ = [
    "MsgTypes", "RclpyTypes", "RosbagsTypes", "from_time", "get_msg_types", "make_header", "resolve_types",
    "to_time", "type_name",
    "CameraCalib", "EgoPose", "Extrinsics", "decode_camera_info", "decode_extrinsics", "decode_odometry",
    "encode_camera_info", "encode_extrinsics", "encode_odometry",
    "ClassMap", "get_class_map", "set_class_names",
    "CLASS_ID_DATATYPE", "Decoded2D", "Decoded3D", "decode_detections2d", "decode_detections3d",
    "encode_detections2d", "encode_detections3d",
    "DecodeError", "MarkerPublisherState", "DecodedTracks", "decode_tracks", "encode_tracks", "encode_tracks_cdr",
    "decode_detection2d_array", "decode_detection3d_array", "encode_detection2d_array",
    "encode_detections3d_array", "encode_tracks_detection3d_array", "has_vision_msgs", "register_vision_msgs",
]
