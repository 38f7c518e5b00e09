"""`fusion-poly bench --node`: latency and sustainable input rate of the running node over real DDS.

commands/bench.py calls `add_arguments` for every `fusion-poly` invocation and `run` when --node is given (after
pinning this process to one core and making BLAS single-threaded), so this module imports nothing heavy; the
work is in fusion_poly_ros/node_bench.py. --scenario, --seed, --config and --json are shared with the core
benchmark; the options below are the node's own.
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

DEFAULT_RATES = "0.25,0.5,1,1.5,2,3"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """`--node` and the `--node-*` options."""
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
    """Benchmark the node at each rate factor (see node_bench)."""
    from fusion_poly_ros.errors import UserError
    try:
        factors = [float(f) for f in args.node_rates.split(",")]
    except ValueError as exc:
        raise UserError(f"--node-rates: expected comma-separated numbers, got {args.node_rates!r}") from exc
    if not factors or min(factors) <= 0 or args.node_seconds <= 0:
        raise UserError("--node-rates and --node-seconds must be positive")
    from fusion_poly_ros import node_bench
    with tempfile.TemporaryDirectory(prefix="fusion_poly_bench_") as tmp:
        config = node_bench.node_config(args.config or "", args.node_no_gaam, Path(tmp))
        return node_bench.run_levels(args, factors, config)
