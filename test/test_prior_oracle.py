"""tools/prior_oracle.py: the helpers behind its keyframe errors and its bearing oracle (hand-computed cases)."""
import importlib.util
from pathlib import Path

import numpy as np

SPEC = importlib.util.spec_from_file_location("prior_oracle", Path(__file__).resolve().parents[1] / "tools" /
                                              "prior_oracle.py")
po = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(po)


def test_bearing_oracle_moves_a_point_across_the_line_of_sight_only():
    origin = np.array([1.0, 1.0])
    true = np.array([[11.0, 1.0], [1.0, 6.0]])           # due +x at 10 m, due +y at 5 m
    track = np.array([[13.0, 2.5], [0.5, 4.0]])          # 12 m along / 1.5 m across; 3 m along / 0.5 m across
    out = po._on_ray(track, true, origin)
    np.testing.assert_allclose(out, [[13.0, 1.0], [1.0, 4.0]])
    np.testing.assert_array_equal(po._on_ray(track, true, np.full(2, np.nan)), track)   # no camera: unchanged


def test_object_matching_is_same_class_within_two_metres():
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    label = np.array([2, 2, 4])
    gt_xy = np.array([[10.5, 0.0], [0.3, 0.0], [20.1, 0.0], [30.0, 0.0]])
    gt_label = np.array([2, 2, 2, 2])
    rows, cols = po.match(xy, label, gt_xy, gt_label)
    assert sorted(zip(rows.tolist(), cols.tolist())) == [(0, 1), (1, 0)]       # the pedestrian row matches no car
    rows, cols = po.match(xy[:1], label[:1], np.array([[2.5, 0.0]]), np.array([2]))
    assert len(rows) == 0                                                     # 2.5 m: too far
