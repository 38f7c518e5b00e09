"""Round trip synth -> convert -> replay -> eval through the CLI, the baseline, the ablation table, and the fast
engine against the devkit on the tracker's own output and on ablation rows."""
import json
import math

import pytest

from bags_data import SPLIT, dataset
from eval_oracle import details_differences, summary_differences

from fusion_poly_ros.bags.ablation import (EXPERIMENTS, EXPERIMENTS_12HZ, EXPERIMENTS_UPDATE, AblationRow,
                                           markdown_table, run_ablation)
from fusion_poly_ros.bags.baseline import detections_as_tracks
from fusion_poly_ros.bags.evaluate import (CHART_PNG, DETAILS_JSON, ENGINES, SUMMARY_JSON, evaluate, format_table,
                                           load_result)
from fusion_poly_ros.cli import main
from fusion_poly_ros.core.config import default_config, from_dict
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.nuscenes.synth import VERSION


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """convert, replay and eval through `fusion-poly`; returns the output directory."""
    tmp = tmp_path_factory.mktemp("roundtrip")
    data = dataset()
    common = ["--dataroot", str(data.root), "--version", VERSION, "--split", SPLIT]
    assert main(["convert", *common, "--det3d", str(data.det3d), "--det2d", str(data.det2d),
                 "--out", str(tmp / "bags")]) == 0
    assert main(["replay", str(tmp / "bags"), "--out", str(tmp / "results.json")]) == 0
    assert main(["eval", str(tmp / "results.json"), *common, "--out", str(tmp / "eval"), "--engine", "devkit",
                 "--jobs", "2"]) == 0
    return tmp


def test_devkit_scores_the_tracker_far_above_detections_as_tracks(cli_run, capsys):
    tracker = load_result(cli_run / "eval")
    assert (cli_run / "eval" / CHART_PNG).stat().st_size > 10_000
    data = dataset()
    n = detections_as_tracks(data.det3d, data.tables.sample_tokens(), cli_run / "baseline.json")
    assert n == data.summary.counts["boxes_3d"]
    baseline = evaluate(cli_run / "baseline.json", data.root, VERSION, SPLIT, cli_run / "baseline_eval")
    assert tracker.overall["amota"] > 0.6
    assert tracker.overall["amota"] > baseline.overall["amota"] + 0.4
    assert tracker.overall["ids"] < 0.05 * baseline.summary["tp"] + 20
    table = format_table(tracker)
    assert table.splitlines()[-1].startswith("overall") and "AMOTA" in table


def test_classes_in_parallel_give_the_sequential_metrics(cli_run, tmp_path):
    data = dataset()
    sequential = evaluate(cli_run / "results.json", data.root, VERSION, SPLIT, tmp_path / "seq", engine="devkit")
    parallel = load_result(cli_run / "eval")
    def same(summary):     # NaN-safe comparison; the run time differs
        return json.dumps({k: v for k, v in summary.items() if k != "eval_time"}, sort_keys=True)
    assert same(sequential.summary) == same(parallel.summary)
    assert (tmp_path / "seq" / "metrics_details.json").read_text() == \
        (cli_run / "eval" / "metrics_details.json").read_text()


def test_fast_engine_gives_the_devkit_numbers_on_the_tracker_output(cli_run, tmp_path):
    data = dataset()
    fast = evaluate(cli_run / "results.json", data.root, VERSION, SPLIT, tmp_path / "fast")
    assert summary_differences(load_result(cli_run / "eval").summary, fast.summary) == []
    devkit_details = json.loads((cli_run / "eval" / DETAILS_JSON).read_text())
    assert details_differences(devkit_details, json.loads((tmp_path / "fast" / DETAILS_JSON).read_text())) == []


def test_baseline_gives_every_detection_a_fresh_id(tmp_path):
    data = dataset()
    detections_as_tracks(data.det3d, data.tables.sample_tokens(), tmp_path / "b.json")
    results = json.loads((tmp_path / "b.json").read_text())["results"]
    ids = [r["tracking_id"] for recs in results.values() for r in recs]
    assert len(ids) == len(set(ids)) and list(results) == data.tables.sample_tokens()


def test_eval_errors(tmp_path, cli_run):
    data = dataset()
    with pytest.raises(UserError, match="results file not found"):
        evaluate(tmp_path / "none.json", data.root, VERSION, SPLIT)
    partial = json.loads((cli_run / "results.json").read_text())
    partial["results"].pop(next(iter(partial["results"])))
    (tmp_path / "partial.json").write_text(json.dumps(partial))
    for engine in ENGINES:
        with pytest.raises(UserError, match="sample of the split missing"):
            evaluate(tmp_path / "partial.json", data.root, VERSION, SPLIT, tmp_path / "ev", engine=engine)


