"""Over DDS: a camera published with a wrong extrinsic is corrected; /diagnostics carries each
camera's state, reprojection error and correction, and /rosout has each state change exactly once."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

rclpy = pytest.importorskip("rclpy")

import yaml  # noqa: E402

from msg_adapters import encode_camera_info, encode_extrinsics, encode_odometry  # noqa: E402

from fusion_poly_ros.bench.scenes import load_rig  # noqa: E402
from fusion_poly_ros.core.config import default_config  # noqa: E402
from fusion_poly_ros.core.projection import project_boxes  # noqa: E402
from test_node_robustness import CAR, RELIABLE, TYPES, Rig, diagnostics_values, table2d, table3d  # noqa: E402

ERROR = np.array([0.0, 0.05, 0.0])        # rad about the camera's y axis: about 63 px sideways


def _cars() -> np.ndarray:
    rng = np.random.default_rng(0)
    x = np.linspace(10.0, 45.0, 12)
    y = x * rng.uniform(-0.45, 0.45, 12)
    return np.column_stack([x, y, np.full(12, 0.9), np.full(12, 1.9), np.full(12, 4.5), np.full(12, 1.7),
                            rng.uniform(-np.pi, np.pi, 12)])


def test_camera_states_on_diagnostics_and_each_change_logged_once(context, tmp_path):
    from rcl_interfaces.msg import Log
    from rclpy.parameter import Parameter
    raw = default_config().raw
    raw["camera_health"]["enabled"] = True
    (tmp_path / "health.yaml").write_text(yaml.safe_dump(raw))
    rig = Rig(context, (Parameter("tracker_config", value=str(tmp_path / "health.yaml")),))
    logs: list[str] = []
    rig.peer.create_subscription(Log, "/rosout", lambda m: logs.append(m.msg), RELIABLE)
    try:
        cams = {c.name: c for c in load_rig()}
        front, back = cams["CAM_FRONT"], cams["CAM_BACK"]
        wrong = front.cam_to_ego.copy()
        wrong[:3, :3] = wrong[:3, :3] @ Rotation.from_rotvec(ERROR).as_matrix().T
        rig.send(("CAM_BACK/info", encode_camera_info(back.K, 1600, 900, "CAM_BACK", 0.0, TYPES)),
                 ("CAM_BACK/ext", encode_extrinsics(back.cam_to_ego, "base_link", "CAM_BACK", 0.0, TYPES)),
                 ("CAM_FRONT/info", encode_camera_info(front.K, 1600, 900, "CAM_FRONT", 0.0, TYPES)),
                 ("CAM_FRONT/ext", encode_extrinsics(wrong, "base_link", "CAM_FRONT", 0.0, TYPES)))
        rig.send(*[("odom", encode_odometry(t, np.eye(4), "map", "base_link", TYPES))
                   for t in np.round(np.arange(10.0, 14.01, 0.1), 2)])
        cars = _cars()
        box2d, valid = project_boxes(cars, front.K, np.linalg.inv(front.cam_to_ego), 1600, 900)
        rows = [list(b) + [0.0, 0.0, 0.9, CAR] for b in cars]
        for k in range(8):
            t = 10.0 + 0.5 * k               # stamps near 0 are implausible and dropped
            rig.send(("lidar", table3d(rows, t)), ("CAM_FRONT", table2d(box2d[valid], t, "CAM_FRONT")),
                     ("CAM_BACK", table2d(np.zeros((0, 4)), t, "CAM_BACK")))
        rig.spin_until(lambda: len(rig.tracks) == 8)
        wanted = len(rig.diagnostics) + 1
        rig.spin_until(lambda: len(rig.diagnostics) > wanted)
        status = diagnostics_values(rig.diagnostics[-1])
        cam = status["fusion_poly: camera CAM_FRONT"]
        assert cam["state"] == "correcting"
        assert float(cam["correction_deg"]) == pytest.approx(np.degrees(0.05), abs=0.2)
        assert float(cam["reprojection_px"]) < 3.0
        assert status["fusion_poly: camera CAM_BACK"]["state"] == "ok"
        # 10 cars inside the image and 2 cut by its border (border pairs): 12 pairs at the first observation,
        # enough for a fit, so the camera goes straight to correcting
        rig.spin_until(lambda: sum("camera CAM_FRONT: ok -> correcting" in m for m in logs) >= 1)
        assert sum("camera CAM_FRONT:" in m for m in logs) == 1
        assert not any("camera CAM_BACK:" in m for m in logs)
    finally:
        rig.close()
