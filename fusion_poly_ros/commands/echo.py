"""`fusion-poly echo TOPIC`: print a topic's messages (tables as rows)."""
from __future__ import annotations

import argparse

NAME = "echo"
HELP = "print a topic's messages as YAML like `ros2 topic echo`; detection/track tables as rows"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("topic", help="full topic name, e.g. /fusion_poly/tracks")
    parser.add_argument("--once", action="store_true", help="print one message and exit")
    parser.add_argument("--csv", action="store_true", help="CSV: one line per table row (or per message)")
    parser.add_argument("--timeout", type=float, default=None, metavar="S",
                        help="stop after S seconds; exit status 1 if nothing was received")
    parser.add_argument("--full-length", action="store_true", help="do not cut arrays after 128 items")
    parser.add_argument("--no-tables", action="store_true", help="print PointCloud2 as plain YAML")
    parser.add_argument("--max-rows", type=int, default=100, metavar="N", help="rows shown per table")
    parser.add_argument("--class-names", default=None, metavar="A,B,..",
                        help="wire class list used to name class_id (default: the core classes)")


def run(args: argparse.Namespace) -> int:
    from msg_adapters.classes import ClassMap
    from fusion_poly_ros.tools.echo import EchoOptions, echo
    classes = ClassMap(args.class_names.split(",")) if args.class_names else None
    options = EchoOptions(once=args.once, csv=args.csv, timeout=args.timeout, full_length=args.full_length,
                          tables=not args.no_tables, max_rows=args.max_rows, classes=classes)
    return echo(args.topic, options)
