"""The devkit as an oracle for the fast evaluator: GT loaded once, then any submission evaluated in memory."""
from __future__ import annotations

import contextlib
import io
import json
import warnings
from pathlib import Path

from fusion_poly_ros.tracking_eval.compare import details_differences, summary_differences  # noqa: F401


class DevkitOracle:
    """TrackingEval built once on a dataroot; `evaluate(results)` swaps in a new submission's tracks."""

    def __init__(self, dataroot: Path, version: str, split: str, base_submission: Path, out: Path) -> None:
        from nuscenes import NuScenes
        from nuscenes.eval.common.config import config_factory
        from nuscenes.eval.tracking.evaluate import TrackingEval
        self.split = split
        with _quiet():
            self.nusc = NuScenes(version=version, dataroot=str(dataroot), verbose=False)
            self.ev = TrackingEval(config_factory("tracking_nips_2019"), str(base_submission), split, str(out),
                                   version, str(dataroot), verbose=False)

    def evaluate(self, results: dict, jobs: int = 2) -> tuple[dict, dict]:
        """(metrics_summary, metrics_details) as the devkit computes them for `results` (the 'results' dict)."""
        from nuscenes.eval.common.data_classes import EvalBoxes
        from nuscenes.eval.common.loaders import add_center_dist, filter_eval_boxes
        from nuscenes.eval.tracking.data_classes import TrackingBox
        from nuscenes.eval.tracking.loaders import create_tracks

        from fusion_poly_ros.bags.evaluate import _evaluate
        with _quiet():
            boxes = EvalBoxes.deserialize(json.loads(json.dumps(results)), TrackingBox)
            boxes = add_center_dist(self.nusc, boxes)
            boxes = filter_eval_boxes(self.nusc, boxes, self.ev.cfg.class_range)
            self.ev.tracks_pred = create_tracks(boxes, self.nusc, self.split, gt=False)
            metrics, details = _evaluate(self.ev, jobs)
        return metrics.serialize(), details.serialize()


@contextlib.contextmanager
def _quiet():
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()), \
            warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield
