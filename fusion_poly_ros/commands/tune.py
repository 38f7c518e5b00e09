"""`fusion-poly tune`: a search over named config parameters on Ray Tune, each trial a replay + fast eval."""
from __future__ import annotations

import argparse

from ._types import add_dataset_arguments, positive_int

NAME = "tune"
HELP = "tune named config parameters (per class) on a split of bags with Ray Tune; objective AMOTA"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bags", nargs="+", required=True, help="the tuning split's bags (or directories of bags)")
    add_dataset_arguments(parser, "nuScenes root of the bags' scenes", "split the bags' scenes form")
    parser.add_argument("--config", default=None, help="base tracker YAML (default: config/nuscenes.yaml)")
    parser.add_argument("--param", action="append", required=True, metavar="NAME[=LOW:HIGH]",
                        help="a parameter to tune, repeatable: a per-class field (sf_thre_3d, theta_fm, alpha, "
                             "theta_del, ...) or SECTION.FIELD (fate.gamma); range default: the loader's, if "
                             "within [0, 2]")
    parser.add_argument("--classes", default=None,
                        help="comma-separated classes for per-class parameters (default: all seven)")
    parser.add_argument("--sampler", choices=("optuna", "coordinate"), default="optuna",
                        help="optuna: TPE over all dimensions; coordinate: one dimension at a time over a grid, "
                             "judged by its class's AMOTA (default: optuna)")
    parser.add_argument("--trials", type=positive_int, default=20, help="optuna: number of trials (default: 20)")
    parser.add_argument("--points", type=positive_int, default=5,
                        help="coordinate: grid points per dimension (default: 5)")
    parser.add_argument("--jobs", type=positive_int, default=1, help="trials at once (local Ray CPUs; default: 1)")
    parser.add_argument("--seed", type=int, default=0, help="sampler seed (default: 0)")
    parser.add_argument("--address", default=None,
                        help="an existing Ray cluster (ray://HOST:PORT, or auto); default: a local one")
    parser.add_argument("--out", required=True, help="output directory: best.yaml, trials.md/.csv, plot")


def run(args: argparse.Namespace) -> int:
    import sys

    from fusion_poly_ros.bags.replay import tracker_config
    from fusion_poly_ros.tuning.run import quoted_command, summary_lines, tune
    classes = [c.strip() for c in args.classes.split(",")] if args.classes else None
    outcome = tune(args.bags, args.dataroot, args.version, args.split, tracker_config(args.config), args.param,
                   classes, args.out, sampler=args.sampler, trials=args.trials, points=args.points, jobs=args.jobs,
                   seed=args.seed, address=args.address, command=quoted_command(sys.argv[1:]))
    print("\n".join(summary_lines(outcome)))
    return 0 if outcome.best is not None else 1
