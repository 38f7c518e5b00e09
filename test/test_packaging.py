"""Package metadata consistency and config file lookup."""
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from fusion_poly_ros import __version__, paths

REPO_ROOT = Path(__file__).resolve().parents[1]


def test_package_xml_matches_python_package():
    root = ET.parse(REPO_ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "fusion_poly_ros"
    assert root.findtext("version") == __version__
    assert root.findtext("export/build_type") == "ament_python"
    exec_deps = {e.text for e in root.findall("exec_depend")}
    assert {"rclpy", "sensor_msgs", "visualization_msgs", "diagnostic_msgs"} <= exec_deps


def test_ament_resource_marker_exists():
    assert (REPO_ROOT / "resource" / "fusion_poly_ros").is_file()


def test_source_checkout_config_dir_is_searched_first():
    assert paths._candidate_dirs()[0] == REPO_ROOT / "config"


def test_config_path_search_order(tmp_path, monkeypatch):
    first, second = tmp_path / "src", tmp_path / "share"
    first.mkdir()
    second.mkdir()
    monkeypatch.setattr(paths, "_candidate_dirs", lambda: [first, second])
    (second / "a.yaml").write_text("x: 1\n")
    assert paths.config_path("a.yaml") == second / "a.yaml"
    (first / "a.yaml").write_text("x: 2\n")
    assert paths.config_path("a.yaml") == first / "a.yaml"


def test_config_path_missing_names_every_place(tmp_path, monkeypatch):
    monkeypatch.setattr(paths, "_candidate_dirs", lambda: [tmp_path / "one", tmp_path / "two"])
    with pytest.raises(FileNotFoundError) as info:
        paths.config_path("nope.yaml")
    message = str(info.value)
    assert "nope.yaml" in message and str(tmp_path / "one") in message and str(tmp_path / "two") in message


@pytest.mark.parametrize("bad", ["", ".", "..", "../setup.py", "sub/a.yaml", "/etc/passwd"])
def test_config_path_rejects_non_plain_names(bad):
    with pytest.raises(ValueError):
        paths.config_path(bad)
