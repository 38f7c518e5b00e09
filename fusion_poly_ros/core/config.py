"""Tracker configuration: YAML -> validated dataclass with per-class parameter arrays."""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import yaml

from .types import CLASSES

MOTION_MODELS = ("CV", "CA", "CTRV", "CTRA", "BICYCLE")
SECTIONS: dict[str, dict[str, type]] = {
    "switches": {"use_async": bool, "facm": bool, "fate": bool, "gaam": bool, "coverage": bool},
    "timing": {"q_reference_dt": float, "max_dt": float, "compat_dt_async": float, "compat_dt_sync": float},
    "gaam": {"state": str, "integer_projection": bool, "max_nfev": int, "max_shift": float,
             "max_rel_size_change": float, "prior_sigma_position": float,
             "prior_sigma_size": float, "prior_sigma_yaw": float, "solver": str},
    "association": {"center_gate": float, "nms_gate": float, "camera_time_shift": bool},
    "fate": {"gamma": float, "camera_center_std_px": float, "punish_num": int},
    "baseline": {"max_age": int, "min_hit": int},
    "camera_health": {"enabled": bool, "window": int, "min_pairs": int, "min_score": float, "match_iou": float,
                      "search_px": float, "bin_px": float, "fit_px": float, "exclude_px": float,
                      "min_match_rate": float, "rate_ticks": int, "min_correction_deg": float, "max_correction_deg": float},
}
CLASS_KEYS: dict[str, type] = {
    "motion_model": str, "sf_thre_3d": float, "nms_metric": str, "nms_thre": float, "nms_scale": float,
    "fusion_thre": float, "metric": str, "theta_fm": float, "theta_sm": float, "theta_tm": float,
    "theta_async": float, "sigma_sync": float, "sigma_async": float, "alpha": float, "beta": float,
    "theta_del": float, "max_age": int, "min_hit": int, "score_decay": float,
    "sf_thre_3d_uncovered": float, "sigma_sync_uncovered": float, "theta_del_uncovered": float,
}
CHOICES = {
    ("gaam", "state"): ("xyz", "full"),
    ("gaam", "solver"): ("lm", "trf"),
    ("class", "motion_model"): MOTION_MODELS,
    ("class", "nms_metric"): ("agiou_bev", "iou_bev"),
    ("class", "metric"): ("agiou_3d", "agiou_bev"),
}


class ConfigError(ValueError):
    """A configuration file that cannot be used, with the offending key in the message."""


class ClassParams(SimpleNamespace):
    """Per-class parameters: arrays indexed by class id (string ones as tuples)."""


@dataclass
class TrackerConfig:
    official_compat: bool
    switches: dict[str, Any]
    timing: dict[str, Any]
    gaam: dict[str, Any]
    association: dict[str, Any]
    fate: dict[str, Any]
    baseline: dict[str, Any]
    camera_health: dict[str, Any]
    classes: ClassParams
    source: str = "<dict>"
    raw: dict = field(default_factory=dict, repr=False)

    def with_switches(self, **switches: bool) -> "TrackerConfig":
        """A copy with some ablation switches changed."""
        raw = copy.deepcopy(self.raw)
        for key, value in switches.items():
            raw.setdefault("switches", {})[key] = value
        return from_dict(raw, self.source)


def _coerce(value: Any, kind: type, where: str) -> Any:
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    return value


def _section(raw: dict, name: str, source: str) -> dict:
    spec = SECTIONS[name]
    body = raw.get(name)
    if not isinstance(body, dict):
        raise ConfigError(f"{source}: missing section '{name}'")
    unknown = sorted(set(body) - set(spec))
    if unknown:
        raise ConfigError(f"{source}: unknown key '{name}.{unknown[0]}' (known: {', '.join(spec)})")
    out = {}
    for key, kind in spec.items():
        if key not in body:
            raise ConfigError(f"{source}: missing key '{name}.{key}'")
        out[key] = _coerce(body[key], kind, f"{source}: {name}.{key}")
        allowed = CHOICES.get((name, key))
        if allowed and out[key] not in allowed:
            raise ConfigError(f"{source}: {name}.{key} must be one of {allowed}, got {out[key]!r}")
    return out


def _classes(raw: dict, source: str) -> ClassParams:
    body = raw.get("classes")
    if not isinstance(body, dict):
        raise ConfigError(f"{source}: missing section 'classes'")
    unknown = sorted(set(body) - set(CLASSES))
    if unknown:
        raise ConfigError(f"{source}: unknown class 'classes.{unknown[0]}' (known: {', '.join(CLASSES)})")
    missing = [c for c in CLASSES if c not in body]
    if missing:
        raise ConfigError(f"{source}: missing class 'classes.{missing[0]}'")
    values: dict[str, list] = {k: [] for k in CLASS_KEYS}
    for cls in CLASSES:
        entry = body[cls]
        if not isinstance(entry, dict):
            raise ConfigError(f"{source}: classes.{cls} must be a mapping")
        extra = sorted(set(entry) - set(CLASS_KEYS))
        if extra:
            raise ConfigError(f"{source}: unknown key 'classes.{cls}.{extra[0]}'")
        for key, kind in CLASS_KEYS.items():
            if key not in entry:
                raise ConfigError(f"{source}: missing key 'classes.{cls}.{key}'")
            value = _coerce(entry[key], kind, f"{source}: classes.{cls}.{key}")
            allowed = CHOICES.get(("class", key))
            if allowed and value not in allowed:
                raise ConfigError(f"{source}: classes.{cls}.{key} must be one of {allowed}, got {value!r}")
            values[key].append(value)
    strings = {k: tuple(values.pop(k)) for k in ("motion_model", "nms_metric", "metric")}
    arrays = {k: np.asarray(v, dtype=np.int64 if CLASS_KEYS[k] is int else np.float64) for k, v in values.items()}
    return ClassParams(**arrays, **strings)


def from_dict(raw: dict, source: str = "<dict>") -> TrackerConfig:
    """Validate a parsed config; unknown keys and missing classes are errors."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: the top level must be a mapping")
    top = {"official_compat", "classes", *SECTIONS}
    unknown = sorted(set(raw) - top)
    if unknown:
        raise ConfigError(f"{source}: unknown key '{unknown[0]}' (known: {', '.join(sorted(top))})")
    compat = _coerce(raw.get("official_compat", False), bool, f"{source}: official_compat")
    sections = {name: _section(raw, name, source) for name in SECTIONS}
    return TrackerConfig(official_compat=compat, classes=_classes(raw, source), source=source,
                         raw=copy.deepcopy(raw), **sections)


def load_config(path: str | Path) -> TrackerConfig:
    """Load and validate a tracker YAML file."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read config {path}: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML: {exc}") from exc
    return from_dict(raw, str(path))


def default_config_path() -> Path:
    """config/nuscenes.yaml of the source tree or the installed share directory."""
    from ..paths import config_path
    return config_path("nuscenes.yaml")


def default_config() -> TrackerConfig:
    return load_config(default_config_path())
