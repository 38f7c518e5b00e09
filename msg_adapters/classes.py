"""Class id <-> name mapping used on the wire.

On the wire a class is an integer id into the *wire class list* (default: core CLASSES order, so wire id ==
core label). `set_class_names([...])` changes the wire list, e.g. to a detector's own order; decoders then map
wire ids to core labels by name, and names outside core CLASSES decode as "unknown_class" drops.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from fusion_poly_ros.core.types import CLASS_INDEX, CLASSES


class ClassMap:
    """Wire class list plus vectorised lookups wire id <-> core label."""

    def __init__(self, names: Sequence[str] = CLASSES) -> None:
        names = tuple(str(n) for n in names)
        if len(set(names)) != len(names):
            raise ValueError(f"class names must be unique, got {list(names)}")
        self.names = names
        self.wire_to_core = np.array([CLASS_INDEX.get(n, -1) for n in names], dtype=np.int64)
        self.core_to_wire = np.full(len(CLASSES), -1, dtype=np.int64)
        known = self.wire_to_core >= 0
        self.core_to_wire[self.wire_to_core[known]] = np.flatnonzero(known)

    def to_core(self, wire_ids: np.ndarray) -> np.ndarray:
        """Core labels for wire ids; -1 where the id is out of range or its name is not a core class."""
        ids = np.asarray(wire_ids, dtype=np.int64)
        ok = (ids >= 0) & (ids < len(self.names))
        out = np.full(ids.shape, -1, dtype=np.int64)
        out[ok] = self.wire_to_core[ids[ok]]
        return out

    def to_wire(self, labels: np.ndarray) -> np.ndarray:
        """Wire ids for core labels; raises ValueError for labels absent from the wire list."""
        labels = np.asarray(labels, dtype=np.int64)
        ok = (labels >= 0) & (labels < len(CLASSES))
        out = np.full(labels.shape, -1, dtype=np.int64)
        out[ok] = self.core_to_wire[labels[ok]]
        if (out < 0).any():
            bad = sorted(set(labels[out < 0].tolist()))
            raise ValueError(f"core labels {bad} have no id in the wire class list {list(self.names)}")
        return out

    def core_name(self, label: int) -> str:
        """Name of a core label ("unknown" if out of range)."""
        return CLASSES[label] if 0 <= label < len(CLASSES) else "unknown"

    def label_of_name(self, name: str) -> int:
        """Core label of a class name or a decimal wire id string; -1 if unknown."""
        if name in CLASS_INDEX:
            return CLASS_INDEX[name] if name in self.names else -1
        if name.strip().lstrip("-").isdigit():
            return int(self.to_core(np.array([int(name)]))[0])
        return -1


_DEFAULT = [ClassMap()]


def get_class_map() -> ClassMap:
    """The process-wide wire class map."""
    return _DEFAULT[0]


def set_class_names(names: Sequence[str]) -> ClassMap:
    """Set the process-wide wire class list (ids are positions in `names`)."""
    _DEFAULT[0] = ClassMap(names)
    return _DEFAULT[0]
