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
        self._wire_to_core, self._core_to_wire = _padded(self.wire_to_core), _padded(self.core_to_wire)

    def to_core(self, wire_ids: np.ndarray) -> np.ndarray:
        """Core labels for wire ids; -1 where the id is out of range or its name is not a core class."""
        return _lookup(self._wire_to_core, wire_ids)

    def to_wire(self, labels: np.ndarray) -> np.ndarray:
        """Wire ids for core labels; raises ValueError for labels absent from the wire list."""
        out = _lookup(self._core_to_wire, labels)
        if out.size and out.min() < 0:
            labels = np.asarray(labels, dtype=np.int64)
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


def _padded(table: np.ndarray) -> np.ndarray:
    """`table` with a -1 before and after it, for _lookup."""
    return np.concatenate([[-1], table, [-1]]).astype(np.int64)


def _lookup(padded: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """padded[1:-1][ids] where ids index it, else -1 (any int64 ids)."""
    return padded.take(np.asarray(ids, dtype=np.int64) + 1, mode="clip")      # int64 max + 1 wraps: -1 too


_DEFAULT = [ClassMap()]


def get_class_map() -> ClassMap:
    """The process-wide wire class map."""
    return _DEFAULT[0]


def set_class_names(names: Sequence[str]) -> ClassMap:
    """Set the process-wide wire class list (ids are positions in `names`)."""
    _DEFAULT[0] = ClassMap(names)
    return _DEFAULT[0]
