"""Replay: deterministic submission, directory vs explicit bags, per-bag tracker reset, output MCAP."""
import json

import numpy as np
import pytest

from bags_data import dataset
from msg_adapters import decode_tracks

from fusion_poly_ros.bags import layout
from fusion_poly_ros.bags.bagio import find_bags, read_messages
from fusion_poly_ros.bags.replay import format_summary, replay_bags
from fusion_poly_ros.core.config import default_config
from fusion_poly_ros.core.types import CLASSES
from fusion_poly_ros.errors import UserError

FIELDS = {"sample_token", "translation", "size", "rotation", "velocity", "tracking_id", "tracking_name",
          "tracking_score"}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Replay of the bag directory: (result, results.json, tracks.mcap)."""
    tmp = tmp_path_factory.mktemp("replay")
    result = replay_bags([dataset().bags], default_config(), out=tmp / "results.json", out_bag=tmp / "tracks.mcap")
    return result, tmp / "results.json", tmp / "tracks.mcap"


def test_submission_covers_every_sample_in_order_with_the_reference_fields(run):
    result, out, _ = run
    data = json.loads(open(out).read())
    assert list(data["results"]) == dataset().tables.sample_tokens()
    assert data["meta"] == {"use_camera": True, "use_lidar": True, "use_radar": False, "use_map": False,
                            "use_external": False}
    boxes = [b for v in data["results"].values() for b in v]
    assert boxes
    for token, records in data["results"].items():
        assert len(records) <= 500
        scores = [r["tracking_score"] for r in records]
        assert scores == sorted(scores, reverse=True)
        for r in records:
            assert set(r) == FIELDS and r["sample_token"] == token and r["tracking_name"] in CLASSES
            assert isinstance(r["tracking_id"], str) and len(r["rotation"]) == 4 and len(r["velocity"]) == 2
            assert 0.0 <= r["tracking_score"] <= 1.0


def test_counts_and_summary(run):
    result, _, _ = run
    c = result.counts
    n_key = len(dataset().tables.sample_tokens())
    assert c["sync_ticks"] == n_key
    assert c["async_ticks"] >= n_key - len(dataset().tables.scenes)    # at least one async tick per mid frame
    assert c["tracks"] > 0 and not c["decode_errors"]
    text = format_summary(result, 1.0)
    assert f"{n_key} sync" in text and "ticks/s" in text and "predict" in text


def test_explicit_bags_second_run_and_parallel_run_are_byte_identical(run, tmp_path):
    _, out, _ = run
    bags = find_bags([dataset().bags])
    replay_bags(bags, default_config(), out=tmp_path / "again.json")
    replay_bags(bags, default_config(), out=tmp_path / "jobs2.json", jobs=2)
    reference = open(out, "rb").read()
    assert (tmp_path / "again.json").read_bytes() == reference
    assert (tmp_path / "jobs2.json").read_bytes() == reference


def test_each_bag_alone_gives_the_same_results_so_the_tracker_is_reset_per_bag(run, tmp_path):
    result, out, _ = run
    merged = json.loads(open(out).read())["results"]
    for bag in find_bags([dataset().bags]):
        alone = replay_bags([bag], default_config()).results
        assert alone == {tok: merged[tok] for tok in alone}
        ids = {int(r["tracking_id"]) for recs in alone.values() for r in recs}
        assert min(ids) == 0


def test_output_bag_holds_tracks_and_markers_of_every_tick(run):
    result, _, bag = run
    msgs = list(read_messages(bag))
    tracks = [m for m in msgs if m.topic == layout.TRACKS_TOPIC]
    markers = [m for m in msgs if m.topic == layout.MARKERS_TOPIC]
    ticks = [t for b in result.bags for t in b.ticks]
    assert len(tracks) == len(markers) == len(ticks) == result.counts["sync_ticks"] + result.counts["async_ticks"]
    stamp, _, want = ticks[5]
    got = decode_tracks(tracks[5].msg)
    assert got.frame_id == layout.WORLD_FRAME and got.stamp == pytest.approx(stamp, abs=1e-6)
    assert got.tracks.id.tolist() == want.id.tolist()
    np.testing.assert_allclose(got.tracks.boxes[:, :3], want.boxes[:, :3], atol=1e-3)


def test_bad_paths_are_user_errors(tmp_path):
    with pytest.raises(UserError, match="bag not found"):
        replay_bags([tmp_path / "missing"], default_config())
    with pytest.raises(UserError, match="neither a bag nor a directory of bags"):
        replay_bags([tmp_path], default_config())
    with pytest.raises(UserError, match="more than once"):
        replay_bags([dataset().bags, find_bags([dataset().bags])[0]], default_config())
