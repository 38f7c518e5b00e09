"""A two-scene synthetic dataset converted to bags, built once per test process (shared by test_bags_*.py)."""
from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from fusion_poly_ros.bags.convert import ConvertSummary, convert
from fusion_poly_ros.nuscenes.synth import DETECTIONS_2D, DETECTIONS_3D, VERSION, generate
from fusion_poly_ros.nuscenes.tables import NuScenesTables, load_tables

SCENES = 2
SEED = 11
SPLIT = "val"


@dataclass(frozen=True)
class Dataset:
    root: Path          # synthetic dataroot
    bags: Path          # directory of converted bags (with GT)
    det3d: Path
    det2d: Path
    tables: NuScenesTables
    summary: ConvertSummary


@functools.lru_cache(maxsize=None)
def dataset() -> Dataset:
    """Synth (2 scenes) -> convert --with-gt, in a temporary directory removed at exit."""
    tmp = Path(tempfile.mkdtemp(prefix="fusion_poly_bags_"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    root = tmp / "data"
    generate(root, scenes=SCENES, seed=SEED)
    summary = convert(root, VERSION, SPLIT, root / DETECTIONS_3D, root / DETECTIONS_2D, tmp / "bags",
                      with_gt=True, progress=False)
    tables = load_tables(root, VERSION, SPLIT, with_gt=True)
    return Dataset(root, tmp / "bags", root / DETECTIONS_3D, root / DETECTIONS_2D, tables, summary)
