"""Bird's-eye-view plot of one scene: tracked trajectories against ground truth (matplotlib Agg)."""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from fusion_poly_ros.core.geometry import footprint
from fusion_poly_ros.nuscenes.geometry import record_boxes
from fusion_poly_ros.nuscenes.tables import NuScenesTables, Scene


def _gt_paths(scene: Scene, tables: NuScenesTables) -> dict[str, np.ndarray]:
    paths: dict[str, list] = defaultdict(list)
    for kf in scene.keyframes:
        gt = tables.ground_truth.get(kf.token)
        if gt is None:
            continue
        for inst, xy in zip(gt.instance_tokens, gt.boxes[:, :2]):
            paths[inst].append(xy)
    return {k: np.array(v) for k, v in paths.items()}


def _track_paths(scene: Scene, results: Mapping[str, Sequence[dict]]) -> dict[str, np.ndarray]:
    paths: dict[str, list] = defaultdict(list)
    for kf in scene.keyframes:
        for box in results.get(kf.token, []):
            paths[box["tracking_id"]].append(box["translation"][:2])
    return {k: np.array(v) for k, v in paths.items()}


def plot_scene_bev(tables: NuScenesTables, scene_name: str, results: Mapping[str, Sequence[dict]],
                   path: str | Path, min_score: float = 0.0) -> Path:
    """PNG of one scene in the world frame, centred on the ego's first pose: GT paths (grey), track paths
    (one colour per id), the ego path (black) and the boxes of the middle keyframe (GT dashed, tracks solid).
    `tables` must be loaded with ground truth; tracks scoring below `min_score` are left out.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    scene = next((s for s in tables.scenes if s.name == scene_name), None)
    if scene is None:
        raise ValueError(f"scene {scene_name!r} is not in the tables")
    kept = {tok: [r for r in recs if r["tracking_score"] >= min_score] for tok, recs in results.items()}
    origin = scene.keyframes[0].ego_pose.translation[:2]
    fig, ax = plt.subplots(figsize=(9, 9))
    for k, xy in enumerate(_gt_paths(scene, tables).values()):
        ax.plot(*(xy - origin).T, color="0.6", lw=4, alpha=0.5, solid_capstyle="round",
                label="ground truth" if k == 0 else None)
    cmap = plt.get_cmap("tab20")
    for k, (tid, xy) in enumerate(sorted(_track_paths(scene, kept).items(), key=lambda kv: int(kv[0]))):
        ax.plot(*(xy - origin).T, "-", marker=".", ms=3, lw=1.2, color=cmap(k % 20),
                label="tracks" if k == 0 else None)
    ego = np.array([kf.ego_pose.translation[:2] for kf in scene.keyframes]) - origin
    ax.plot(*ego.T, "k-", lw=2, label="ego")
    mid = scene.keyframes[len(scene.keyframes) // 2]
    gt_mid = tables.ground_truth.get(mid.token)
    for boxes, style in ((gt_mid.boxes if gt_mid is not None else np.zeros((0, 7)), "k--"),
                         (record_boxes(kept.get(mid.token, [])), "r-")):
        for fp in footprint(boxes) if len(boxes) else []:
            ring = np.vstack([fp, fp[:1]]) - origin
            ax.plot(*ring.T, style, lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    score = f", tracking_score >= {min_score:g}" if min_score > 0 else ""
    ax.set_title(f"{scene_name}: tracks{score} vs ground truth\n(boxes at keyframe {mid.index}: GT dashed, "
                 "tracks red)")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
