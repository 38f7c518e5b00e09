"""`fusion-poly topics`: list the DDS topics and their types."""
from __future__ import annotations

import argparse

NAME = "topics"
HELP = "list topics with their types (like `ros2 topic list -t`)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--wait", type=float, default=1.0, metavar="S",
                        help="seconds of DDS discovery before listing (default 1.0)")
    parser.add_argument("--no-types", action="store_true", help="names only (like `ros2 topic list`)")


def run(args: argparse.Namespace) -> int:
    from fusion_poly_ros.tools.topics import list_topics
    for line in list_topics(args.wait, show_types=not args.no_types):
        print(line, flush=True)
    return 0
