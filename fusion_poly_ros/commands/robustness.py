"""`fusion-poly robustness`: the same bags under sensor faults (no 2D, dead camera, wrong extrinsics)."""
from __future__ import annotations

import argparse

from ._types import add_dataset_arguments

NAME = "robustness"
HELP = ("replay bags under sensor faults (no 2D, one camera dead, extrinsics off by 1 deg / 3 deg / 0.1 rad) and "
        "write a markdown table of AMOTA per class with the loss against nominal")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_dataset_arguments(parser, "nuScenes root holding <version>/*.json (for the devkit)", "evaluation split")
    parser.add_argument("--bags", required=True, nargs="+", help="bags or directories of bags (from `convert`)")
    parser.add_argument("--out", required=True, help="output directory: robustness.md, robustness.json, one "
                                                     "directory per condition")
    parser.add_argument("--config", default=None, help="tracker YAML (default: config/nuscenes.yaml)")
    parser.add_argument("--dead-camera", default="CAM_FRONT", help="the camera of the dead-camera row")
    parser.add_argument("--only", default="", metavar="NAME,...",
                        help="run only these rows (nominal, no_2d, dead_camera, extrinsic_1deg, extrinsic_3deg, "
                             "extrinsic_0.1rad); the loss is against the first one")
    parser.add_argument("--seed", type=int, nargs="+", default=[0], metavar="SEED",
                        help="seed(s) of the extrinsic errors (per bag and camera); with several, each extrinsic "
                             "row is replayed once per seed and reported as their mean")
    parser.add_argument("--jobs", type=int, default=1, help="parallel processes for replays and evaluations")
    parser.add_argument("--compare", nargs=2, action="append", default=[], metavar=("LABEL", "JSON"),
                        help="another run's robustness.json to draw beside this one in robustness.png (repeatable; "
                             "the plot is also drawn with several --seed)")
    parser.add_argument("--label", default="this run", help="this run's label in robustness.png")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fusion_poly_ros.bags.replay import tracker_config
    from fusion_poly_ros.bags.robustness import conditions, markdown_table, plot_extrinsic_curves, run_robustness
    from fusion_poly_ros.core.types import CAMERAS
    from fusion_poly_ros.errors import UserError

    if args.dead_camera not in CAMERAS:
        raise UserError(f"--dead-camera: unknown camera {args.dead_camera} (known: {', '.join(CAMERAS)})")
    rows = conditions(args.dead_camera)
    if args.only:
        names = [n for n in args.only.split(",") if n]
        unknown = [n for n in names if n not in {c.name for c in rows}]
        if unknown:
            raise UserError(f"--only: unknown row {', '.join(unknown)}")
        rows = tuple(c for n in names for c in rows if c.name == n)
    table = run_robustness(args.dataroot, args.version, args.split, args.bags, args.out,
                           tracker_config(args.config), jobs=args.jobs, seeds=args.seed, rows=rows)
    print(markdown_table(table))
    print(f"robustness: wrote {Path(args.out) / 'robustness.md'}")
    if args.compare or any(len(r.seed_amota) > 1 for r in table):
        plot_extrinsic_curves([*map(tuple, args.compare), (args.label, Path(args.out) / "robustness.json")],
                              Path(args.out) / "robustness.png")
        print(f"robustness: wrote {Path(args.out) / 'robustness.png'}")
    return 0
