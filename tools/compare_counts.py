"""Per-keyframe track counts of two nuScenes tracking submissions (e.g. the official code and ours).

usage: compare_counts.py A.json B.json [--min-score S] [--json OUT]
Prints how many keyframes have the same number of reported tracks, how many differ by at most one, the mean
absolute difference and the totals. Only sample tokens present in both files are compared.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def counts(path: str, min_score: float) -> dict[str, int]:
    """Number of boxes with tracking_score >= min_score per sample token."""
    results = json.load(open(path))["results"]
    return {tok: sum(1 for b in boxes if b["tracking_score"] >= min_score) for tok, boxes in results.items()}


def compare(a: dict[str, int], b: dict[str, int]) -> dict:
    """Agreement figures of two per-token count tables over their common tokens."""
    tokens = sorted(set(a) & set(b))
    na, nb = np.array([a[t] for t in tokens]), np.array([b[t] for t in tokens])
    diff = nb - na
    n = max(len(tokens), 1)
    return {"frames": len(tokens), "only_a": len(set(a) - set(b)), "only_b": len(set(b) - set(a)),
            "equal": int((diff == 0).sum()), "equal_share": float((diff == 0).sum() / n),
            "within_1_share": float((np.abs(diff) <= 1).sum() / n), "mean_abs_diff": float(np.abs(diff).mean())
            if len(tokens) else 0.0, "total_a": int(na.sum()), "total_b": int(nb.sum())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--min-score", type=float, default=0.0, help="count only boxes with at least this score")
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args(argv)
    out = compare(counts(args.a, args.min_score), counts(args.b, args.min_score))
    print(f"per-frame track counts over {out['frames']} keyframes: equal in {out['equal']} "
          f"({100 * out['equal_share']:.1f} %), within 1 in {100 * out['within_1_share']:.1f} %, "
          f"mean |diff| {out['mean_abs_diff']:.2f}; totals {out['total_a']} vs {out['total_b']}")
    if args.json:
        json.dump(out, open(args.json, "w"), indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
