"""`fusion-poly bench`: latency, per-stage time and memory of the tracking core on synthetic streams
(fusion_poly_ros/bench/core.py), or with --node of the running node over DDS (fusion_poly_ros/bench/node.py).

This parser is built for every `fusion-poly` invocation, and numpy must load only after `bench.env.prepare()`
has pinned the process and set BLAS single-threaded (its report is in `args.environment`), so the benchmark
modules are imported in `run` only.
"""
from __future__ import annotations

import argparse
import sys

from fusion_poly_ros.bench import env as bench_env
from fusion_poly_ros.errors import UserError

NAME = "bench"
HELP = "Benchmark the tracking core on deterministic synthetic scenarios (one core, single-threaded BLAS)."
SCENARIO_NAMES = ("nuscenes", "dense", "sparse")
DEFAULT_RATES = "0.25,0.5,1,1.5,2,3"


def _count(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a count >= 0, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Core benchmark options, then `--node` and the `--node-*` options (which share --scenario, --seed,
    --config and --json)."""
    parser.add_argument("--scenario", choices=SCENARIO_NAMES, default="nuscenes",
                        help="nuscenes: ~300 3D dets/sync, ~60 mixed, 6 x ~40 2D boxes; dense: 3x that; "
                             "sparse: highway, few fast objects (default: %(default)s)")
    parser.add_argument("--ticks", type=_count, default=400, help="timed ticks, sync and async alternating "
                                                                   "(default: %(default)s)")
    parser.add_argument("--warmup", type=_count, default=200, help="untimed ticks first (default: %(default)s)")
    parser.add_argument("--long", type=_count, default=0, metavar="N",
                        help="then N more ticks sampling RSS every 500 to measure memory growth (e.g. 10000)")
    parser.add_argument("--seed", type=int, default=0, help="scenario seed (default: %(default)s)")
    parser.add_argument("--config", default=None, help="tracker YAML (default: config/nuscenes.yaml)")
    parser.add_argument("--json", action="store_true", help="print one JSON line instead of the table")
    parser.add_argument("--profile", default=None, metavar="PATH",
                        help="cProfile the timed ticks into PATH (pstats) and list the top functions; the "
                             "timings then include the profiler's overhead")
    parser.add_argument("--no-pin", action="store_true", help="do not pin the process to one CPU core")
    parser.add_argument("--cpu", type=_count, default=0, help="the core to pin to (default: %(default)s; "
                                                              "pick an idle one on a shared machine)")
    group = parser.add_argument_group("node benchmark")
    group.add_argument("--node", action="store_true",
                       help="benchmark the fusion_poly node over DDS (a subprocess fed at 20 Hz LiDAR + 12 Hz "
                            "cameras times each rate factor) instead of the core")
    group.add_argument("--node-rates", default=DEFAULT_RATES, metavar="F,F,..",
                       help="rate factors to try in order; stops after the first not sustained "
                            "(default: %(default)s)")
    group.add_argument("--node-seconds", type=float, default=6.0, metavar="S",
                       help="wall seconds per rate factor (default: %(default)s)")
    group.add_argument("--node-no-gaam", action="store_true", help="run the node with GAAM switched off")
    group.add_argument("--node-markers", action="store_true", help="also subscribe to ~/markers, as RViz would")


def run(args: argparse.Namespace) -> int:
    args.environment = bench_env.prepare(pin=not args.no_pin, cpu=args.cpu)     # before numpy is imported
    if args.node:
        try:
            from fusion_poly_ros.bench import node
        except ImportError as exc:
            raise UserError(f"bench --node needs rclpy and the ROS message packages: {exc}") from exc
        return int(node.run(args) or 0)
    from fusion_poly_ros.bench.core import BenchOptions, format_report, run_benchmark, to_json
    from fusion_poly_ros.core.config import ConfigError

    if args.ticks < 2:
        raise UserError(f"--ticks must be at least 2, got {args.ticks}")
    opts = BenchOptions(scenario=args.scenario, ticks=args.ticks, warmup=args.warmup, long_ticks=args.long,
                        seed=args.seed, config=args.config, profile=args.profile)
    try:
        result = run_benchmark(opts, args.environment)
    except ConfigError as exc:
        raise UserError(str(exc)) from exc
    print(to_json(result) if args.json else format_report(result), file=sys.stdout)
    return 0
