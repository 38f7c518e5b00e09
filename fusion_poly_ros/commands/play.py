"""`fusion-poly play BAG`: publish a bag over DDS with its original timing."""
from __future__ import annotations

import argparse

NAME = "play"
HELP = "publish a bag's topics over DDS with original timing (like `ros2 bag play`)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", nargs="+", help="rosbag2 directory (MCAP or SQLite3)")
    parser.add_argument("--rate", type=float, default=1.0, metavar="R", help="playback speed factor (default 1)")
    parser.add_argument("--clock", type=float, nargs="?", const=40.0, default=0.0, metavar="HZ",
                        help="publish /clock (default 40 Hz, and before every message) for use_sim_time")
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument("--topics", nargs="+", default=None, metavar="T", help="play only these topics")
    parser.add_argument("--delay", type=float, default=0.0, metavar="S", help="sleep S seconds before playing")
    parser.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                        help="first wait up to S seconds until every topic has a subscriber")


def run(args: argparse.Namespace) -> int:
    from fusion_poly_ros.tools.play import PlayOptions, play
    options = PlayOptions(rate=args.rate, clock_hz=args.clock, loop=args.loop, delay=args.delay,
                          wait_for_subscribers=args.wait_for_subscribers, topics=args.topics)
    play(args.bag, options)
    return 0
