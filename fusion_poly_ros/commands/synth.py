"""`fusion-poly synth`: write a synthetic nuScenes-format dataset with noisy 3D and 2D detections."""
from __future__ import annotations

import argparse

NAME = "synth"
HELP = ("Write a synthetic nuScenes v1.0-trainval dataset (val scene names) with noisy 3D detections "
        "(detections_3d.json) and 4 Hz 2D detections (detections_2d.json); --camera-rate 12 adds the 2D "
        "detections of every camera image (detections_2d_12hz.json, EagerMOT layout).")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output dataroot (created if missing)")
    parser.add_argument("--scenes", type=int, default=3, help="number of scenes, at most 150 (default: 3)")
    parser.add_argument("--seed", type=int, default=0, help="random seed; a seed reproduces the files exactly")
    parser.add_argument("--camera-rate", type=int, default=4, choices=(4, 12),
                        help="12: also write detections_2d_12hz.json with every camera image (the 4 Hz files "
                             "stay the same)")
    parser.add_argument("--extrinsic-noise", nargs=2, type=float, default=(0.0, 0.0), metavar=("ROT_RAD", "TRANS_M"),
                        help="write camera extrinsics off by N(0, ROT_RAD) per camera axis and N(0, TRANS_M) per "
                             "axis, drawn once per scene and camera (the 2D boxes still come from the true rig)")
    parser.add_argument("--drop-cameras", default="", metavar="CAM,...",
                        help="cameras that deliver no 2D detections (comma separated, e.g. CAM_FRONT)")
    parser.add_argument("--no-2d", action="store_true", help="write no 2D detections at all (cameras down)")


def run(args: argparse.Namespace) -> int:
    from fusion_poly_ros.nuscenes.synth import DETECTIONS_2D, DETECTIONS_2D_12HZ, DETECTIONS_3D, VERSION, generate
    from fusion_poly_ros.faults import SensorFaults

    faults = SensorFaults(args.extrinsic_noise[0], args.extrinsic_noise[1],
                          tuple(c for c in args.drop_cameras.split(",") if c), args.no_2d)
    summary = generate(args.out, scenes=args.scenes, seed=args.seed, progress=True, camera_rate=args.camera_rate,
                       faults=faults)
    print(f"wrote {len(summary.scenes)} scenes ({summary.samples} samples, {summary.annotations} annotations) "
          f"as {VERSION} under {summary.out}")
    print(f"  {summary.out / DETECTIONS_3D}: {summary.boxes_3d} boxes")
    print(f"  {summary.out / DETECTIONS_2D}: {summary.frames_2d} camera images, {summary.boxes_2d} boxes")
    if summary.frames_12hz:
        print(f"  {summary.out / DETECTIONS_2D_12HZ}: {summary.frames_12hz} camera images (12 Hz, EagerMOT layout)")
    return 0
