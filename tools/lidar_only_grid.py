"""Grid over the LiDAR-only parameters (sf_thre_3d_uncovered, sigma_sync_uncovered, theta_del_uncovered, one
value for every class per grid point) on bags replayed without any 2D detection; per-class AMOTA per point.

    python tools/lidar_only_grid.py --dataroot D --bags BAGS --out DIR [--jobs J]

Classes do not interact in the tracker, so one replay per grid point scores every class; the best point per
class is the best LiDAR-only configuration found on that data. Writes DIR/grid.json and prints a table.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from fusion_poly_ros.bags.replay import tracker_config
from fusion_poly_ros.bags.robustness import Condition, run_robustness
from fusion_poly_ros.core.config import from_dict
from fusion_poly_ros.core.types import CLASSES
from fusion_poly_ros.faults import SensorFaults

GRID = (  # (sf_thre_3d_uncovered, sigma_sync_uncovered, theta_del_uncovered)
    (0.15, None, None),          # the official lifecycle, score filter capped at 0.15
    (0.1, 0.5, 0.05), (0.25, 0.5, 0.1),
)


def config_for(point, base):
    raw = base.raw
    sf, sigma, theta = point
    for cls in CLASSES:
        c = raw["classes"][cls]
        c["sf_thre_3d_uncovered"] = min(sf, c["sf_thre_3d"]) if sigma is None else sf
        c["sigma_sync_uncovered"] = c["sigma_sync"] if sigma is None else sigma
        c["theta_del_uncovered"] = c["theta_del"] if theta is None else theta
    raw["camera_health"]["enabled"] = False
    return from_dict(raw, f"grid {point}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataroot", required=True)
    ap.add_argument("--bags", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args()
    base = tracker_config(None)
    rows = []
    for i, point in enumerate(GRID):
        row = run_robustness(args.dataroot, "v1.0-trainval", "val", [args.bags], Path(args.out) / f"p{i}",
                             config_for(point, base), jobs=args.jobs,
                             rows=[Condition("no_2d", "no 2D", SensorFaults(no_2d=True))], progress=False)[0]
        rows.append({"point": point, "amota": row.amota, "per_class": row.per_class})
        print(point, f"{row.amota:.4f}", " ".join(f"{k[:4]} {v:.3f}" for k, v in row.per_class.items()), flush=True)
    (Path(args.out) / "grid.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
