"""config/official.yaml (the profile of the official code) and the per-frame count comparison of side_by_side."""
import importlib.util
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from fusion_poly_ros.core.config import default_config, load_config
from fusion_poly_ros.core.facm import match_2d
from fusion_poly_ros.core.geometry import iou_2d_pairs
from fusion_poly_ros.core.preprocess import fuse
from fusion_poly_ros.core.types import CLASS_INDEX, Detections3D
from fusion_poly_ros.paths import config_path
from scene import cameras_at

REPO = Path(__file__).resolve().parents[1]
# every key in which the profile departs from nuscenes.yaml (docs/official_profile.md lists each with its effect)
PROFILE_KEYS = {("official", "fixed_dt"), ("official", "sync_covariance"), ("official", "tick_records"),
                ("official", "raw_birth_score"), ("official", "integer_pixels"), ("association", "camera_time_shift"),
                ("switches", "coverage"), ("camera_health", "enabled"), ("fate", "camera_motion_update"),
                ("fate", "camera_update_verified"), ("camera_health", "border_pairs")}
PED = CLASS_INDEX["pedestrian"]
LIMIT = 0.01        # cost limit on 1 - IoU2D of the integer-projection tests


def _leaves(tree, prefix=()):
    if isinstance(tree, dict):
        for key, value in tree.items():
            yield from _leaves(value, prefix + (key,))
    else:
        yield prefix, tree


def _compare_counts():
    spec = importlib.util.spec_from_file_location("compare_counts", REPO / "tools" / "compare_counts.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_official_profile_differs_from_the_default_only_in_its_documented_keys():
    official = dict(_leaves(yaml.safe_load(config_path("official.yaml").read_text())))
    default = dict(_leaves(yaml.safe_load(config_path("nuscenes.yaml").read_text())))
    assert set(official) == set(default)
    changed = {key for key in default if official[key] != default[key]}
    assert changed == PROFILE_KEYS
    cfg = load_config(config_path("official.yaml"))
    assert all(vars(cfg.official).values()) and not cfg.association.camera_time_shift
    assert not cfg.fate.camera_motion_update and default_config().fate.camera_motion_update
    assert cfg.classes.theta_fm.tolist() == default_config().classes.theta_fm.tolist()


def _submission(path: Path, counts: dict[str, list[float]]) -> str:
    results = {tok: [{"tracking_score": s} for s in scores] for tok, scores in counts.items()}
    path.write_text(json.dumps({"results": results, "meta": {}}))
    return str(path)


def test_compare_counts_on_hand_made_submissions(tmp_path, capsys):
    cc = _compare_counts()
    a = _submission(tmp_path / "a.json", {"t1": [0.9, 0.5], "t2": [0.4], "t3": [0.8, 0.7, 0.1], "only_a": [1.0]})
    b = _submission(tmp_path / "b.json", {"t1": [0.3, 0.2], "t2": [0.4, 0.6, 0.7], "t3": [0.9, 0.05]})
    out = cc.compare(cc.counts(a, 0.0), cc.counts(b, 0.0))
    # t1: 2 vs 2, t2: 1 vs 3, t3: 3 vs 2
    assert (out["frames"], out["only_a"], out["only_b"], out["equal"]) == (3, 1, 0, 1)
    assert abs(out["within_1_share"] - 2 / 3) < 1e-12 and abs(out["mean_abs_diff"] - 1.0) < 1e-12
    assert (out["total_a"], out["total_b"]) == (6, 7)
    high = cc.compare(cc.counts(a, 0.5), cc.counts(b, 0.5))     # t1: 2 vs 0, t2: 0 vs 2, t3: 2 vs 1
    assert (high["equal"], high["total_a"], high["total_b"]) == (0, 4, 3)
    assert cc.main([a, b, "--json", str(tmp_path / "c.json")]) == 0
    assert "equal in 1 (33.3 %)" in capsys.readouterr().out
    assert json.loads((tmp_path / "c.json").read_text())["equal"] == 1


# ------------------------------------------------------------------ official.integer_pixels beyond GAAM

def _far_pedestrian():
    """A pedestrian 40 m ahead, its camera boxes (exact continuous projections) and a tight fusion limit."""
    box = np.array([[40.0, 1.3, 0.9, 0.7, 0.7, 1.75, 0.2]])
    cams = cameras_at(0.0, box, np.array([PED]))
    front = next(i for i, c in enumerate(cams) if len(c.dets))
    exact = cams[front].dets.boxes
    # truncating the projection to pixels costs more IoU than the limit allows
    assert iou_2d_pairs(np.floor(exact), exact)[0] < 1.0 - LIMIT
    return box, cams, front


def test_integer_pixels_apply_to_the_3d_2d_fusion():
    box, cams, front = _far_pedestrian()
    params = replace(default_config().classes, fusion_thre=np.full(7, LIMIT))
    dets = Detections3D(box, None, np.array([0.8]), np.array([PED]))
    continuous = fuse(dets, cams, params, integer_projection=False)
    assert len(continuous.mix) == 1 and continuous.mix_camera[0] == front
    truncated = fuse(dets, cams, params, integer_projection=True)
    assert len(truncated.mix) == 0 and len(truncated.pure3d) == 1
    assert len(truncated.pure2d[front]) == 1                       # the 2D box stays unmatched


def test_integer_pixels_apply_to_the_2d_association():
    box, cams, front = _far_pedestrian()
    args = (box, np.array([PED]), np.zeros((1, 2)), cams, tuple(c.dets for c in cams), 0.0, np.full(7, LIMIT))
    assert match_2d(*args, time_shift=False, integer=False).camera.tolist() == [front]
    assert len(match_2d(*args, time_shift=False, integer=True).track) == 0
