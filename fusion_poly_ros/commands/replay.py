"""`fusion-poly replay`: bags -> timestamp buffer -> tick builder -> core -> nuScenes tracking submission."""
from __future__ import annotations

import argparse

from ._types import positive_int

NAME = "replay"
HELP = "replay bags through the node's buffer and the core; write a nuScenes tracking submission"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bags", nargs="+", metavar="BAG_OR_DIR",
                        help="rosbag2 directories, .mcap files, or directories of them (one scene per bag)")
    parser.add_argument("--config", default=None, help="tracker YAML (default: config/nuscenes.yaml)")
    parser.add_argument("--out", required=True, help="output tracking submission JSON")
    parser.add_argument("--out-bag", default=None, help="also write ~/tracks and ~/markers of every tick to this MCAP")
    parser.add_argument("--jobs", type=positive_int, default=1,
                        help="scenes replayed in parallel (processes, or local Ray CPUs with --engine ray)")
    parser.add_argument("--engine", choices=("pool", "ray"), default="pool",
                        help="pool: a process pool of --jobs; ray: Ray tasks, locally or on --address (same output)")
    parser.add_argument("--address", default=None,
                        help="--engine ray: an existing Ray cluster (ray://HOST:PORT, or auto); default: local")


def run(args: argparse.Namespace) -> int:
    import time

    from fusion_poly_ros.bags.replay import format_summary, replay_bags, tracker_config
    from fusion_poly_ros.errors import UserError
    if args.address and args.engine != "ray":
        raise UserError("--address needs --engine ray")
    config = tracker_config(args.config)
    t0 = time.perf_counter()
    result = replay_bags(args.bags, config, out=args.out, out_bag=args.out_bag, jobs=args.jobs, progress=True,
                          engine=args.engine, address=args.address)
    print(format_summary(result, time.perf_counter() - t0))
    print(f"replay: wrote {args.out}" + (f" and {args.out_bag}" if args.out_bag else ""))
    return 0
