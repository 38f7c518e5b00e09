"""The robustness table: its rows, the loss column, the dead-camera bound and the GT share of a camera."""
import math

import pytest

from fusion_poly_ros.bags.robustness import RobustnessRow, _share_note, camera_share, conditions, markdown_table
from fusion_poly_ros.core.types import CLASSES


def _rows(*amotas):
    conds = conditions("CAM_BACK")
    return [RobustnessRow(c, a, {k: (a if k != "trailer" else math.nan) for k in CLASSES})
            for c, a in zip(conds, amotas)]


def test_rows_are_those_of_the_issue():
    names = [c.name for c in conditions()]
    assert names == ["nominal", "no_2d", "dead_camera", "extrinsic_1deg", "extrinsic_3deg", "extrinsic_0.1rad"]
    c = {c.name: c.faults for c in conditions("CAM_BACK")}
    assert c["no_2d"].no_2d and c["dead_camera"].drop_cameras == ("CAM_BACK",)
    assert c["extrinsic_0.1rad"].rot_std == 0.1 and c["extrinsic_0.1rad"].trans_std == 0.1
    assert c["extrinsic_3deg"].rot_std == pytest.approx(math.radians(3))


def test_markdown_table_has_the_loss_in_percent_against_nominal():
    lines = markdown_table(_rows(0.8, 0.6, 0.76)).splitlines()
    assert lines[0].startswith("| input | AMOTA | loss | bicycle")
    assert lines[2].split(" | ")[1:3] == ["80.0", "–"]
    assert lines[3].split(" | ")[1:3] == ["60.0", "+25.0 %"]
    assert lines[4].split(" | ")[1:3] == ["76.0", "+5.0 %"] and "| – |" in lines[4]     # trailer absent


def test_dead_camera_bound_is_share_times_no_2d_loss():
    note = _share_note(_rows(0.8, 0.6, 0.76), {"dead_camera": 0.25})
    assert "25.0 % of the GT boxes" in note and "loss 4.00 AMOTA points" in note and "= 5.00" in note


def test_camera_share_of_the_gt_boxes():
    from bags_data import dataset
    d = dataset()
    shares = {c: camera_share(d.root, "v1.0-trainval", "val", c) for c in ("CAM_FRONT", "CAM_BACK")}
    assert 0.1 < shares["CAM_FRONT"] < 0.5 and 0.05 < shares["CAM_BACK"] < 0.5


def test_plot_of_amota_against_extrinsic_error(tmp_path):
    import json

    from fusion_poly_ros.bags.robustness import plot_extrinsic_curves
    for name, a in (("a", 0.8), ("b", 0.7)):
        rows = [{"name": r.condition.name, "amota": r.amota, "faults": vars(r.condition.faults)}
                for r in _rows(a, a - 0.2, a - 0.02, a - 0.01, a - 0.05, a - 0.1)]
        (tmp_path / f"{name}.json").write_text(json.dumps(rows))
    plot_extrinsic_curves([("before", tmp_path / "a.json"), ("after", tmp_path / "b.json")], tmp_path / "p.png")
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


class _Eval:
    def __init__(self, amota, per_class):
        self.overall = {"amota": amota}
        self.per_class = {k: {"amota": v} for k, v in per_class.items()}


def test_a_miscalibrated_row_over_several_fault_seeds_is_their_mean():
    from fusion_poly_ros.bags.robustness import _row
    c = {c.name: c for c in conditions()}
    row = _row(c["extrinsic_3deg"], [(0, _Eval(0.80, {"car": 0.9, "bus": math.nan})),
                                     (1, _Eval(0.70, {"car": 0.7, "bus": 0.5}))])
    assert row.amota == pytest.approx(0.75) and row.seed_amota == {0: 0.80, 1: 0.70}
    assert row.per_class["car"] == pytest.approx(0.8) and row.per_class["bus"] == pytest.approx(0.5)
    assert math.isnan(row.per_class["truck"])                               # absent from every run
    assert _row(c["nominal"], [(0, _Eval(0.9, {}))]).seed_amota == {}       # no draw, no seeds


def test_several_fault_seeds_add_a_loss_column_and_a_directory_per_seed(tmp_path):
    from fusion_poly_ros.bags.robustness import _run_dir
    rows = _rows(0.8, 0.6)
    three = conditions()[4]
    rows.append(RobustnessRow(three, 0.76, rows[0].per_class, {0: 0.78, 3: 0.74}))
    lines = markdown_table(rows).splitlines()
    assert lines[0].endswith("| loss per fault seed |")
    assert lines[2].endswith("| – |") and lines[4].endswith("| 0: +2.5 %, 3: +7.5 % |")
    assert "loss per fault seed" not in markdown_table(rows[:2])
    assert _run_dir(tmp_path, three, 3, (0, 3)) == tmp_path / "extrinsic_3deg" / "seed3"
    assert _run_dir(tmp_path, three, 0, (0,)) == tmp_path / "extrinsic_3deg"
    assert _run_dir(tmp_path, rows[0].condition, 0, (0, 3)) == tmp_path / "nominal"


def test_plot_draws_the_range_over_fault_seeds(tmp_path):
    import json

    from fusion_poly_ros.bags.robustness import plot_extrinsic_curves
    rows = [{"name": r.condition.name, "amota": r.amota, "faults": vars(r.condition.faults),
             "seed_amota": {"0": r.amota + 0.01, "1": r.amota - 0.01} if r.condition.faults.miscalibrated else None}
            for r in _rows(0.8, 0.6, 0.78, 0.79, 0.75, 0.7)]
    (tmp_path / "r.json").write_text(json.dumps(rows))
    plot_extrinsic_curves([("seeds", tmp_path / "r.json")], tmp_path / "p.png")
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "one.json").write_text(json.dumps([dict(r, seed_amota=None) for r in rows]))
    plot_extrinsic_curves([("seeds", tmp_path / "one.json")], tmp_path / "one.png")
    assert (tmp_path / "one.png").read_bytes() != (tmp_path / "p.png").read_bytes()     # the range bars
