"""The fast evaluator against the devkit as oracle: perturbed submissions, the tracker's own output, and units."""
from __future__ import annotations

import atexit
import functools
import json
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

from bags_data import SPLIT
from eval_oracle import DevkitOracle, details_differences, summary_differences

from fusion_poly_ros.bags.evaluate import DETAILS_JSON, ENGINES, SUMMARY_JSON
from fusion_poly_ros.cli import main
from fusion_poly_ros.core.types import CLASSES
from fusion_poly_ros.errors import UserError
from fusion_poly_ros.nuscenes import synth
from fusion_poly_ros.nuscenes.synth import VERSION
from fusion_poly_ros.nuscenes.tables import CATEGORY_TO_CLASS
from fusion_poly_ros.nuscenes.tables import load_tables as load_nuscenes_tables
from fusion_poly_ros.tracking_eval.data import load_tables
from fusion_poly_ros.tracking_eval.engine import evaluate_arrays
from fusion_poly_ros.tracking_eval.matching import Pairs, match_lanes
from fusion_poly_ros.tracking_eval.metrics import recall_thresholds
from fusion_poly_ros.tracking_eval.submission import validate_submission

META = {"use_camera": True, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False}

N_PERTURBED = 30
TINY_SCENES, TINY_KEYFRAMES = 1, 10       # a short scene keeps the devkit (the oracle) at seconds per submission


