"""`fusion-poly reliability`: the node under malformed, oversized and storming input, a stopped camera, 3x load
and a killed player; reports cases, drops, accounting, memory, /diagnostics and shutdown."""
from __future__ import annotations

import argparse

NAME = "reliability"
HELP = "run the reliability suite against a node subprocess (see fusion_poly_ros/reliability.py)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--load-seconds", type=float, default=60.0, metavar="S",
                        help="seconds of 3x nuScenes density (default: %(default)s)")
    parser.add_argument("--bounded-work", type=int, default=0, metavar="ROWS",
                        help="instead: seconds per tick of the tick builder + tracker on 3D tables of ROWS scattered "
                             "boxes, with the caps and without (as before them), in this process")


def run(args: argparse.Namespace) -> int:
    import sys

    from fusion_poly_ros.errors import UserError
    if args.bounded_work:
        return _bounded_work(args.bounded_work)
    if args.load_seconds <= 0:
        raise UserError(f"--load-seconds must be > 0, got {args.load_seconds}")
    from fusion_poly_ros.reliability import format_report, run_suite
    report = run_suite(args.load_seconds, progress=lambda name: print(f"reliability: {name} ...", file=sys.stderr,
                                                                        flush=True))
    print(format_report(report))
    ok = not report.crashed and report.uncounted == 0 and report.exit_code == 0
    if not ok:
        print(report.stderr_tail, file=sys.stderr)
    return 0 if ok else 1


def _bounded_work(rows: int) -> int:
    from fusion_poly_ros.bench import env as bench_env
    bench_env.prepare()
    from fusion_poly_ros.reliability import bounded_work
    for label, unbounded in (("with the caps", False), ("without (before)", True)):
        seconds = bounded_work(rows, unbounded=unbounded)
        print(f"reliability: {rows}-row 3D tables {label}: " + ", ".join(f"{s:.2f}" for s in seconds) +
              " CPU s per tick", flush=True)
    return 0
