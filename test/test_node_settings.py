"""Node parameters: config/node.yaml mirrors the declared defaults, params files load, bad values are rejected,
and the `fusion_poly_node` entry point starts, reports bad parameters and stops cleanly on SIGINT."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")


from rclpy.parameter import Parameter  # noqa: E402

from fusion_poly_ros.node import FusionPolyNode  # noqa: E402
from fusion_poly_ros.node_settings import PARAMETERS, SettingsError, settings_from_values  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
NODE_YAML = REPO / "config" / "node.yaml"


def flat(tree: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        out.update(flat(value, name + ".") if isinstance(value, dict) else {name: value})
    return out


def defaults() -> dict:
    return {name: default for name, default, _ in PARAMETERS}


def test_node_yaml_lists_every_parameter_with_its_default():
    params = flat(yaml.safe_load(NODE_YAML.read_text())["/**"]["ros__parameters"])
    assert params.pop("use_sim_time") is False
    assert params == defaults()


def test_params_file_overrides_reach_the_settings(context, tmp_path):
    tree = yaml.safe_load(NODE_YAML.read_text())
    params = tree["/**"]["ros__parameters"]
    params["cameras"] = ["CAM_FRONT", "CAM_BACK"]
    params["buffer"]["max_latency"] = 0.7
    params["topics"]["detections_2d"] = "det2d/{camera}"
    params["extrinsics"] = {"CAM_FRONT": [1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 2.0]}
    path = tmp_path / "node.yaml"
    path.write_text(yaml.safe_dump(tree))
    node = FusionPolyNode(context=context, cli_args=["--ros-args", "--params-file", str(path)])
    try:
        s = node.settings
        assert s.cameras == ("CAM_FRONT", "CAM_BACK") and s.max_latency == 0.7
        assert s.camera_topic("detections_2d", "CAM_BACK") == "det2d/CAM_BACK"
        expected = np.eye(4)
        expected[:3, 3] = [1.0, 2.0, 3.0]
        np.testing.assert_allclose(s.extrinsics["CAM_FRONT"], expected)        # quaternion normalised
        assert node.pipeline.registry.get("CAM_FRONT") is None                  # intrinsics still missing
        subscribed = {s.topic_name for s in node.subscriptions}
        assert "/CAM_FRONT/extrinsics" not in subscribed and "/CAM_BACK/extrinsics" in subscribed
        assert {"/det2d/CAM_FRONT", "/det2d/CAM_BACK", "/lidar/detections", "/ego/odometry"} <= subscribed
        descriptor = node.describe_parameter("buffer.sync_tolerance")
        assert descriptor.read_only and "sync tick" in descriptor.description
    finally:
        node.destroy_node()


@pytest.mark.parametrize("name, value, message", [
    ("cameras", ["CAM_FRONT", "CAM_FRONT"], "cameras: need unique"),
    ("cameras", [], "cameras: need unique"),
    ("topics.camera_info", "camera_info", "topics.camera_info: must contain {camera}"),
    ("buffer.sync_tolerance", -0.1, "buffer.sync_tolerance: must be >= 0"),
    ("poll_period", 0.0, "poll_period: must be > 0"),
    ("qos.input_depth", 0, "qos.input_depth: must be >= 1"),
    ("qos.input_reliability", "sometimes", "qos.input_reliability: must be one of"),
    ("qos.camera_info_durability", "forever", "qos.camera_info_durability: must be one of"),
    ("input_format", "json", "input_format: must be one of"),
    ("class_names", ["car", "car"], "class_names: class names must be unique"),
])
def test_bad_parameter_values_name_the_parameter(name, value, message):
    values = defaults()
    values[name] = value
    with pytest.raises(SettingsError, match=message.replace("{", r"\{").replace("}", r"\}")):
        settings_from_values(values)


def test_bad_extrinsics_parameters_are_rejected():
    with pytest.raises(SettingsError, match=r"extrinsics.CAM_BACK: expected \[x, y, z, qx, qy, qz, qw\]"):
        settings_from_values(defaults(), {"CAM_BACK": [0.0, 0.0, 1.0]})
    with pytest.raises(SettingsError, match="extrinsics.CAM_BACK: zero-norm quaternion"):
        settings_from_values(defaults(), {"CAM_BACK": [0.0] * 7})


def _node_process(*ros_args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "fusion_poly_ros.node", "--ros-args", *ros_args], cwd=REPO,
                            env=os.environ, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_entry_point_rejects_bad_parameters_with_status_2():
    proc = _node_process("-p", "buffer.max_latency:=-1.0")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert "buffer.max_latency: must be >= 0" in err and "Traceback" not in err


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_entry_point_stops_cleanly_on_sigint_and_sigterm(signum):
    proc = _node_process("--params-file", str(NODE_YAML), "-p", "diagnostics_period:=0.2")
    try:
        deadline = time.monotonic() + 60
        line = ""
        while "tracking 6 cameras" not in line and time.monotonic() < deadline:
            line = proc.stderr.readline()
        assert "tracking 6 cameras" in line
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "Error" not in err


def test_the_node_module_leaves_the_slow_imports_out():
    # scipy.stats alone costs the node start ~1.4 s of its ~3 s; tqdm and matplotlib are replay / report tools
    code = ("import sys, fusion_poly_ros.node; "
            "print(*[m for m in ('scipy.stats', 'tqdm', 'matplotlib') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=os.environ, capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert out.strip() == ""


def test_vision_msgs_input_subscribes_detection_arrays_or_names_the_missing_package(context):
    overrides = [Parameter("input_format", value="vision_msgs"), Parameter("cameras", value=["CAM_FRONT"])]
    try:
        import vision_msgs.msg  # noqa: F401
    except ImportError:
        with pytest.raises(SettingsError, match="input_format: vision_msgs needs the vision_msgs package"):
            FusionPolyNode(context=context, parameter_overrides=overrides)
        return
    node = FusionPolyNode(context=context, parameter_overrides=overrides)
    try:
        types = {s.topic_name: s.msg_type.__name__ for s in node.subscriptions}
        assert types["/lidar/detections"] == "Detection3DArray"
        assert types["/CAM_FRONT/detections"] == "Detection2DArray"
    finally:
        node.destroy_node()