@functools.lru_cache(maxsize=None)
def tiny_root() -> Path:
    """A synthetic dataroot of one 10-keyframe scene (removed at exit)."""
    tmp = Path(tempfile.mkdtemp(prefix="fusion_poly_eval_"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(synth, "KEYFRAMES", (TINY_KEYFRAMES, TINY_KEYFRAMES))
        synth.generate(tmp / "data", scenes=TINY_SCENES, seed=5)
    return tmp / "data"


@functools.lru_cache(maxsize=None)
def _scene_samples() -> list[list[str]]:
    return [[kf.token for kf in s.keyframes] for s in load_nuscenes_tables(tiny_root(), VERSION, SPLIT).scenes]


@functools.lru_cache(maxsize=None)
def gt_submission() -> dict:
    """Every GT box of a tracking class as a prediction with its instance token as id and a per-track score."""
    root = tiny_root() / VERSION
    category = {c["token"]: c["name"] for c in json.loads((root / "category.json").read_text())}
    inst = {i["token"]: CATEGORY_TO_CLASS.get(category[i["category_token"]])
            for i in json.loads((root / "instance.json").read_text())}
    rng = np.random.default_rng(0)
    track_score = {}
    results = {t: [] for scene in _scene_samples() for t in scene}
    for a in json.loads((root / "sample_annotation.json").read_text()):
        name = inst[a["instance_token"]]
        if name is None or a["sample_token"] not in results:
            continue
        score = track_score.setdefault(a["instance_token"], float(rng.uniform(0.1, 1.0)))
        results[a["sample_token"]].append({
            "sample_token": a["sample_token"], "translation": a["translation"], "size": a["size"],
            "rotation": a["rotation"], "velocity": [0.0, 0.0], "tracking_id": a["instance_token"],
            "tracking_name": name, "tracking_score": score})
    return results


def perturb(base: dict, seed: int) -> dict:
    """Drop, jitter, swap / split identities, re-label, re-score and add false tracks, all at random strengths."""
    rng = np.random.default_rng(seed)
    p_drop, sigma = rng.uniform(0, 0.4), rng.choice([0.0, 0.05, 0.3, 0.8, 1.6])
    p_swap, p_split, p_flip = rng.uniform(0, 0.4), rng.uniform(0, 0.3), rng.uniform(0, 0.05)
    score_mode = seed % 3 if seed % 10 == 0 else 2     # mostly few distinct scores: fewer devkit passes
    out = {}
    for samples in _scene_samples():
        ids = sorted({b["tracking_id"] for t in samples for b in base[t]})
        rename = _identity_events(ids, len(samples), p_swap, p_split, rng)
        levels = {i: rng.uniform(0.05, 1.0) for i in ids}
        ghosts = _ghost_tracks(base, samples, rng)
        for k, token in enumerate(samples):
            boxes = []
            for b in base[token] + ghosts.get(token, []):
                if rng.random() < p_drop:
                    continue
                b = dict(b)
                tid = rename(b["tracking_id"], k)
                b["tracking_id"] = tid
                x, y, z = b["translation"]
                b["translation"] = [x + rng.normal(0, sigma), y + rng.normal(0, sigma), z]
                if rng.random() < p_flip:
                    b["tracking_name"] = CLASSES[rng.integers(len(CLASSES))]
                b["tracking_score"] = _score(score_mode, levels.get(b["tracking_id"], 0.3), rng)
                boxes.append(b)
            out[token] = boxes
    return out


def _identity_events(ids: list[str], n_frames: int, p_swap: float, p_split: float, rng):
    """A renaming (id, frame) -> id: some pairs swap identities from a frame on, some tracks get a new id."""
    events = []          # (from frame, mapping)
    for i in range(0, len(ids) - 1, 2):
        if rng.random() < p_swap:
            a, b = ids[i], ids[i + 1]
            events.append((int(rng.integers(1, n_frames)), {a: b, b: a}))
    for i in ids:
        if rng.random() < p_split:
            events.append((int(rng.integers(1, n_frames)), {i: i + "_split"}))

    def rename(tid: str, frame: int) -> str:
        for start, mapping in events:
            if frame >= start:
                tid = mapping.get(tid, tid)
        return tid
    return rename


def _ghost_tracks(base: dict, samples: list[str], rng) -> dict[str, list]:
    """False tracks: a GT box's copy offset 1-6 m, kept for a few frames under its own id."""
    ghosts: dict[str, list] = {}
    for g in range(int(rng.integers(0, 12))):
        k = int(rng.integers(len(samples)))
        if not base[samples[k]]:
            continue
        src = base[samples[k]][int(rng.integers(len(base[samples[k]])))]
        offset = rng.uniform(1.0, 6.0) * np.array([math.cos(a := rng.uniform(0, 2 * math.pi)), math.sin(a)])
        for j in range(k, min(len(samples), k + int(rng.integers(1, 8)))):
            b = dict(src, tracking_id=f"ghost{g}", sample_token=samples[j])
            b["translation"] = [src["translation"][0] + offset[0], src["translation"][1] + offset[1],
                                src["translation"][2]]
            ghosts.setdefault(samples[j], []).append(b)
    return ghosts


def _score(mode: int, level: float, rng) -> float:
    if mode == 0:                  # per-track level with noise
        return float(np.clip(level + rng.normal(0, 0.1), 0.01, 1.0))
    if mode == 1:                  # independent per box
        return float(rng.uniform(0.0, 1.0))
    return float(round(level * 3) / 3)         # few distinct values: repeated thresholds


@pytest.fixture(scope="module")
def oracle(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("oracle")
    base = tmp / "base.json"
    base.write_text(json.dumps({"meta": META, "results": gt_submission()}))
    return DevkitOracle(tiny_root(), VERSION, SPLIT, base, tmp / "devkit")


@pytest.fixture(scope="module")
def tables():
    return load_tables(tiny_root(), VERSION, SPLIT)


def _fast(tables, results: dict) -> tuple[dict, dict]:
    validate_submission({"meta": META, "results": results}, "submission", tables.frames.sample_tokens)
    return evaluate_arrays(tables, results)


@pytest.mark.parametrize("seed", range(N_PERTURBED))
def test_perturbed_submission_gives_the_devkit_numbers(seed, oracle, tables):
    results = perturb(gt_submission(), seed)
    devkit_summary, devkit_details = oracle.evaluate(results)
    summary, details = _fast(tables, results)
    assert summary_differences(devkit_summary, summary) == []
    assert details_differences(devkit_details, details) == []


def _pairs(rows):
    """Pairs from (frame, obj, hyp, dist, gt_order) rows, class car, score 1, several boxes per frame."""
    a = np.array(rows, dtype=np.float64)
    i = lambda k: a[:, k].astype(np.int64)   # noqa: E731
    return Pairs(i(0), i(1), i(2), a[:, 3], i(4), np.full(len(a), 2), np.ones(len(a)), a[:, 3], i(0),
                 np.full(len(a), 2), a[:, 3])


def _match(pairs, n_obj, n_hyp):
    many = np.full((int(pairs.frame.max()) + 1, 1), 2)
    return match_lanes(pairs, np.ones(len(pairs), dtype=np.int64), n_obj, n_hyp, many)


def test_matching_keeps_valid_previous_matches_then_assigns_and_counts_switches():
    pairs = _pairs([(0, 0, 0, 0.5, 0), (0, 0, 1, 1.0, 0), (0, 1, 1, 0.3, 1),      # optimal: o0-h0, o1-h1
                    (1, 0, 1, 0.1, 0), (1, 0, 0, 1.5, 0), (1, 1, 1, 0.2, 1),      # both keep their hypothesis
                    (2, 0, 1, 0.5, 0)])                                             # o0 takes h1: a switch
    m = _match(pairs, n_obj=2, n_hyp=2)
    got = sorted(zip(m.frame.tolist(), m.obj.tolist(), m.hyp.tolist(), m.switch.tolist()))
    assert got == [(0, 0, 0, False), (0, 1, 1, False), (1, 0, 0, False), (1, 1, 1, False), (2, 0, 1, True)]


def test_matching_prefers_more_matches_over_a_shorter_single_one():
    # o0-h0 is the shortest pair, but o0-h1 + o1-h0 matches both objects
    pairs = _pairs([(0, 0, 0, 0.1, 0), (0, 0, 1, 1.9, 0), (0, 1, 0, 1.9, 1)])
    m = _match(pairs, n_obj=2, n_hyp=2)
    assert sorted(zip(m.obj.tolist(), m.hyp.tolist())) == [(0, 1), (1, 0)]


def test_an_object_claims_its_previous_hypothesis_in_frame_order():
    # both objects were last matched to h0 (o1 took it over in frame 1); in frame 2 the first object in the frame keeps it
    pairs = _pairs([(0, 0, 0, 0.2, 0), (1, 1, 0, 0.2, 0), (2, 1, 0, 0.9, 0), (2, 0, 0, 0.1, 1)])
    m = _match(pairs, n_obj=2, n_hyp=1)
    assert list(zip(m.frame.tolist(), m.obj.tolist(), m.switch.tolist())) == [(0, 0, False), (1, 1, False),
                                                                              (2, 1, False)]


def test_recall_thresholds_interpolate_the_sorted_match_scores():
    thresholds, levels = recall_thresholds(np.array([0.2, 0.9, 0.5]), n_gt=4)
    assert levels[0] == 1.0 and levels[-1] == pytest.approx(0.1) and len(levels) == 40
    # recall 0.25 / 0.5 / 0.75 at scores 0.9 / 0.5 / 0.2; beyond 0.75 unachieved; below 0.25 the top score
    assert np.isnan(thresholds[levels > 0.75]).all()
    assert thresholds[levels <= 0.25] == pytest.approx(0.9)
    mid = np.flatnonzero((levels > 0.5) & (levels <= 0.75))[0]
    assert thresholds[mid] == pytest.approx(0.5 + (levels[mid] - 0.5) / 0.25 * (0.2 - 0.5))


def _box(**change):
    box = {"sample_token": "s", "translation": [1.0, 2.0, 0.5], "size": [2.0, 4.5, 1.6], "rotation": [1, 0, 0, 0],
           "velocity": [0.0, 0.0], "tracking_id": "1", "tracking_name": "car", "tracking_score": 0.5}
    box.update(change)
    return box


@pytest.mark.parametrize("results, where", [
    ({"s": [_box(tracking_name="tree")]}, r"results\['s'\]\[0\].tracking_name"),
    ({"s": [_box(translation=[1.0, float("nan"), 0.0])]}, r"results\['s'\]\[0\].translation"),
    ({"s": [_box(size=[1.0, 2.0])]}, r"results\['s'\]\[0\].size"),
    ({"s": [_box(tracking_score="high")]}, r"results\['s'\]\[0\].tracking_score"),
    ({"s": [_box(tracking_id=7)]}, r"results\['s'\]\[0\].tracking_id"),
    ({"s": [_box(), _box()]}, r"results\['s'\]\[1\].tracking_id: '1' used twice"),
    ({"s": [_box(tracking_id=str(i)) for i in range(501)]}, r"results\['s'\]: 501 boxes"),
    ({"s": [], "t": []}, r"results\['t'\]: sample not in the evaluated split"),
    ({}, r"results\['s'\]: sample of the split missing"),
    ({"s": [_box(tracking_score=1.5)]}, r"results\['s'\]\[0\].tracking_score: expected a number in \[0, 1\]"),
    ({"s": [_box(sample_token="t")]}, r"results\['s'\]\[0\].sample_token: 't' differs from its results key"),
    ({"s": [{k: v for k, v in _box().items() if k != "velocity"}]}, r"results\['s'\]\[0\].velocity: missing field"),
])
def test_submission_errors_name_the_sample_and_field(results, where):
    with pytest.raises(UserError, match=where):
        validate_submission({"meta": META, "results": results}, "sub.json", {"s"})


@pytest.mark.parametrize("meta, where", [({}, "meta.use_camera"), (dict(META, use_map="no"), "meta.use_map")])
def test_submission_meta_flags_must_be_booleans(meta, where):
    with pytest.raises(UserError, match=where):
        validate_submission({"meta": meta, "results": {"s": [_box()]}}, "sub.json", {"s"})


def test_eval_cli_writes_the_devkit_schema_with_either_engine(tmp_path):
    results = perturb(gt_submission(), 99)
    path = tmp_path / "results.json"
    meta = {"use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False}
    path.write_text(json.dumps({"meta": meta, "results": results}))
    for engine in ENGINES:
        assert main(["eval", str(path), "--dataroot", str(tiny_root()), "--version", VERSION, "--split", SPLIT,
                     "--out", str(tmp_path / engine), "--engine", engine]) == 0
    fast, devkit = (json.loads((tmp_path / e / SUMMARY_JSON).read_text()) for e in ("fast", "devkit"))
    assert set(fast) == set(devkit) and fast["cfg"] == devkit["cfg"] and fast["meta"] == meta
    assert summary_differences(devkit, fast) == []
    details = [json.loads((tmp_path / e / DETAILS_JSON).read_text()) for e in ("devkit", "fast")]
    assert details_differences(*details) == []
    assert set(details[1]["car"]) == set(details[0]["car"])


def test_a_new_id_in_every_frame_reaches_no_recall_threshold(oracle, tables):
    # every association after an object's first is a switch; cars 5 m off are never matched at all
    def moved(b):
        x, y, z = b["translation"]
        return [x + 5.0, y, z] if b["tracking_name"] == "car" else b["translation"]
    results = {t: [dict(b, tracking_id=f"{t}-{i}", translation=moved(b)) for i, b in enumerate(boxes)]
               for t, boxes in gt_submission().items()}
    devkit_summary, devkit_details = oracle.evaluate(results)
    summary, details = _fast(tables, results)
    unreached = [c for c, md in details.items() if all(map(math.isnan, md["confidence"])) and md["fn"][0] > 0]
    assert "car" in unreached      # a class with GT reaches no threshold: the devkit's "worst value" path
    assert summary_differences(devkit_summary, summary) == []
    assert details_differences(devkit_details, details) == []


@pytest.mark.parametrize("n, m", [(1, 1), (1, 4), (4, 1), (3, 3)])
def test_distances_round_as_sklearn_does_on_this_machine(n, m):
    # the devkit's distances near zero are BLAS rounding, which differs between CPUs: probed, not assumed
    from sklearn.metrics.pairwise import euclidean_distances

    from fusion_poly_ros.tracking_eval.matching import _dot, _sklearn_distance, blas_roundings
    shape = "dot" if n == m == 1 else "gemv" if 1 in (n, m) else "gemm"
    rng = np.random.default_rng(7)
    for _ in range(50):
        x = rng.uniform(-1500.0, 1500.0, (n, 2))
        y = x[rng.integers(0, n, m)] + rng.normal(0.0, 1e-4, (m, 2)) * (rng.random((m, 1)) < 0.5)
        a, b = np.repeat(x, m, axis=0), np.tile(y, (n, 1))
        mine = _sklearn_distance(a, b, _dot(a, b, blas_roundings()[shape])).reshape(n, m)
        assert np.array_equal(mine, euclidean_distances(x, y))
