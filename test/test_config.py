"""Tracker configuration: the shipped file, its reference numbers, and clear errors for bad files."""
import copy
from dataclasses import fields

import numpy as np
import pytest
import yaml

from fusion_poly_ros.core.config import (SECTIONS, ClassParams, ConfigError, OfficialSettings, Switches,
                                         default_config, default_config_path, from_dict, load_config)
from fusion_poly_ros.core.types import CLASS_INDEX, CLASSES


@pytest.fixture(scope="module")
def raw() -> dict:
    return yaml.safe_load(default_config_path().read_text())


def _bad(raw: dict, edit) -> str:
    r = copy.deepcopy(raw)
    edit(r)
    with pytest.raises(ConfigError) as info:
        from_dict(r, "test.yaml")
    return str(info.value)


def test_shipped_config_loads_with_reference_numbers():
    cfg = default_config()
    p = cfg.classes
    car, ped, bus, trailer = (CLASS_INDEX[c] for c in ("car", "pedestrian", "bus", "trailer"))
    # reference §12.2 (car)
    assert (p.sigma_sync[car], p.sigma_async[car], p.alpha[car], p.beta[car], p.theta_del[car]) == (
        0.45, 0.8, 0.7, 0.45, 0.07)
    assert (p.theta_fm[car], p.theta_sm[car], p.theta_tm[car], p.theta_async[car]) == (1.1, 1.5, 0.1, 0.1)
    assert (p.sf_thre_3d[car], p.nms_scale[car], p.fusion_thre[car]) == (0.2, 0.8, 0.6)
    assert p.motion_model[car] == "CTRV" and p.nms_metric[car] == "iou_bev" and p.metric[car] == "agiou_3d"
    # pedestrian, bus, trailer
    assert (p.fusion_thre[ped], p.theta_fm[ped], p.theta_async[ped], p.theta_del[ped]) == (0.1, 0.9, 0.8, 0.15)
    assert p.metric[bus] == "agiou_bev" and p.sigma_async[bus] == 1.0
    assert p.motion_model[trailer] == "CV" and p.sf_thre_3d[trailer] == 0.0 and p.beta[trailer] == 0.05
    np.testing.assert_array_equal(p.sigma_sync, [0.1, 0.7, 0.45, 0.7, 0.75, 0.65, 0.2])
    np.testing.assert_array_equal(p.theta_tm, [0.5, 0.9, 0.1, 0.3, 0.3, 0.1, 0.2])
    np.testing.assert_array_equal(p.max_age, [100] * 7)
    assert p.max_age.dtype == np.int64 and p.alpha.dtype == np.float64
    assert p.motion_model == ("BICYCLE", "CTRV", "CTRV", "BICYCLE", "CTRV", "CV", "CTRV")
    assert cfg.association.center_gate == 3.0 and cfg.association.nms_gate == 5.0
    assert cfg.switches == Switches(use_async=True, facm=True, fate=True, gaam=True, coverage=True)
    assert (cfg.gaam.max_nfev, cfg.gaam.prior_sigma_position, cfg.gaam.prior_sigma_size) == (40, 2.0, 0.2)
    assert cfg.camera_health.enabled is True
    assert cfg.fate.camera_motion_update is True and cfg.timing.q_reference_dt == 0.5
    assert cfg.official == OfficialSettings(fixed_dt=False, sync_covariance=False, tick_records=False,
                                            raw_birth_score=False, integer_pixels=False)
    assert load_config(default_config_path()).classes.alpha.tolist() == p.alpha.tolist()


def test_unknown_keys_are_errors_naming_the_key(raw):
    assert "bogus" in _bad(raw, lambda r: r.update(bogus=1))
    assert "switches.turbo" in _bad(raw, lambda r: r["switches"].update(turbo=True))
    assert "classes.car.speed" in _bad(raw, lambda r: r["classes"]["car"].update(speed=1.0))
    assert "classes.boat" in _bad(raw, lambda r: r["classes"].update(boat=r["classes"]["car"]))


def test_missing_classes_sections_and_keys(raw):
    assert "classes.truck" in _bad(raw, lambda r: r["classes"].pop("truck"))
    assert "'gaam'" in _bad(raw, lambda r: r.pop("gaam"))
    assert "timing.max_dt" in _bad(raw, lambda r: r["timing"].pop("max_dt"))
    assert "classes.car.alpha" in _bad(raw, lambda r: r["classes"]["car"].pop("alpha"))
    assert "classes" in _bad(raw, lambda r: r.pop("classes"))


def test_wrong_types_are_errors_naming_the_key(raw):
    msg = _bad(raw, lambda r: r["classes"]["car"].update(theta_fm="high"))
    assert "classes.car.theta_fm" in msg and "test.yaml" in msg
    assert "switches.facm" in _bad(raw, lambda r: r["switches"].update(facm="yes"))
    assert "baseline.max_age" in _bad(raw, lambda r: r["baseline"].update(max_age=6.5))
    assert "classes.bus.max_age" in _bad(raw, lambda r: r["classes"]["bus"].update(max_age=True))
    assert "classes.car.alpha" in _bad(raw, lambda r: r["classes"]["car"].update(alpha=float("nan")))
    assert "official_compat' (now the section 'official')" in _bad(raw, lambda r: r.update(official_compat=True))
    assert "classes.car" in _bad(raw, lambda r: r["classes"].update(car=[1, 2]))
    moved = _bad(raw, lambda r: r["gaam"].update(integer_projection=True))
    assert "'gaam.integer_projection' is now 'official.integer_pixels'" in moved and "test.yaml" in moved
    # integers are accepted where a number is expected
    r = copy.deepcopy(raw)
    r["classes"]["car"]["theta_fm"] = 1
    assert from_dict(r).classes.theta_fm[CLASS_INDEX["car"]] == 1.0


