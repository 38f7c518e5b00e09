"""`fusion-poly topics`: list the DDS topics and their types."""
from __future__ import annotations

import argparse

NAME = "topics"
HELP = "list topics with their types (like `ros2 topic list -t`)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--wait", type=float, default=5.0, metavar="S",
                        help="at most S seconds of DDS discovery (default 5)")
    parser.add_argument("--settle", type=float, default=1.0, metavar="S",
                        help="list as soon as the topics have not changed for S seconds (default 1; 0 = always "
                             "wait the full --wait)")
    parser.add_argument("--no-types", action="store_true", help="names only (like `ros2 topic list`)")


def run(args: argparse.Namespace) -> int:
    from fusion_poly_ros.tools.topics import list_topics
    from fusion_poly_ros.errors import UserError
    if args.wait < 0 or args.settle < 0:
        raise UserError("--wait and --settle must be >= 0")
    for line in list_topics(args.wait, args.settle, show_types=not args.no_types):
        print(line, flush=True)
    return 0
