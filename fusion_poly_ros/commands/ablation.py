"""`fusion-poly ablation`: the paper's Exp0..Exp7 and the motion-update rows on the same bags, as a markdown table."""
from __future__ import annotations

import argparse

from ._types import add_dataset_arguments, positive_int

NAME = "ablation"
HELP = ("run the paper's ablation Exp0..Exp7 (async data, FACM, FATE, GAAM; 2D motion update off) and Exp8 (Exp7 "
        "with the 2D motion update) on bags, and Exp9/Exp10 (12 Hz camera stream without and with the update) with "
        "--bags-12hz; write a markdown table")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_dataset_arguments(parser, "nuScenes root holding <version>/*.json (for the evaluation)", "evaluation split")
    parser.add_argument("--bags", required=True, nargs="+", help="bags or directories of bags (from `convert`)")
    parser.add_argument("--bags-12hz", nargs="+", default=None,
                        help="12 Hz bags of the same scenes (from `synth --camera-rate 12`): adds Exp9 and Exp10")
    parser.add_argument("--out", required=True, help="output directory: ablation.md, ablation.json, ExpN/")
    parser.add_argument("--config", default=None, help="tracker YAML whose switches are varied "
                                                       "(default: config/nuscenes.yaml)")
    parser.add_argument("--jobs", type=positive_int, default=1, help="parallel processes for replays and evaluations")
    parser.add_argument("--engine", choices=("fast", "devkit"), default="fast",
                        help="evaluation engine (default: fast; devkit: the official TrackingEval)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fusion_poly_ros.bags.ablation import run_ablation, markdown_table
    from fusion_poly_ros.bags.replay import tracker_config
    rows = run_ablation(args.dataroot, args.version, args.split, args.bags, args.out,
                        tracker_config(args.config), jobs=args.jobs, bags_12hz=args.bags_12hz,
                        engine=args.engine)
    print(markdown_table(rows))
    print(f"ablation: wrote {Path(args.out) / 'ablation.md'}")
    return 0
