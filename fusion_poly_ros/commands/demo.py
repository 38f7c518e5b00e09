"""`fusion-poly demo`: synth -> convert -> replay -> eval on a small synthetic dataset; prints AMOTA."""
from __future__ import annotations

import argparse

from ._types import positive_int

NAME = "demo"
HELP = "end to end on a small synthetic dataset: synth, convert, replay, devkit eval, BEV plot"


def _synth_default_scenes() -> int:
    """The `synth` command's default scene count."""
    from fusion_poly_ros.commands import synth
    parser = argparse.ArgumentParser()
    synth.add_arguments(parser)
    return int(parser.get_default("scenes"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", help="output directory (default: out/demo); must be new, "
                                                          "empty or an earlier demo's")
    parser.add_argument("--force", action="store_true",
                        help="write into a non-empty directory the demo did not create (never over its files)")
    parser.add_argument("--scenes", type=int, default=None,
                        help="synthetic scenes (default: the synth command's default)")
    parser.add_argument("--seed", type=int, default=0, help="synthetic data seed (default: 0)")
    parser.add_argument("--config", default=None, help="tracker YAML (default: config/nuscenes.yaml)")
    parser.add_argument("--jobs", type=positive_int, default=2, help="processes for replay and evaluation (default: 2)")


def run(args: argparse.Namespace) -> int:
    import time

    from fusion_poly_ros.bags.demo import run_demo
    from fusion_poly_ros.bags.evaluate import format_table
    from fusion_poly_ros.bags.replay import format_summary, tracker_config
    t0 = time.perf_counter()
    scenes = args.scenes if args.scenes is not None else _synth_default_scenes()
    result = run_demo(args.out, tracker_config(args.config), scenes, seed=args.seed, jobs=args.jobs,
                      force=args.force)
    print(format_summary(result.replay, time.perf_counter() - t0))
    print(format_table(result.tracker))
    print(f"demo: {scenes} synthetic scenes in {result.out}; BEV plot {result.bev_png}")
    print(f"demo: AMOTA {result.tracker.overall['amota']:.4f} (every detection its own track: "
          f"{result.baseline.overall['amota']:.4f}); {time.perf_counter() - t0:.0f} s")
    return 0
