"""The node's work outside the tracker on the sync ticks of `fusion-poly bench --node`'s stream, as the node of this
checkout does it (run it against an older commit with PYTHONPATH set to that commit's export, as
tools/speed_ab.sh does): per tick with N cameras, the CPU median (ms) of decoding the detection messages and the
odometry since the previous tick, of building the tick (TickBuilder.build) and of writing ~/tracks for publishing
(CDR bytes, or the message and rclpy's serialisation for a checkout without encode_tracks_cdr); then the
tracker's step for scale. On one pinned core, no DDS.

usage: python tools/node_io.py [--seconds S] [--cpu N] [--cameras N]
"""
import argparse
import time

from fusion_poly_ros.bench import env

ROS_TYPES = {"odometry": "nav_msgs/msg/Odometry", "lidar": "sensor_msgs/msg/PointCloud2",
             "camera": "sensor_msgs/msg/PointCloud2"}


def _options() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="seconds of stream (default: %(default)s)")
    parser.add_argument("--cpu", type=int, default=1, help="core to pin to (default: %(default)s)")
    parser.add_argument("--cameras", type=int, default=6, help="ticks with this many cameras (default: %(default)s)")
    return parser.parse_args()


def main() -> None:
    opts = _options()
    env.prepare(cpu=opts.cpu)                          # before numpy loads
    import numpy as np
    import msg_adapters.tracks as tracks_io
    from msg_adapters import get_msg_types, topics
    from msg_adapters.calib import decode_camera_info, decode_extrinsics, decode_odometry
    from msg_adapters.detections import decode_detections2d, decode_detections3d
    from msg_adapters.errors import DecodeError
    from fusion_poly_ros.bench.node import build_stream
    from fusion_poly_ros.pipeline import Pipeline, load_tracker_config
    from fusion_poly_ros.sync import LIDAR

    clock = time.process_time
    stream, types = build_stream(opts.seconds), get_msg_types("rclpy")
    pipeline = Pipeline(load_tracker_config(None))
    for m in stream.calibration:
        cam = m.topic.split("/")[-2]
        name = "geometry_msgs/msg/TransformStamped" if m.topic.endswith("extrinsics") else "sensor_msgs/msg/CameraInfo"
        msg = types.deserialize(m.data, name)
        if m.topic.endswith("extrinsics"):
            pipeline.extrinsics(cam, decode_extrinsics(msg))
        else:
            pipeline.camera_info(cam, decode_camera_info(msg))
    decoders = {"odometry": decode_odometry, "lidar": decode_detections3d, "camera": decode_detections2d}
    try:                                            # does this checkout decode CDR bytes (the node's raw takes)?
        decode_odometry(next(m for m in stream.messages if m.topic == topics.EGO_POSE).data)
        raw = True
    except DecodeError:
        raw = False

    def decode(kind: str, data: bytes):
        return decoders[kind](data if raw else types.deserialize(data, ROS_TYPES[kind]))

    def tracks_out(t) -> bytes:
        if hasattr(tracks_io, "encode_tracks_cdr"):
            return tracks_io.encode_tracks_cdr(t.tracks, t.tick.stamp, "map")
        return types.serialize(tracks_io.encode_tracks(t.tracks, t.tick.stamp, "map", types))

    timed: dict[str, float] = {}
    for obj, attr, key in ((pipeline.builder, "build", "build"), (pipeline.tracker, "step", "step")):
        def wrapper(*args, _fn=getattr(obj, attr), _key=key, **kwargs):
            t0 = clock()
            out = _fn(*args, **kwargs)
            timed[_key] = clock() - t0
            return out
        setattr(obj, attr, wrapper)
    rows, spent = [], {"detections": 0.0, "odometry": 0.0}
    for m in stream.messages:
        kind = "odometry" if m.topic == topics.EGO_POSE else "lidar" if m.source == LIDAR else "camera"
        t0 = clock()
        decoded = decode(kind, m.data)
        spent["odometry" if kind == "odometry" else "detections"] += clock() - t0
        done = (pipeline.odometry(decoded, m.at) if kind == "odometry" else pipeline.lidar(decoded, m.at)
                if kind == "lidar" else pipeline.camera(m.source, decoded, m.at))
        for t in done:
            t0 = clock()
            tracks_out(t)
            rows.append((len(t.tick.cameras), spent["detections"], spent["odometry"], timed["build"], clock() - t0,
                         timed["step"]))
            spent = {"detections": 0.0, "odometry": 0.0}
        if done:
            pipeline.settle()
    a = np.array([r[1:] for r in rows[20:] if r[0] == opts.cameras]) * 1e3
    if not len(a):
        raise SystemExit(f"no tick with {opts.cameras} cameras after the warm-up")
    med = np.median(a, axis=0)
    print(f"node io ({'CDR bytes' if raw else 'messages'}): {len(a)} ticks with {opts.cameras} cameras, CPU median "
          f"(ms): decode detections {med[0]:.3f}, decode odometry {med[1]:.3f}, build {med[2]:.3f}, tracks out "
          f"{med[3]:.3f}; all four {np.median(a[:, :4].sum(1)):.3f} | tracker step {med[4]:.2f}")


if __name__ == "__main__":
    main()
