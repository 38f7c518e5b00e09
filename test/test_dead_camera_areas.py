"""tools/dead_camera_areas.py: which area of a dead camera a box falls in (constructed two-camera rig)."""
import importlib.util
from pathlib import Path

import numpy as np

from fusion_poly_ros.core.projection import project_boxes
from fusion_poly_ros.nuscenes.geometry import record_boxes

SPEC = importlib.util.spec_from_file_location("dead_camera_areas", Path(__file__).resolve().parents[1] / "tools" /
                                              "dead_camera_areas.py")
dca = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(dca)

K = np.array([[500.0, 0.0, 500.0], [0.0, 500.0, 300.0], [0.0, 0.0, 1.0]])   # 1000 x 600: 90 deg across


def _looking(forward, right):
    """world -> camera optical frame (z forward, x right, y down) of a camera at the origin."""
    T = np.eye(4)
    T[:3, :3] = np.array([right, [0.0, 0.0, -1.0], forward])
    return T


FRONT = _looking([1.0, 0.0, 0.0], [0.0, -1.0, 0.0])     # looks along +x
LEFT = _looking([0.0, 1.0, 0.0], [1.0, 0.0, 0.0])       # looks along +y


def _valid(boxes):
    return np.stack([project_boxes(boxes, K, T, 1000, 600)[1] for T in (FRONT, LEFT)])


def test_a_box_only_the_dead_camera_sees_is_exclusive_one_both_see_is_overlap():
    boxes = np.array([[20.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0],      # ahead: the front camera only
                      [0.0, 20.0, 0.0, 1.0, 1.0, 1.0, 0.0],      # to the left: the left camera only
                      [14.0, 14.0, 0.0, 1.0, 1.0, 1.0, 0.0],     # on the 45 deg seam: both images
                      [-20.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]])    # behind: neither
    valid = _valid(boxes)
    np.testing.assert_array_equal(valid, [[True, False, True, False], [False, True, True, False]])
    np.testing.assert_array_equal(dca.areas(valid, 1), [2, 0, 1, 2])     # left dead
    np.testing.assert_array_equal(dca.areas(valid, 0), [0, 2, 1, 2])     # front dead


def test_record_boxes_of_submission_rows_take_the_yaw_of_the_rotation_quaternion():
    """The tool places submission rows by nuscenes.geometry.record_boxes."""
    yaw = 0.7
    row = {"translation": [1.0, 2.0, 3.0], "size": [2.0, 4.0, 1.5],
           "rotation": [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]}
    np.testing.assert_allclose(record_boxes([row]), [[1.0, 2.0, 3.0, 2.0, 4.0, 1.5, yaw]])
    assert record_boxes([]).shape == (0, 7)
