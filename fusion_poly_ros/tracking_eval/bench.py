"""Side-by-side timing of `fusion-poly eval --engine fast` and `--engine devkit` on one pinned core.

    python -m fusion_poly_ros.tracking_eval.bench RESULTS --dataroot D [--cpu 0] [--rounds 1] [--no-devkit]
                                                  [--devkit-jobs 1] [--write-noisy-gt]

Each round runs the fast engine, then the devkit (one process unless --devkit-jobs), then the fast engine again,
each as a fresh `fusion-poly eval` process pinned to the same core (--cpu -1: not pinned), so both see the same
machine load. Prints wall and CPU time per run, the ratio, and whether every metric of the two
metrics_summary.json files agrees within 1e-6 relative.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _run(engine: str, args: argparse.Namespace, out: Path) -> tuple[float, float]:
    """(wall s, CPU s) of one `fusion-poly eval` process."""
    cmd = [sys.executable, "-m", "fusion_poly_ros.cli", "eval", str(args.results), "--dataroot", args.dataroot,
           "--version", args.version, "--split", args.split, "--out", str(out), "--engine", engine]
    if engine == "devkit":
        cmd += ["--jobs", str(args.devkit_jobs)]
    pin = None if args.cpu < 0 else (lambda: os.sched_setaffinity(0, {args.cpu}))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, preexec_fn=pin)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def noisy_gt_submission(dataroot: str, version: str, split: str, out: Path, seed: int = 0) -> int:
    """A submission of the split's GT boxes, 10 % dropped, jittered by 0.3 m, one random score per track."""
    import numpy as np

    from fusion_poly_ros.core.types import CLASSES
    from fusion_poly_ros.tracking_eval.data import load_tables
    tables = load_tables(dataroot, version, split)
    rng = np.random.default_rng(seed)
    gt = tables.gt
    keep = rng.random(len(gt.sample)) >= 0.1
    xyz = gt.xyz + np.c_[rng.normal(0, 0.3, (len(gt.sample), 2)), np.zeros(len(gt.sample))]
    score = {k: float(rng.uniform(0.05, 1.0)) for k in dict.fromkeys(gt.track_key)}
    results: dict[str, list] = {t: [] for t in tables.frames.sample_tokens}
    for i in np.flatnonzero(keep):
        results[gt.sample[i]].append({
            "sample_token": gt.sample[i], "translation": xyz[i].tolist(), "size": [2.0, 4.0, 1.5],
            "rotation": [1.0, 0.0, 0.0, 0.0], "velocity": [0.0, 0.0], "tracking_id": gt.track_key[i],
            "tracking_name": CLASSES[gt.label[i]], "tracking_score": score[gt.track_key[i]]})
    meta = {"use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False}
    out.write_text(json.dumps({"meta": meta, "results": results}))
    return int(keep.sum())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results")
    parser.add_argument("--dataroot", required=True)
    parser.add_argument("--version", default="v1.0-trainval")
    parser.add_argument("--split", default="val")
    parser.add_argument("--cpu", type=int, default=0, help="core both engines are pinned to (default: 0; -1: none)")
    parser.add_argument("--rounds", type=int, default=1, help="fast, devkit, fast rounds (default: 1)")
    parser.add_argument("--no-devkit", action="store_true", help="time the fast engine only")
    parser.add_argument("--devkit-jobs", type=int, default=1, help="devkit processes (default: 1)")
    parser.add_argument("--write-noisy-gt", action="store_true",
                        help="first write RESULTS: the GT, 10%% dropped, jittered 0.3 m, a random score per track")
    args = parser.parse_args(argv)
    if args.write_noisy_gt:
        n = noisy_gt_submission(args.dataroot, args.version, args.split, Path(args.results))
        print(f"wrote {args.results}: {n} boxes")
    from fusion_poly_ros.tracking_eval.compare import summary_differences
    with tempfile.TemporaryDirectory() as tmp:
        times: dict[str, list[tuple[float, float]]] = {"fast": [], "devkit": []}
        for _ in range(args.rounds):
            times["fast"].append(_run("fast", args, Path(tmp) / "fast"))
            if not args.no_devkit:
                times["devkit"].append(_run("devkit", args, Path(tmp) / "devkit"))
                times["fast"].append(_run("fast", args, Path(tmp) / "fast"))
        for engine, runs in times.items():
            for wall, cpu in runs:
                print(f"{engine:<7} wall {wall:8.2f} s   cpu {cpu:8.2f} s")
        if times["devkit"]:
            mean = {e: [sum(x) / len(x) for x in zip(*r)] for e, r in times.items()}
            print(f"devkit / fast: wall {mean['devkit'][0] / mean['fast'][0]:.1f}x, "
                  f"cpu {mean['devkit'][1] / mean['fast'][1]:.1f}x")
            fast, devkit = (json.loads((Path(tmp) / e / "metrics_summary.json").read_text()) for e in ("fast", "devkit"))
            bad = summary_differences(devkit, fast)
            print("every metric of metrics_summary.json equal within 1e-6: " + ("yes" if not bad else "NO"))
            for line in bad:
                print("  " + line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
