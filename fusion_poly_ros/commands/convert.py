"""`fusion-poly convert`: nuScenes tables + detection files -> one MCAP rosbag2 per scene."""
from __future__ import annotations

import argparse

from ._types import add_dataset_arguments

NAME = "convert"
HELP = "write one MCAP rosbag2 per nuScenes scene with the node's input topics (see docs/bags.md)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_dataset_arguments(parser, "nuScenes root holding <version>/*.json", "official split whose scenes are converted")
    parser.add_argument("--det3d", required=True, help="3D detections: a nuScenes detection submission JSON")
    parser.add_argument("--det2d", default=None,
                        help="2D detections: Fusion-Poly 4 Hz JSON, EagerMOT JSON or a directory of EagerMOT files")
    parser.add_argument("--out", required=True, help="output directory; bags are written as <out>/<scene name>/")
    parser.add_argument("--with-gt", action="store_true", help="also write the GT boxes on /nuscenes/gt")


def run(args: argparse.Namespace) -> int:
    from fusion_poly_ros.bags.convert import convert
    summary = convert(args.dataroot, args.version, args.split, args.det3d, args.det2d, args.out,
                      with_gt=args.with_gt, progress=True)
    c = summary.counts
    print(f"convert: {len(summary.bags)} bags in {args.out}, {sum(summary.messages.values())} messages; "
          f"{c['keyframes']} keyframes ({c['boxes_3d']} 3D boxes), "
          f"{c['frames_2d_key']} keyframe + {c['frames_2d_mid']} mid images ({c['boxes_2d']} 2D boxes)")
    skipped = {k: v for k, v in sorted(c.items()) if k.startswith(("keyframes_without", "frames_2d_unknown",
                                                                  "frames_2d_repeated", "frames_2d_dropped"))}
    if skipped:
        print("convert: skipped input: " + ", ".join(f"{k}={v}" for k, v in skipped.items()))
    return 0
