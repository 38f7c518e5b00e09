"""Tracker configuration: frozen dataclasses filled from YAML by a strict loader.

config/nuscenes.yaml is the only source of values: the dataclasses below have no defaults. Each field
declares its kind and its allowed range (or choices); the loader turns an unknown key, a missing key or
class, a wrong type or a value out of range into a ConfigError naming the key (and the range).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .types import CLASSES

# libyaml's parser where PyYAML has it (the same documents, ~10x faster: a node start parses the config)
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

MOTION_MODELS = ("CV", "CA", "CTRV", "CTRA", "BICYCLE")


class ConfigError(ValueError):
    """A configuration file that cannot be used, with the offending key in the message."""


@dataclass(frozen=True)
class Spec:
    """What one config value may be: its kind, and a closed range (open at the bottom if `above`) or choices."""

    kind: type
    low: float | None = None
    high: float | None = None
    above: bool = False
    choices: tuple[str, ...] = ()

    def range_text(self) -> str:
        return f"{'(' if self.above else '['}{self.low:g}, {self.high:g}]"

    def _above_low(self, value: float) -> bool:
        return value > self.low if self.above else value >= self.low

    def check(self, value: Any, where: str) -> Any:
        """The value coerced to the kind; ConfigError naming `where` if it is of the wrong kind or out of range."""
        value = _coerce(value, self.kind, where)
        if self.choices and value not in self.choices:
            raise ConfigError(f"{where} must be one of {self.choices}, got {value!r}")
        if self.low is not None and not (self._above_low(value) and value <= self.high):
            raise ConfigError(f"{where} = {value!r} is outside {self.range_text()}")
        return value


def _flag() -> Any:
    return field(metadata={"spec": Spec(bool)})


def _number(low: float, high: float, above: bool = False) -> Any:
    """A finite number in [low, high] ((low, high] if `above`)."""
    return field(metadata={"spec": Spec(float, low, high, above)})


def _count(low: int, high: int) -> Any:
    return field(metadata={"spec": Spec(int, low, high)})


def _choice(*options: str) -> Any:
    return field(metadata={"spec": Spec(str, choices=options)})


@dataclass(frozen=True)
class OfficialSettings:
    """Behaviours of the official code that our default replaces (each off in nuscenes.yaml, on in official.yaml;
    docs/official_profile.md has the measured effect of each)."""

    fixed_dt: bool = _flag()           # dt = timing.compat_dt_async (compat_dt_sync at 2 Hz), not the stamps
    sync_covariance: bool = _flag()    # P grows only at sync ticks, by the unscaled Q; else every tick, Q dt / 0.5 s
    tick_records: bool = _flag()       # lifecycle: an async tick is one mid frame, a sync tick none (not rate
                                       # invariant); else each tick weighs the time it stands for (fate.py)
    raw_birth_score: bool = _flag()    # a new track reports its raw 3D score; else the fused score (paper Eq. 4)
    integer_pixels: bool = _flag()     # every projected box (3D-2D fusion, stage 3, async matching, coverage,
                                       # GAAM) truncated to whole pixels; else continuous projections


@dataclass(frozen=True)
class Switches:
    """The paper's ablation switches (Exp0..Exp7)."""

    use_async: bool = _flag()
    facm: bool = _flag()
    fate: bool = _flag()
    gaam: bool = _flag()
    coverage: bool = _flag()     # uncovered boxes judged as LiDAR-only (*_uncovered); off = the official rule


@dataclass(frozen=True)
class Timing:
    q_reference_dt: float = _number(0, 10, above=True)    # s
    async_reference_dt: float = _number(0, 10, above=True)   # s: the official mid-frame step (fate.py)
    max_dt: float = _number(0, 60, above=True)            # s
    compat_dt_async: float = _number(0, 10, above=True)   # s
    compat_dt_sync: float = _number(0, 10, above=True)    # s


@dataclass(frozen=True)
class GaamSettings:
    """GAAM: solver, optimised state, budget, acceptance bounds and the Gaussian prior."""

    state: str = _choice("xyz", "full")
    max_nfev: int = _count(1, 10000)
    max_shift: float = _number(0, 100)                    # m
    max_rel_size_change: float = _number(0, 1)
    prior_sigma_position: float = _number(0, 1000, above=True)   # m
    prior_sigma_size: float = _number(0, 100, above=True)        # relative
    prior_sigma_yaw: float = _number(0, 10, above=True)          # rad
    solver: str = _choice("lm", "trf")


@dataclass(frozen=True)
class Association:
    center_gate: float = _number(0, 100, above=True)      # m
    nms_gate: float = _number(0, 100, above=True)         # m
    camera_time_shift: bool = _flag()


