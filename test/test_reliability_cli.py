"""A careless user against the CLI: every mistake is a clear error (exit 2, the file or field named), never a
traceback, a silent result or a deleted directory."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from fusion_poly_ros.bags import layout
from fusion_poly_ros.bags.bagio import BagMessage, read_messages, write_mcap
from fusion_poly_ros.bags.demo import MARKER, prepare_out
from fusion_poly_ros.cli import main
from fusion_poly_ros.errors import UserError

REPO = Path(__file__).resolve().parent.parent
SAMPLE_BAG = REPO / "bags" / "scene-0003"


def fails(argv: list[str], capsys) -> str:
    """Run the CLI, expect exit status 2 without a traceback; the error text."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "RemoteTraceback" not in err
    return err


def copy_bag(dst: Path) -> Path:
    shutil.copytree(SAMPLE_BAG, dst)
    return dst


# ------------------------------------------------------------------ demo never deletes what it did not write

def test_demo_refuses_a_foreign_non_empty_directory_and_keeps_its_bags(tmp_path, capsys):
    (tmp_path / "bags").mkdir()
    (tmp_path / "bags" / "mine.mcap").write_text("precious")
    (tmp_path / "README.md").write_text("a repository")
    err = fails(["demo", "--out", str(tmp_path), "--scenes", "1"], capsys)
    assert "not empty" in err and "--force" in err
    err = fails(["demo", "--out", str(tmp_path), "--scenes", "1", "--force"], capsys)
    assert "would overwrite" in err and str(tmp_path / "bags") in err
    assert (tmp_path / "bags" / "mine.mcap").read_text() == "precious"


def test_demo_output_directory_rules(tmp_path):
    outputs = lambda d: [d / "bags", d / "results.json"]     # noqa: E731
    new = tmp_path / "new"
    prepare_out(new, outputs(new), force=False)              # created and marked
    assert (new / MARKER).is_file()
    (new / "bags").mkdir()
    (new / "results.json").write_text("{}")
    (new / "notes.txt").write_text("kept")
    prepare_out(new, outputs(new), force=False)              # an earlier demo's: only its outputs go
    assert not (new / "bags").exists() and not (new / "results.json").exists()
    assert (new / "notes.txt").read_text() == "kept"
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("kept")
    prepare_out(foreign, outputs(foreign), force=True)       # --force without clashes: written into, marked
    assert (foreign / MARKER).is_file() and (foreign / "notes.txt").read_text() == "kept"
    with pytest.raises(UserError, match="not a directory"):
        prepare_out(foreign / "notes.txt", [], force=True)


# ------------------------------------------------------------------ bags that cannot be read

@pytest.mark.parametrize("jobs", ["1", "2"])
def test_truncated_bag_is_an_error_naming_the_file(tmp_path, capsys, jobs):
    good, bad = copy_bag(tmp_path / "bags" / "a"), copy_bag(tmp_path / "bags" / "b")
    mcap = bad / "scene-0003.mcap"
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    err = fails(["replay", str(good), str(bad), "--out", str(tmp_path / "r.json"), "--jobs", jobs], capsys)
    assert str(bad) in err and "cannot read bag" in err
    assert not (tmp_path / "r.json").exists()


def test_non_mcap_file_is_an_error_naming_the_file(tmp_path, capsys):
    fake = tmp_path / "notes.mcap"
    fake.write_text("not a bag")
    err = fails(["replay", str(fake), "--out", str(tmp_path / "r.json")], capsys)
    assert str(fake) in err and "cannot read bag" in err


def test_play_of_an_empty_directory_is_an_error(tmp_path, capsys):
    err = fails(["play", str(tmp_path)], capsys)
    assert str(tmp_path) in err and "empty directory" in err


def test_bag_without_lidar_messages_lists_its_topics(tmp_path, capsys):
    kept = [m for m in read_messages(SAMPLE_BAG) if m.topic == layout.ODOMETRY_TOPIC]
    spec = [s for s in layout.input_topics() if s.name == layout.ODOMETRY_TOPIC]
    bag = tmp_path / "renamed.mcap"
    write_mcap(bag, spec, [BagMessage(m.topic, m.log_time, m.msg) for m in kept])
    err = fails(["replay", str(bag), "--out", str(tmp_path / "r.json")], capsys)
    assert f"no message on {layout.LIDAR_TOPIC}" in err and f"{layout.ODOMETRY_TOPIC} ({len(kept)})" in err


# ------------------------------------------------------------------ outputs and arguments

def test_out_pointing_at_a_directory_leaves_nothing_behind(tmp_path, capsys):
    (tmp_path / "results").mkdir()
    err = fails(["replay", str(SAMPLE_BAG), "--out", str(tmp_path / "results"),
                 "--out-bag", str(tmp_path / "tracks.mcap")], capsys)
    assert "--out" in err and "is a directory" in err
    err = fails(["replay", str(SAMPLE_BAG), "--out", str(tmp_path / "r.json"), "--out-bag", str(tmp_path)], capsys)
    assert "--out-bag" in err and "is a directory" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]


def test_two_copies_of_one_scene_are_an_error(tmp_path, capsys):
    a, b = copy_bag(tmp_path / "a"), copy_bag(tmp_path / "b")
    err = fails(["replay", str(a), str(b), "--out", str(tmp_path / "r.json")], capsys)
    assert "two copies of one scene" in err and str(a) in err and str(b) in err
    assert not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("argv", [["replay", "x", "--out", "r.json"], ["eval", "r.json", "--dataroot", "d"],
                                  ["demo"], ["ablation", "--dataroot", "d", "--bags", "b", "--out", "o"]])
def test_jobs_zero_is_rejected(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv + ["--jobs", "0"])
    assert exc.value.code == 2 and "--jobs: must be >= 1, got 0" in capsys.readouterr().err


# ------------------------------------------------------------------ eval validates the submission first

BOX = {"sample_token": "s1", "translation": [1.0, 2.0, 0.5], "size": [1.9, 4.5, 1.7], "rotation": [1.0, 0, 0, 0],
       "velocity": [0.0, 0.0], "tracking_id": "7", "tracking_name": "car", "tracking_score": 0.8}
META = {"use_camera": True, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False}


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["results"]["s1"][1].pop("tracking_score"), "results['s1'][1].tracking_score: missing field"),
    (lambda d: d["results"]["s1"][0].pop("tracking_id"), "results['s1'][0].tracking_id: missing field"),
    (lambda d: d.pop("meta"), "meta: missing, or not a JSON object"),
    (lambda d: d["results"]["s1"][0].update(tracking_score=4.67), "results['s1'][0].tracking_score: expected a number in [0, 1], got 4.67"),
    (lambda d: d["results"]["s1"][0].update(rotation=[1.0, 0.0]), "results['s1'][0].rotation: expected 4 finite numbers"),
    (lambda d: d["results"]["s1"][1].update(tracking_name="tram"), "results['s1'][1].tracking_name: 'tram' is not one of"),
])
def test_eval_names_the_field_and_the_sample(tmp_path, capsys, edit, message):
    data = {"meta": dict(META), "results": {"s1": [dict(BOX), dict(BOX, tracking_id="8")]}}
    edit(data)
    path = tmp_path / "results.json"
    path.write_text(json.dumps(data))
    err = fails(["eval", str(path), "--dataroot", str(tmp_path)], capsys)
    assert message in err and str(path) in err
