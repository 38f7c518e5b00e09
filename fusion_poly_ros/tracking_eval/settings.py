"""The devkit's `tracking_nips_2019` evaluation settings, as constants (numbers from the published config)."""
from __future__ import annotations

import copy

from fusion_poly_ros.core.types import CLASSES

CONFIG_NAME = "tracking_nips_2019"
CLASS_NAMES: tuple[str, ...] = tuple(sorted(CLASSES))        # the devkit evaluates classes in sorted order
CLASS_RANGE: dict[str, int] = {"car": 50, "truck": 50, "bus": 50, "trailer": 50,
                               "pedestrian": 40, "motorcycle": 40, "bicycle": 40}
DIST_TH_TP = 2.0               # metres, BEV centre distance; a pair at or beyond it is never matched
MIN_RECALL = 0.1
NUM_THRESHOLDS = 40
MAX_BOXES_PER_SAMPLE = 500
SAMPLE_PERIOD = 0.5            # seconds per keyframe, the unit of TID and LGD
BIKE_RACK = "static_object.bicycle_rack"
RACK_FILTERED = ("bicycle", "motorcycle")
METRIC_WORST: dict[str, float] = {
    "amota": 0.0, "amotp": 2.0, "recall": 0.0, "motar": 0.0, "mota": 0.0, "motp": 2.0, "mt": 0.0, "ml": -1.0,
    "faf": 500, "gt": -1, "tp": 0.0, "fp": -1.0, "fn": -1.0, "ids": -1.0, "frag": -1.0, "tid": 20, "lgd": 20,
}
# Metric names in the devkit's order; the per-threshold ones (no AMOTA/AMOTP) are what metrics_details holds.
AVERAGED = ("amota", "amotp")
TRACKING_METRICS = ("amota", "amotp", "recall", "motar", "gt", "mota", "motp", "mt", "ml", "faf", "tp", "fp",
                    "fn", "ids", "frag", "tid", "lgd")
PER_THRESHOLD = tuple(m for m in TRACKING_METRICS if m not in AVERAGED)
SUMMED = ("mt", "ml", "tp", "fp", "fn", "ids", "frag")        # summed over classes; the rest are averaged
AVERAGE_OF = {"amota": "motar", "amotp": "motp"}

_PRETTY = {c: c.capitalize() for c in CLASSES}
_COLOURS = {"bicycle": "C9", "bus": "C2", "car": "C0", "motorcycle": "C6", "pedestrian": "C5", "trailer": "C3",
            "truck": "C1"}


def config_dict() -> dict:
    """The serialised TrackingConfig, as the devkit writes it into metrics_summary.json['cfg']."""
    return copy.deepcopy({
        "tracking_names": list(CLASSES),
        "pretty_tracking_names": _PRETTY,
        "tracking_colors": _COLOURS,
        "class_range": CLASS_RANGE,
        "dist_fcn": "center_distance",
        "dist_th_tp": DIST_TH_TP,
        "min_recall": MIN_RECALL,
        "max_boxes_per_sample": MAX_BOXES_PER_SAMPLE,
        "metric_worst": METRIC_WORST,
        "num_thresholds": NUM_THRESHOLDS,
    })
