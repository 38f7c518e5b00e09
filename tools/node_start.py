"""Node start-up cost: wall and CPU seconds from interpreter start to a constructed FusionPolyNode (imports,
rclpy, config, the pipeline with its tracker, which loads the numba kernels), then one nuScenes-density sync
tick through that tracker. Prints one line; run it with PYTHONPATH set to the code tree to measure.

usage: python tools/node_start.py          (ROS_DOMAIN_ID and localhost-only discovery from the environment)
"""
import os
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
WALL0, CPU0 = time.perf_counter(), time.process_time()

import itertools  # noqa: E402

import rclpy  # noqa: E402

from fusion_poly_ros.node import FusionPolyNode  # noqa: E402


def main() -> None:
    rclpy.init()
    node = FusionPolyNode()
    wall, cpu = time.perf_counter() - WALL0, time.process_time() - CPU0
    from fusion_poly_ros.bench.scenes import SCENARIOS, Scene
    tick = next(t for t in itertools.islice(Scene(SCENARIOS["nuscenes"], seed=0).ticks(), 50) if t.sync)
    t0, k0 = time.perf_counter(), time.thread_time()
    node.pipeline.tracker.step(tick)
    t1, k1 = time.perf_counter(), time.thread_time()
    print(f"node ready: wall {wall:.2f} s, cpu {cpu:.2f} s; first sync tick ({len(tick.dets3d)} 3D dets): "
          f"wall {1e3 * (t1 - t0):.1f} ms, cpu {1e3 * (k1 - k0):.1f} ms")
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