def test_bad_choices_are_errors_naming_the_key(raw):
    assert "gaam.solver" in _bad(raw, lambda r: r["gaam"].update(solver="adam"))
    assert "gaam.state" in _bad(raw, lambda r: r["gaam"].update(state="xy"))
    assert "classes.pedestrian.motion_model" in _bad(
        raw, lambda r: r["classes"]["pedestrian"].update(motion_model="UKF"))
    assert "classes.car.metric" in _bad(raw, lambda r: r["classes"]["car"].update(metric="iou_bev"))
    assert "classes.car.nms_metric" in _bad(raw, lambda r: r["classes"]["car"].update(nms_metric="giou"))


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("classes: [unclosed\n")
    with pytest.raises(ConfigError, match="bad.yaml"):
        load_config(bad)
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.raises(ConfigError, match="top level"):
        load_config(empty)


def test_with_switches_returns_a_changed_copy():
    cfg = default_config()
    off = cfg.with_switches(facm=False, gaam=False)
    assert off.switches == Switches(use_async=True, facm=False, fate=True, gaam=False, coverage=True)
    assert cfg.switches.facm is True and cfg.raw["switches"]["facm"] is True   # original untouched
    np.testing.assert_array_equal(off.classes.alpha, cfg.classes.alpha)
    assert off.source == cfg.source
    with pytest.raises(ConfigError, match="switches.warp"):
        cfg.with_switches(warp=True)
    with pytest.raises(ConfigError, match="switches.fate"):
        cfg.with_switches(fate="no")


def test_every_class_is_present_in_class_order():
    p = default_config().classes
    for key in ("alpha", "theta_fm", "sigma_sync", "max_age"):
        assert len(getattr(p, key)) == len(CLASSES)


def test_config_is_frozen_and_raw_round_trips(raw):
    cfg = default_config()
    with pytest.raises(AttributeError):
        cfg.timing.max_dt = 1.0
    with pytest.raises(ValueError):
        cfg.classes.alpha[0] = 0.1                         # per-class arrays are read-only
    again = from_dict(cfg.raw)
    assert again.raw == cfg.raw == raw                     # the dataclasses hold every value of the file
    edited = cfg.raw
    edited["timing"]["max_dt"] = 3.0
    assert cfg.timing.max_dt == 2.0                        # raw is a new dict every time


# ------------------------------------------------------------------ ranges

def _keys():
    """(path, spec) of every value of the file: section keys and one class's keys."""
    out = []
    for name, section in SECTIONS.items():
        out += [((name, f.name), f.metadata["spec"]) for f in fields(section)]
    out += [(("classes", "bicycle", f.name), f.metadata["spec"]) for f in fields(ClassParams)]
    return [pytest.param(path, spec, id=".".join(path)) for path, spec in out]


def _outside(spec) -> list:
    """Values just outside the spec: below and above a numeric range, an unknown choice, a non-bool."""
    if spec is None or spec.kind is bool:
        return [1]
    if spec.choices:
        return ["nonsense"]
    low = spec.low if spec.above else spec.low - (1 if spec.kind is int else 1e-9)
    high = spec.high + 1 if spec.kind is int else spec.high * (1 + 1e-9) + 1e-9
    return [spec.kind(low), spec.kind(high)]


def _set(raw: dict, path: tuple, value):
    body = raw
    for key in path[:-1]:
        body = body[key]
    body[path[-1]] = value


@pytest.mark.parametrize("path,spec", _keys())
def test_every_value_out_of_range_is_an_error_naming_key_and_range(raw, path, spec):
    key = ".".join(path)
    if spec is not None and spec.kind in (int, float):
        assert spec.low is not None and spec.high is not None, f"{key} has no range"
    for value in _outside(spec):
        msg = _bad(raw, lambda r: _set(r, path, value))
        assert key in msg and "test.yaml" in msg, msg
        if spec is not None and spec.kind in (int, float):
            assert f"{key} = {value!r} is outside {spec.range_text()}" in msg


@pytest.mark.parametrize("path,value,message", [
    (("timing", "q_reference_dt"), 0, "timing.q_reference_dt = 0.0 is outside (0, 10]"),
    (("classes", "bicycle", "alpha"), 5.0, "classes.bicycle.alpha = 5.0 is outside [0, 1]"),
    (("classes", "car", "theta_fm"), -0.1, "classes.car.theta_fm = -0.1 is outside [0, 2]"),
    (("timing", "max_dt"), -1.0, "timing.max_dt = -1.0 is outside (0, 60]"),
    (("gaam", "max_nfev"), -5, "gaam.max_nfev = -5 is outside [1, 10000]"),
    (("fate", "gamma"), 0.5, "fate.gamma = 0.5 is outside [1, 1e+15]"),
    (("classes", "truck", "max_age"), 0, "classes.truck.max_age = 0 is outside [1, 10000]"),
])
def test_values_reported_in_the_issue_are_rejected(raw, path, value, message):
    assert message in _bad(raw, lambda r: _set(r, path, value))


def test_range_bounds_are_inclusive_except_where_open(raw):
    r = copy.deepcopy(raw)
    r["classes"]["car"].update(alpha=0, beta=1, theta_fm=2, sf_thre_3d=0.0)
    r["gaam"].update(max_nfev=1, max_shift=0)
    r["timing"]["q_reference_dt"] = 1e-3
    cfg = from_dict(r)
    car = CLASS_INDEX["car"]
    assert (cfg.classes.alpha[car], cfg.classes.beta[car], cfg.classes.theta_fm[car]) == (0.0, 1.0, 2.0)
    assert cfg.gaam.max_nfev == 1 and cfg.timing.q_reference_dt == 1e-3
