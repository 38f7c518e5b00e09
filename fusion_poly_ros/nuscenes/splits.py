"""Official nuScenes split scene lists, read from the installed devkit's source without importing it.

Importing `nuscenes` costs seconds (it pulls in matplotlib, OpenCV and the NuScenes class); the split lists
are plain list literals in `nuscenes/utils/splits.py`, so they are parsed with `ast` instead.
"""
from __future__ import annotations

import ast
import functools
import importlib.util
from pathlib import Path

from fusion_poly_ros.errors import UserError

SPLIT_VERSION = {
    "train": "trainval", "val": "trainval", "train_detect": "trainval", "train_track": "trainval",
    "mini_train": "mini", "mini_val": "mini", "test": "test",
}
_LITERALS = ("train_detect", "train_track", "val", "test", "mini_train", "mini_val")


@functools.lru_cache(maxsize=1)
def _split_lists() -> dict[str, tuple[str, ...]]:
    spec = importlib.util.find_spec("nuscenes")
    if spec is None or not spec.submodule_search_locations:
        raise UserError("the official nuScenes split lists need nuscenes-devkit (the 'eval' extra): "
                        "pip install -e '.[eval]'")
    source = Path(list(spec.submodule_search_locations)[0]) / "utils" / "splits.py"
    try:
        tree = ast.parse(source.read_text(encoding="utf-8"))
    except (OSError, SyntaxError) as exc:
        raise UserError(f"{source}: cannot read the nuScenes split lists ({exc})") from exc
    found: dict[str, tuple[str, ...]] = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            name = node.targets[0].id
            if name in _LITERALS:
                found[name] = tuple(ast.literal_eval(node.value))
    missing = [n for n in _LITERALS if n not in found]
    if missing:
        raise UserError(f"{source}: split lists {missing} not found (unsupported nuscenes-devkit version)")
    found["train"] = tuple(sorted(set(found["train_detect"] + found["train_track"])))
    return found


def split_scene_names(split: str, version: str) -> list[str]:
    """Scene names of an official split; the split must belong to the table version (as the devkit checks)."""
    if split not in SPLIT_VERSION:
        raise UserError(f"unknown nuScenes split {split!r}; expected one of {', '.join(SPLIT_VERSION)}")
    if not version.endswith(SPLIT_VERSION[split]):
        raise UserError(f"split {split!r} does not belong to version {version!r} "
                        f"(it needs a *{SPLIT_VERSION[split]} version)")
    return list(_split_lists()[split])
