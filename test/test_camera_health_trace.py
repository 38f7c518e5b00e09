"""tools/camera_health_trace.py: camera health per observation against the truth of the fault draw."""
import importlib.util
from pathlib import Path

import numpy as np

from fusion_poly_ros.faults import SensorFaults

SPEC = importlib.util.spec_from_file_location("camera_health_trace", Path(__file__).resolve().parents[1] / "tools" /
                                              "camera_health_trace.py")
cht = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(cht)


def _bag():
    from bags_data import dataset
    return sorted(Path(dataset().bags).iterdir())[0]


def test_before_any_correction_the_error_is_the_drawn_rotation():
    bag, faults = _bag(), SensorFaults(np.radians(3.0), 0.1)
    rows = cht.trace(bag, faults, 4)
    assert rows and all(len(r) for r in rows)
    first, checked = rows[0], 0
    for cam in first:
        drawn = np.degrees(np.linalg.norm(faults.extrinsic_error(4, bag.name, cam["camera"])[0]))
        if cam["state"] == "ok" and cam["fit"] == cam["err"]:       # nothing fitted or applied yet
            assert abs(cam["err"] - drawn) < 1e-6 and drawn > 0.1
            checked += 1
    assert checked >= 3
    assert {c["camera"] for c in first} <= {"CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT", "CAM_BACK",
                                           "CAM_BACK_LEFT", "CAM_BACK_RIGHT"}


def test_on_true_extrinsics_the_error_is_the_applied_correction_and_stays_small():
    rows = cht.trace(_bag(), SensorFaults(), 0)
    errs = np.array([c["err"] for r in rows for c in r])
    assert len(errs) and np.median(errs) == 0.0 and errs.max() < 1.0
    assert "err" in cht.format_row(1, rows[-1])
