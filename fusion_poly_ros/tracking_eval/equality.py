"""Both engines on every submission under a directory (e.g. every ablation row): are all metrics equal?

    python -m fusion_poly_ros.tracking_eval.equality ABLATION_DIR --dataroot D [--version V] [--split S]
                                                     [--devkit-jobs J]

Finds every `results.json` below ABLATION_DIR, evaluates it with the fast engine and with the devkit's
TrackingEval (into a temporary directory), and prints per file the number of metrics of metrics_summary.json
and of arrays of metrics_details.json that differ by more than 1e-6 relative, with AMOTA and both engines'
times. Exit status 1 if any file differs.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path


def compare_one(results: Path, dataroot: str, version: str, split: str, out: Path, jobs: int) -> dict:
    """Evaluate `results` with both engines; the differences and timings."""
    from fusion_poly_ros.bags.evaluate import _evaluate_devkit
    from fusion_poly_ros.tracking_eval.compare import details_differences, summary_differences
    from fusion_poly_ros.tracking_eval.engine import evaluate_fast
    t0 = time.perf_counter()
    fast = evaluate_fast(results, dataroot, version, split)
    t1 = time.perf_counter()
    summary, details = _evaluate_devkit(results, dataroot, version, split, out, False, jobs)
    t2 = time.perf_counter()
    return {"summary": summary_differences(summary, fast.summary), "details": details_differences(details, fast.details),
            "amota": (summary["amota"], fast.summary["amota"]), "seconds": (t1 - t0, t2 - t1)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", help="directory searched for results.json files")
    parser.add_argument("--dataroot", required=True)
    parser.add_argument("--version", default="v1.0-trainval")
    parser.add_argument("--split", default="val")
    parser.add_argument("--devkit-jobs", type=int, default=1, help="devkit: classes in parallel (default: 1)")
    args = parser.parse_args(argv)
    files = sorted(Path(args.root).rglob("results.json"))
    if not files:
        print(f"no results.json under {args.root}", file=sys.stderr)
        return 2
    print("| submission | AMOTA devkit | AMOTA fast | summary metrics differing | details arrays differing "
          "| fast s | devkit s |\n|---|---|---|---|---|---|---|", flush=True)
    failed = 0
    with tempfile.TemporaryDirectory() as tmp:
        for i, f in enumerate(files):
            r = compare_one(f, args.dataroot, args.version, args.split, Path(tmp) / str(i), args.devkit_jobs)
            failed += bool(r["summary"] or r["details"])
            print(f"| {f.relative_to(args.root)} | {r['amota'][0]:.6f} | {r['amota'][1]:.6f} | {len(r['summary'])} "
                  f"| {len(r['details'])} | {r['seconds'][0]:.1f} | {r['seconds'][1]:.1f} |", flush=True)
            for line in (r["summary"] + r["details"])[:10]:
                print(f"    {line}", flush=True)
    print(f"{len(files) - failed} of {len(files)} submissions: every metric equal within 1e-6 relative")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