@dataclass(frozen=True)
class Fate:
    camera_motion_update: bool = _flag()
    camera_update_verified: bool = _flag()                       # only cameras whose pairs back their extrinsic
    gamma: float = _number(1, 1e15)
    camera_pixel_std: float = _number(0, 1000, above=True)       # px
    camera_gate_probability: float = _number(0, 1, above=True)
    camera_match_limit: float = _number(0, 1)                    # on 1 - IoU2D, the update's own async matches
    punish_num: int = _count(0, 1000)


@dataclass(frozen=True)
class Baseline:
    """The count-based lifecycle of Poly-MOT, used when switches.fate is false."""

    max_age: int = _count(1, 10000)
    min_hit: int = _count(1, 1000)


@dataclass(frozen=True)
class HealthSettings:
    """Camera health: pairs kept, matching (coarse offset vote, IoU), fit acceptance and exclusion thresholds."""

    enabled: bool = _flag()
    window: int = _count(1, 100000)                       # pairs kept per camera
    min_pairs: int = _count(3, 100000)                    # pairs before a correction is fitted
    min_score: float = _number(0, 1)                      # tracks used: LiDAR-updated, at least this score
    match_iou: float = _number(0, 1, above=True)
    search_px: float = _number(0, 10000, above=True)      # coarse offset search range per axis
    bin_px: float = _number(0, 1000, above=True)          # coarse offset vote bin
    min_tracks: int = _count(1, 100000)                   # distinct tracks among the pairs before fit or exclusion
    noise_px: float = _number(0, 1000, above=True)        # pair noise model: noise_px + noise_rel * box size (px)
    noise_rel: float = _number(0, 10)
    fit_sigma: float = _number(0, 1000, above=True)       # median normalised residual under which a fit is applied
    fit_margin: float = _number(0, 1)                     # ... if at most (1 - margin) times the stated extrinsic's
    exclude_sigma: float = _number(0, 10000, above=True)  # median normalised residual above which it is excluded
    min_match_rate: float = _number(0, 1)
    rate_ticks: int = _count(1, 10000)
    interval: float = _number(0, 60)                      # seconds between two observations of one camera
    min_correction_deg: float = _number(0, 90)
    fit_excluded: bool = _flag()                          # an excluded camera takes any fit explaining its pairs
    border_pairs: bool = _flag()                          # boxes cut by the image border pair through uncut edges
    max_correction_deg: float = _number(0, 90)


@dataclass(frozen=True, eq=False)
class ClassParams:
    """Per-class parameters indexed by class id: read-only arrays (int64 or float64), strings as tuples."""

    motion_model: tuple[str, ...] = _choice(*MOTION_MODELS)
    sf_thre_3d: np.ndarray = _number(0, 1)
    nms_metric: tuple[str, ...] = _choice("agiou_bev", "iou_bev")
    nms_thre: np.ndarray = _number(0, 1)
    nms_scale: np.ndarray = _number(0, 10, above=True)
    fusion_thre: np.ndarray = _number(0, 1)               # limit on 1 - IoU2D
    metric: tuple[str, ...] = _choice("agiou_3d", "agiou_bev")
    theta_fm: np.ndarray = _number(0, 2)                  # limits on 1 - A-gIoU
    theta_sm: np.ndarray = _number(0, 2)
    theta_tm: np.ndarray = _number(0, 1)                  # limits on 1 - IoU2D
    theta_async: np.ndarray = _number(0, 1)
    sigma_sync: np.ndarray = _number(0, 1)
    sigma_async: np.ndarray = _number(0, 1)
    alpha: np.ndarray = _number(0, 1)
    beta: np.ndarray = _number(0, 1)
    theta_del: np.ndarray = _number(0, 1)
    max_age: np.ndarray = _count(1, 10000)
    min_hit: np.ndarray = _count(1, 1000)
    score_decay: np.ndarray = _number(0, 1)
    camera_rel_std: np.ndarray = _number(0, 10)           # image-plane update: bound std per px of box extent
    sf_thre_3d_uncovered: np.ndarray = _number(0, 1)      # where no delivering camera covers the box
    sigma_sync_uncovered: np.ndarray = _number(0, 1)
    theta_del_uncovered: np.ndarray = _number(0, 1)
    score_scale_uncovered: np.ndarray = _number(0, 1)     # reported score of an uncovered track, relative


# keys that moved: old 'section.key' -> new 'section.key' (the old one is refused with the new name)
RENAMED: dict[str, str] = {"gaam.integer_projection": "official.integer_pixels"}

