"""argparse value types and argument sets shared by the commands."""
from __future__ import annotations

import argparse

from fusion_poly_ros.nuscenes.splits import SPLIT_VERSION


def positive_int(text: str) -> int:
    """An integer >= 1 (e.g. --jobs), else an argparse error naming the value."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def add_dataset_arguments(parser: argparse.ArgumentParser, dataroot_help: str, split_help: str) -> None:
    """--dataroot (required), --version and --split, the nuScenes tables a command reads."""
    parser.add_argument("--dataroot", required=True, help=dataroot_help)
    parser.add_argument("--version", default="v1.0-trainval", help="table version (default: v1.0-trainval)")
    parser.add_argument("--split", default="val", choices=tuple(SPLIT_VERSION), help=f"{split_help} (default: val)")
