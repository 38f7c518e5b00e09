"""`fusion-poly eval`: the nuScenes devkit's tracking evaluation of a submission."""
from __future__ import annotations

import argparse

from ._types import add_dataset_arguments, positive_int

NAME = "eval"
HELP = "evaluate a tracking submission: the devkit's metrics (AMOTA, AMOTP, MOTA, IDS, FP, FN) by a fast engine"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", help="nuScenes tracking submission JSON")
    add_dataset_arguments(parser, "nuScenes root holding <version>/*.json", "evaluation split")
    parser.add_argument("--out", default=None, help="output directory (default: <results stem>_eval next to it)")
    parser.add_argument("--engine", choices=("fast", "devkit"), default="fast",
                        help="fast: our vectorised implementation of the devkit's evaluation (same numbers); "
                             "devkit: the official TrackingEval (default: fast)")
    parser.add_argument("--jobs", type=positive_int, default=1,
                        help="devkit engine: classes accumulated in parallel (processes)")
    parser.add_argument("--verbose", action="store_true", help="show the devkit's own output")


def run(args: argparse.Namespace) -> int:
    from fusion_poly_ros.bags.evaluate import CHART_PNG, SUMMARY_JSON, evaluate, format_table
    from fusion_poly_ros.tracking_eval.submission import load_checked
    load_checked(args.results)      # before the tables are read: the error is about the file
    result = evaluate(args.results, args.dataroot, args.version, args.split, args.out, verbose=args.verbose,
                      jobs=args.jobs, engine=args.engine)
    print(format_table(result))
    print(f"eval ({args.engine}): AMOTA {result.overall['amota']:.4f}; wrote {result.out_dir / SUMMARY_JSON} and "
          f"{result.out_dir / CHART_PNG}")
    return 0