SECTIONS: dict[str, type] = {"official": OfficialSettings, "switches": Switches, "timing": Timing, "gaam": GaamSettings,
                             "association": Association, "fate": Fate, "baseline": Baseline,
                             "camera_health": HealthSettings}


@dataclass(frozen=True, eq=False)
class TrackerConfig:
    """The whole tracker configuration; `source` names the file it came from (for messages)."""

    official: OfficialSettings
    switches: Switches
    timing: Timing
    gaam: GaamSettings
    association: Association
    fate: Fate
    baseline: Baseline
    camera_health: HealthSettings
    classes: ClassParams
    source: str = "<dict>"

    @property
    def raw(self) -> dict:
        """A new plain dict in the YAML layout (edit it and pass it to `from_dict` for a variant)."""
        out: dict[str, Any] = {name: asdict(getattr(self, name)) for name in SECTIONS}
        p = self.classes
        out["classes"] = {cls: {f.name: _plain(getattr(p, f.name)[i]) for f in fields(ClassParams)}
                          for i, cls in enumerate(CLASSES)}
        return out

    def with_switches(self, **switches: bool) -> "TrackerConfig":
        """A copy with some ablation switches changed (validated like a file)."""
        raw = self.raw
        raw["switches"].update(switches)
        return from_dict(raw, self.source)


def _plain(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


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
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    return value


def _mapping(body: Any, known: list[str], name: str, source: str, what: str = "key") -> dict:
    """`body` checked to be a mapping holding exactly the `known` keys."""
    if not isinstance(body, dict):
        raise ConfigError(f"{source}: {name} must be a mapping")
    unknown = sorted(set(body) - set(known), key=str)
    if unknown:
        raise ConfigError(f"{source}: unknown {what} '{name}.{unknown[0]}' (known: {', '.join(known)})")
    missing = [k for k in known if k not in body]
    if missing:
        raise ConfigError(f"{source}: missing {what} '{name}.{missing[0]}'")
    return body


def _section(raw: dict, name: str, source: str) -> Any:
    if not isinstance(raw.get(name), dict):
        raise ConfigError(f"{source}: missing section '{name}'")
    kind = SECTIONS[name]
    for key in raw[name]:
        new = RENAMED.get(f"{name}.{key}")
        if new:
            raise ConfigError(f"{source}: '{name}.{key}' is now '{new}' (it governs every projection, not only GAAM)")
    body = _mapping(raw[name], [f.name for f in fields(kind)], name, source)
    return kind(**{f.name: f.metadata["spec"].check(body[f.name], f"{source}: {name}.{f.name}")
                   for f in fields(kind)})


def _classes(raw: dict, source: str) -> ClassParams:
    if not isinstance(raw.get("classes"), dict):
        raise ConfigError(f"{source}: missing section 'classes'")
    body = _mapping(raw["classes"], list(CLASSES), "classes", source, what="class")
    keys = [f.name for f in fields(ClassParams)]
    values: dict[str, list] = {k: [] for k in keys}
    for cls in CLASSES:
        entry = _mapping(body[cls], keys, f"classes.{cls}", source)
        for f in fields(ClassParams):
            values[f.name].append(f.metadata["spec"].check(entry[f.name], f"{source}: classes.{cls}.{f.name}"))
    return ClassParams(**{f.name: _column(values[f.name], f.metadata["spec"].kind) for f in fields(ClassParams)})


def _column(values: list, kind: type) -> Any:
    if kind is str:
        return tuple(values)
    array = np.asarray(values, dtype=np.int64 if kind is int else np.float64)
    array.flags.writeable = False
    return array


def from_dict(raw: dict, source: str = "<dict>") -> TrackerConfig:
    """Validate a parsed config; unknown keys, missing keys or classes and values out of range are errors."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: the top level must be a mapping")
    top = {"classes", *SECTIONS}
    unknown = sorted(set(raw) - top, key=str)
    if unknown:
        hint = " (now the section 'official')" if unknown[0] == "official_compat" else ""
        raise ConfigError(f"{source}: unknown key '{unknown[0]}'{hint} (known: {', '.join(sorted(top))})")
    sections = {name: _section(raw, name, source) for name in SECTIONS}
    return TrackerConfig(classes=_classes(raw, source), source=source, **sections)


def load_config(path: str | Path) -> TrackerConfig:
    """Load and validate a tracker YAML file."""
    path = Path(path)
    try:
        raw = yaml.load(path.read_text(), Loader=_LOADER)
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
    """The shipped config/nuscenes.yaml."""
    return load_config(default_config_path())