def row(name, amota, ids):
    exp = next(e for e in EXPERIMENTS if e.name == name)
    metrics = {"amota": amota, "amotp": 0.5571, "mota": 0.659, "ids": ids, "fp": 12841.0, "fn": 16804.0}
    return AblationRow(exp, metrics, {})


def test_markdown_table_has_the_paper_layout():
    lines = markdown_table([row("Exp0", 0.755, 884.0), row("Exp7", 0.7712, 416.0)]).splitlines()
    assert lines[0] == ("| Index | Async. Data | FACM | FATE | GAAM | AMOTA | AMOTP | MOTA | IDS | FP | FN |")
    assert lines[2] == "| Exp0 | – | – | – | – | 75.5 | 0.557 | 65.9 | 884 | 12841 | 16804 |"
    assert lines[3] == "| Exp7 | ✓ | ✓ | ✓ | ✓ | 77.1 | 0.557 | 65.9 | 416 | 12841 | 16804 |"


def test_experiment_switches_follow_the_paper():
    table = {e.name: tuple(e.switches.values()) for e in EXPERIMENTS}
    assert table == {"Exp0": (False, False, False, False), "Exp1": (False, True, False, False),
                     "Exp2": (False, True, True, False), "Exp3": (False, True, True, True),
                     "Exp4": (True, False, False, False), "Exp5": (True, True, False, False),
                     "Exp6": (True, True, True, False), "Exp7": (True, True, True, True)}


def test_ablation_runs_selected_experiments_on_the_same_bags(tmp_path):
    data = dataset()
    chosen = [e for e in EXPERIMENTS if e.name in ("Exp0", "Exp4")]
    rows = run_ablation(data.root, VERSION, SPLIT, [data.bags], tmp_path, default_config(), jobs=2, experiments=chosen,
                        progress=False)
    assert [r.experiment.name for r in rows] == ["Exp0", "Exp4"]
    assert rows[0].ticks["async_ticks"] == 0 < rows[1].ticks["async_ticks"]
    assert rows[0].ticks["sync_ticks"] == rows[1].ticks["sync_ticks"] == len(data.tables.sample_tokens())
    assert all(0.0 < r.metrics["amota"] <= 1.0 and not math.isnan(r.metrics["amotp"]) for r in rows)
    assert (tmp_path / "ablation.md").read_text().count("| Exp") == 2
    assert (tmp_path / "Exp4" / "eval" / SUMMARY_JSON).is_file()
    saved = json.loads((tmp_path / "ablation.json").read_text())
    assert saved[1]["switches"] == {"use_async": True, "facm": False, "fate": False, "gaam": False}
    for r in rows:      # each row (fast engine, the default) as the devkit scores it
        devkit = evaluate(tmp_path / r.experiment.name / "results.json", data.root, VERSION, SPLIT,
                          tmp_path / r.experiment.name / "devkit", jobs=2, engine="devkit")
        assert summary_differences(devkit.summary, load_result(tmp_path / r.experiment.name / "eval").summary) == []


def test_motion_update_rows_are_exp7_with_the_update_on_4_and_12_hz_and_the_paper_rows_have_it_off(tmp_path):
    (exp8,), (exp9, exp10) = EXPERIMENTS_UPDATE, EXPERIMENTS_12HZ
    rows = {e.name: (e.camera_hz, e.camera_update) for e in (*EXPERIMENTS, exp8, exp9, exp10)}
    assert rows == {**{f"Exp{i}": (4, False) for i in range(8)}, "Exp8": (4, True), "Exp9": (12, False),
                    "Exp10": (12, True)}
    exp7 = next(e for e in EXPERIMENTS if e.name == "Exp7")
    assert exp8.switches == exp9.switches == exp10.switches == exp7.switches
    raw = default_config().raw
    for update in (False, True):            # whatever the base config says, each row sets the update itself
        raw["fate"]["camera_motion_update"] = update
        base = from_dict(raw)
        assert [e.config(base).fate.camera_motion_update for e in (exp7, exp8, exp9, exp10)] == [False, True,
                                                                                                 False, True]
        assert exp7.config(base).switches == base.switches
    assert (exp7.label, exp8.label) == ("Exp7", "Exp8 (4 Hz 2D, 2D motion update)")
    assert exp10.label == "Exp10 (12 Hz 2D, 2D motion update)" and exp9.label == "Exp9 (12 Hz 2D, no 2D update)"
    with pytest.raises(UserError, match="bags-12hz"):
        run_ablation(tmp_path, VERSION, SPLIT, [tmp_path], tmp_path, default_config(), experiments=[exp10],
                     progress=False)
