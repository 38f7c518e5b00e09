"""The node's compute budget without DDS: the stream of `fusion-poly bench --node` (20 Hz LiDAR, 6 cameras at
12 Hz, 100 Hz odometry, nuScenes density) decoded from its CDR bytes (as the node does) and fed to the node's
Pipeline in send order, on one pinned core. Prints the CPU the node would need per second of input (decoding and the pipeline), the
ticks by kind, the pipeline's CPU per tick until its tracks are out (then, as the node, the settle of camera
health's observation) and the tracker's stages as CPU ms per tick. A rate factor f is sustainable
only if f times the CPU per second of input stays well below 1 s.

usage: python tools/node_budget.py [--config C] [--seconds S] [--cpu N] [--warmup TICKS] [--pose-history S]
"""
import argparse
import time
from collections import Counter

from fusion_poly_ros.bench import env

ROS_TYPES = {"odometry": "nav_msgs/msg/Odometry", "lidar": "sensor_msgs/msg/PointCloud2",
             "camera": "sensor_msgs/msg/PointCloud2"}


def _options() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default=None, help="tracker YAML (default: config/nuscenes.yaml)")
    parser.add_argument("--seconds", type=float, default=6.0, help="seconds of stream (default: %(default)s)")
    parser.add_argument("--cpu", type=int, default=1, help="core to pin to (default: %(default)s)")
    parser.add_argument("--warmup", type=int, default=20, help="ticks left out of the figures (default: %(default)s)")
    parser.add_argument("--pose-history", type=float, default=0.0,
                        help="seconds of 100 Hz ego poses buffered before the stream, as in a node that has run "
                             "that long (the pose buffer keeps 60 s; default: %(default)s)")
    return parser.parse_args()


def main() -> None:
    opts = _options()
    env.prepare(cpu=opts.cpu)                          # before numpy loads
    import numpy as np
    from msg_adapters import get_msg_types
    from msg_adapters import topics
    from msg_adapters.calib import decode_camera_info, decode_extrinsics, decode_odometry
    from msg_adapters.detections import decode_detections2d, decode_detections3d
    from fusion_poly_ros.bench.node import build_stream
    from fusion_poly_ros.core import tracker as core_tracker
    from fusion_poly_ros.pipeline import Pipeline, load_tracker_config
    from fusion_poly_ros.sync import LIDAR

    def timed_cpu(self, name, fn, *args):           # the tracker's stage timer, in CPU time
        t0 = time.process_time()
        out = fn(*args)
        self.timings[name] += (time.process_time() - t0) * 1e3
        return out
    core_tracker.FusionPolyTracker._timed = timed_cpu

    stream, types = build_stream(opts.seconds), get_msg_types("rclpy")
    pipeline = Pipeline(load_tracker_config(opts.config))
    for m in stream.calibration:
        cam = m.topic.split("/")[-2]
        if m.topic.endswith("extrinsics"):
            pipeline.extrinsics(cam, decode_extrinsics(types.deserialize(m.data, "geometry_msgs/msg/TransformStamped")))
        else:
            pipeline.camera_info(cam, decode_camera_info(types.deserialize(m.data, "sensor_msgs/msg/CameraInfo")))
    first_pose = next(m for m in stream.messages if m.topic == topics.EGO_POSE)
    first = decode_odometry(types.deserialize(first_pose.data, ROS_TYPES["odometry"]))
    for k in range(int(round(opts.pose_history * 100)), 0, -1):
        pipeline.poses.add(first.stamp - 0.01 * k, first.matrix)
    decode = {"odometry": decode_odometry, "lidar": decode_detections3d, "camera": decode_detections2d}
    raw = _decodes_bytes(decode_odometry, first_pose.data)     # as the node of the checkout: raw takes, or not
    feed = {"odometry": lambda d, m: pipeline.odometry(d, m.at), "lidar": lambda d, m: pipeline.lidar(d, m.at),
            "camera": lambda d, m: pipeline.camera(m.source, d, m.at)}
    cpu, kinds, per_tick, per_settle, stages0 = Counter(), Counter(), [], [], None
    settle = getattr(pipeline, "settle", None)          # None: a pipeline that observes camera health in its step
    for m in stream.messages:
        kind = "odometry" if m.topic == topics.EGO_POSE else "lidar" if m.source == LIDAR else "camera"
        t0 = time.process_time()
        decoded = decode[kind](m.data if raw else types.deserialize(m.data, ROS_TYPES[kind]))
        t1 = time.process_time()
        done = feed[kind](decoded, m)
        t2 = time.process_time()
        if done and settle is not None:         # as the node: after the tick's tracks are published
            settle()
        spent, settled = t2 - t1, time.process_time() - t2
        if sum(kinds.values()) < opts.warmup:
            kinds.update("sync" if t.tick.sync else "async" for t in done)
            stages0 = dict(pipeline.tracker_timings()) if done else stages0
            continue
        cpu[f"decode {kind}"] += t1 - t0
        cpu["pipeline"] += spent + settled
        kinds.update("sync" if t.tick.sync else "async" for t in done)
        if done:
            per_tick.append(1e3 * spent / len(done))
            per_settle.append(1e3 * settled)
    ticks = sum(kinds.values()) - opts.warmup
    span = opts.seconds * ticks / max(sum(kinds.values()), 1)           # stream seconds after the warm-up
    a = np.array(per_tick)
    print(f"node budget: {opts.seconds:g} s of the bench --node stream ({stream.dets_3d:.0f} 3D detections per "
          f"LiDAR message, {stream.dets_2d:.1f} 2D boxes per image), {ticks} ticks after {opts.warmup} warm-up "
          f"(kinds over the whole stream: {dict(kinds)})")
    print(f"  CPU per second of input: {sum(cpu.values()) / span:.2f} s ("
          + ", ".join(f"{k} {v / span:.3f}" for k, v in sorted(cpu.items())) + ")")
    print(f"  pipeline CPU per tick until its tracks are out (ms): median {np.median(a):.1f}, p90 "
          f"{np.percentile(a, 90):.1f}, p99 {np.percentile(a, 99):.1f}, max {a.max():.1f}; then settle (camera "
          f"health's observation) mean {np.mean(per_settle):.2f}, p99 {np.percentile(per_settle, 99):.2f}")
    stages = {k: (v - (stages0 or {}).get(k, 0.0)) / ticks for k, v in pipeline.tracker_timings().items()}
    print("  stages (CPU ms per tick): " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))


def _decodes_bytes(decode, data: bytes) -> bool:
    """Whether this checkout's decoders take CDR bytes (the node's raw takes) rather than messages only."""
    from msg_adapters.errors import DecodeError
    try:
        decode(data)
    except DecodeError:
        return False
    return True


if __name__ == "__main__":
    main()
