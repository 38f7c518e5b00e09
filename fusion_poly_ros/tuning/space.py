"""The search space of `fusion-poly tune`: named config parameters, per class where the parameter is per class.

A dimension is one value of the config: `bicycle.sf_thre_3d` (a per-class field, one dimension per named
class) or `fate.gamma` (a field of a section). Its range is given as NAME=LOW:HIGH or defaults to the strict
loader's range when that is at most [0, 2] (scores, probabilities, cost limits); it must lie inside the
loader's range, so every trial's config is valid.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, fields
from typing import Any, Mapping, Sequence

from fusion_poly_ros.core.config import SECTIONS, ClassParams, Spec, from_dict
from fusion_poly_ros.core.types import CLASSES
from fusion_poly_ros.errors import UserError

_CLASS_FIELDS = {f.name: f.metadata["spec"] for f in fields(ClassParams)}
_SECTION_FIELDS = {f"{s}.{f.name}": f.metadata["spec"] for s, kind in SECTIONS.items() for f in fields(kind)}


@dataclass(frozen=True)
class Dimension:
    """One tuned value: `cls.param` (per class) or `section.field`, its range and its value in the base config."""

    param: str
    cls: str | None
    low: float
    high: float
    integer: bool
    base: float

    @property
    def key(self) -> str:
        return f"{self.cls}.{self.param}" if self.cls else self.param

    def value(self, x: float) -> float | int:
        """x as the config holds it (rounded for integer fields)."""
        return int(round(x)) if self.integer else float(x)

    def grid(self, n: int) -> list[float | int]:
        """n values evenly spread over [low, high] (distinct integers for integer fields)."""
        if n == 1:
            return [self.value((self.low + self.high) / 2)]
        values = [self.value(float(f"{self.low + (self.high - self.low) * i / (n - 1):.12g}")) for i in range(n)]
        return list(dict.fromkeys(values))


def _spec(param: str) -> tuple[Spec, bool]:
    """(spec, per_class) of a tunable parameter name; UserError listing the names if unknown or not numeric."""
    spec, per_class = (_CLASS_FIELDS[param], True) if param in _CLASS_FIELDS else (_SECTION_FIELDS.get(param), False)
    if spec is None or spec.kind not in (int, float):
        numeric = sorted(k for k, s in {**_CLASS_FIELDS, **_SECTION_FIELDS}.items() if s.kind in (int, float))
        raise UserError(f"--param {param}: not a numeric config parameter; tunable: {', '.join(numeric)}")
    return spec, per_class


def _range(text: str | None, param: str, spec: Spec) -> tuple[float, float]:
    if text is None:
        if spec.high - spec.low > 2:
            raise UserError(f"--param {param}: give a range, e.g. {param}=LOW:HIGH (the loader allows "
                            f"{spec.range_text()})")
        return float(spec.low), float(spec.high)
    try:
        low, high = (float(v) for v in text.split(":"))
    except ValueError:
        raise UserError(f"--param {param}={text}: expected LOW:HIGH, e.g. {param}=0.1:0.9") from None
    inside = (low > spec.low if spec.above else low >= spec.low) and high <= spec.high
    if not (low < high and inside):
        raise UserError(f"--param {param}={text}: need LOW < HIGH inside the loader's range {spec.range_text()}")
    return low, high


def parse_space(params: Sequence[str], classes: Sequence[str] | None, base: Mapping[str, Any]) -> list[Dimension]:
    """Dimensions from `--param NAME[=LOW:HIGH]` options; per-class parameters get one per class of `classes`
    (all classes when None). `base` is the base config's raw dict (for the shipped values)."""
    if not params:
        raise UserError("name at least one --param to tune")
    chosen = list(CLASSES) if not classes else list(classes)
    unknown = [c for c in chosen if c not in CLASSES]
    if unknown:
        raise UserError(f"--classes {unknown[0]}: not a tracking class ({', '.join(CLASSES)})")
    dims: list[Dimension] = []
    for text in params:
        param, _, rng = text.partition("=")
        spec, per_class = _spec(param)
        low, high = _range(rng or None, param, spec)
        integer = spec.kind is int
        for cls in (chosen if per_class else [None]):
            shipped = base["classes"][cls][param] if cls else base[param.split(".")[0]][param.split(".")[1]]
            dims.append(Dimension(param, cls, low, high, integer, shipped))
    keys = [d.key for d in dims]
    if len(set(keys)) != len(keys):
        raise UserError(f"--param: {next(k for k in keys if keys.count(k) > 1)} named twice")
    return dims


def apply(base: Mapping[str, Any], dims: Sequence[Dimension], values: Mapping[str, float]) -> dict:
    """A copy of the raw config `base` with each dimension set to values[dim.key] (validated by the loader)."""
    raw = copy.deepcopy(dict(base))
    for d in dims:
        if d.cls:
            raw["classes"][d.cls][d.param] = d.value(values[d.key])
        else:
            section, name = d.param.split(".")
            raw[section][name] = d.value(values[d.key])
    from_dict(raw, "tuned config")
    return raw
