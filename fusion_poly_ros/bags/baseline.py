"""The 'every detection is its own track' reference submission (a lower bound for any tracker)."""
from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np

from fusion_poly_ros.core.types import Tracks, UpdateKind
from fusion_poly_ros.nuscenes.formats import load_detections_3d, tracking_records, write_submission


def detections_as_tracks(det3d_path: str | Path, sample_tokens: Iterable[str], out: str | Path) -> int:
    """Write a tracking submission where every 3D detection gets a fresh track id; returns the box count.

    Scores are the detection scores; every token of `sample_tokens` is present (empty if it has no detection).
    """
    by_sample = load_detections_3d(det3d_path).by_sample
    results, next_id = {}, 0
    for token in sample_tokens:
        dets = by_sample.get(token)
        n = 0 if dets is None else len(dets)
        if not n:
            results[token] = []
            continue
        ids = np.arange(next_id, next_id + n)
        next_id += n
        zeros = np.zeros(n, np.int64)
        tracks = Tracks(ids, dets.label, dets.score, dets.boxes, dets.velocity, zeros, zeros + 1,
                        np.full(n, UpdateKind.BIRTH, np.int8))
        results[token] = tracking_records(token, tracks)
    write_submission(out, results)
    return sum(len(v) for v in results.values())
