"""Camera health, sync tick by sync tick, against the truth of a fault draw (issue 8).

Replays one bag with its extrinsics off as `fusion-poly robustness` draws them (rotation std in degrees,
translation std in metres, fault seed) and prints, after every camera-health observation, each camera's state,
the angle between its applied correction and the true one (`err`), the same for its latest fit (`fit`), its kept
pairs and the distinct tracks among them. With no rotation or translation error the truth is the identity, so
`err` is the size of any correction applied to a correct camera.

usage: python tools/camera_health_trace.py BAG [--rot-deg 3] [--trans-m 0.1] [--fault-seed 0] [--config C]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from fusion_poly_ros.bags.bagio import find_bags
from fusion_poly_ros.bags.replay import ReplaySettings, replay_bag, tracker_config
from fusion_poly_ros.core.camera_health import CameraHealth, CameraHealthState, rotation_angle
from fusion_poly_ros.faults import SensorFaults


def true_corrections(faults: SensorFaults, seed: int, scene: str, cameras) -> dict[str, np.ndarray]:
    """Per camera, the correction C (world_to_cam -> C world_to_cam) that undoes the drawn rotation error."""
    return {c: Rotation.from_rotvec(faults.extrinsic_error(seed, scene, c)[0]).as_matrix() for c in cameras}


def camera_row(name: str, st: CameraHealthState, truth: np.ndarray) -> dict:
    """One camera's line of the trace: state, applied and candidate error against the truth (deg), pairs, tracks."""
    return {"camera": name, "state": st.state,
            "err": float(np.degrees(rotation_angle(st.correction @ truth.T))),
            "fit": float(np.degrees(rotation_angle(st.candidate @ truth.T))),
            "pairs": len(st.u), "tracks": len(np.unique(st.track))}


def trace(bag: str | Path, faults: SensorFaults, seed: int, config=None) -> list[list[dict]]:
    """The rows of every camera-health observation of one bag's replay (one list per observation)."""
    path = find_bags([bag])[0]
    scene = Path(path).name
    rows: list[list[dict]] = []
    truth: dict[str, np.ndarray] = {}
    observe = CameraHealth.observe

    def traced(self, cameras, *args, **kwargs):
        observe(self, cameras, *args, **kwargs)
        truth.update(true_corrections(faults, seed, scene, [n for n in self.cameras if n not in truth]))
        rows.append([camera_row(n, st, truth[n]) for n, st in sorted(self.cameras.items())])

    CameraHealth.observe = traced
    try:
        replay_bag(path, tracker_config(config), ReplaySettings(faults=faults, fault_seed=seed))
    finally:
        CameraHealth.observe = observe
    return rows


def format_row(k: int, cams: list[dict]) -> str:
    return f"{k:3d} " + " | ".join(f"{c['camera'].removeprefix('CAM_'):>11} {c['state'][:4]:4} err {c['err']:4.1f} "
                                   f"fit {c['fit']:4.1f} p {c['pairs']:3d} t {c['tracks']:2d}" for c in cams)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", help="one bag (a converted scene's directory or .mcap)")
    ap.add_argument("--rot-deg", type=float, default=3.0, help="rotation error std per camera axis, degrees")
    ap.add_argument("--trans-m", type=float, default=0.1, help="translation error std per ego axis, metres")
    ap.add_argument("--fault-seed", type=int, default=0, help="the draw, as robustness --seed")
    ap.add_argument("--config", default=None, help="tracker YAML (default: config/nuscenes.yaml)")
    args = ap.parse_args(argv)
    faults = SensorFaults(np.radians(args.rot_deg), args.trans_m)
    rows = trace(args.bag, faults, args.fault_seed, args.config)
    if rows:
        scene = Path(find_bags([args.bag])[0]).name
        drawn = {c["camera"]: float(np.degrees(np.linalg.norm(faults.extrinsic_error(args.fault_seed, scene,
                                                                                      c["camera"])[0])))
                 for c in rows[-1]}
        print("drawn rotation error (deg): " + ", ".join(f"{c} {v:.2f}" for c, v in drawn.items()))
    for k, cams in enumerate(rows, start=1):
        print(format_row(k, cams))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
