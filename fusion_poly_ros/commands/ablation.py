"""`fusion-poly ablation`: the paper's Exp0..Exp7 on the same bags, as a markdown table."""
from __future__ import annotations

import argparse

from ._types import positive_int

NAME = "ablation"
HELP = "run the paper's ablation Exp0..Exp7 (async data, FACM, FATE, GAAM) on bags; write a markdown table"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataroot", required=True, help="nuScenes root holding <version>/*.json (for the devkit)")
    parser.add_argument("--version", default="v1.0-trainval", help="table version (default: v1.0-trainval)")
    parser.add_argument("--split", default="val", help="evaluation split (default: val)")
    parser.add_argument("--bags", required=True, nargs="+", help="bags or directories of bags (from `convert`)")
    parser.add_argument("--out", required=True, help="output directory: ablation.md, ablation.json, ExpN/")
    parser.add_argument("--config", default=None, help="tracker YAML whose switches are varied "
                                                       "(default: config/nuscenes.yaml)")
    parser.add_argument("--jobs", type=positive_int, default=1, help="parallel processes for replays and evaluations")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fusion_poly_ros.bags.ablation import run_ablation, markdown_table
    from fusion_poly_ros.bags.replay import tracker_config
    rows = run_ablation(args.dataroot, args.version, args.split, args.bags, args.out,
                        tracker_config(args.config), jobs=args.jobs)
    print(markdown_table(rows))
    print(f"ablation: wrote {Path(args.out) / 'ablation.md'}")
    return 0
