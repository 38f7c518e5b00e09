"""Timestamp buffer on constructed message streams."""
import random

import pytest
from hypothesis import given, settings, strategies as st

from fusion_poly_ros.sync import TimestampBuffer

CAMS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT")
# keyframe camera offsets from the LiDAR stamp (nuScenes-like: sequential exposure within +-40 ms)
KEY_OFFSETS = (-0.008, 0.000, 0.015, 0.025, 0.035, -0.016)


def scene(n_keyframes=4, t0=100.0):
    """(source, stamp, payload) of a 2 Hz LiDAR stream, keyframe images and one mid frame per interval."""
    msgs = []
    for k in range(n_keyframes):
        t = t0 + 0.5 * k
        msgs.append(("lidar", t, f"L{k}"))
        msgs += [(c, round(t + o, 6), f"{c}@K{k}") for c, o in zip(CAMS, KEY_OFFSETS)]
        if k + 1 < n_keyframes:
            msgs += [(c, round(t + 0.25 + o, 6), f"{c}@M{k}") for c, o in zip(CAMS, KEY_OFFSETS)]
    return msgs


def run(buffer, arrivals, poll_every_push=True):
    """Push (arrival, source, stamp, payload) in arrival order, polling at every arrival; then flush."""
    ticks = []
    for arrival, source, stamp, payload in sorted(arrivals, key=lambda a: (a[0], a[1], a[2])):
        buffer.push(source, stamp, payload, arrival)
        if poll_every_push:
            ticks += buffer.poll(arrival)
    return ticks + buffer.flush()


def summary(ticks):
    return [(t.stamp, t.sync, t.lidar, tuple(sorted(t.cameras.items())), t.reset_before) for t in ticks]


def with_latency(msgs, latency):
    return [(stamp + latency(source), source, stamp, payload) for source, stamp, payload in msgs]


def expected_scene_ticks(n=4, t0=100.0):
    out = []
    for k in range(n):
        t = t0 + 0.5 * k
        out.append((t, True, f"L{k}", tuple(sorted((c, (round(t + o, 6), f"{c}@K{k}"))
                                                    for c, o in zip(CAMS, KEY_OFFSETS))), False))
        if k + 1 < n:
            out.append((round(t + 0.25 + max(KEY_OFFSETS), 6), False, None,
                        tuple(sorted((c, (round(t + 0.25 + o, 6), f"{c}@M{k}")) for c, o in zip(CAMS, KEY_OFFSETS))),
                        False))
    return out


def test_in_order_stream_gives_sync_and_async_ticks():
    buf = TimestampBuffer(CAMS)
    ticks = run(buf, with_latency(scene(), lambda s: 0.0))
    assert summary(ticks) == expected_scene_ticks()
    s = buf.stats
    assert (s["sync_ticks"], s["async_ticks"], s["late"], s["duplicate"]) == (4, 3, 0, 0)
    assert s["missing_camera"] == {c: 0 for c in CAMS}


def test_jitter_and_reordering_within_latency_do_not_change_ticks():
    rng = random.Random(7)
    lat = {"lidar": 0.12}
    msgs = with_latency(scene(), lambda s: lat.get(s, 0.03) + rng.uniform(0.0, 0.1))
    buf = TimestampBuffer(CAMS, max_latency=0.3)
    ticks = run(buf, msgs)
    assert summary(ticks) == expected_scene_ticks()
    stamps = [t.stamp for t in ticks]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)


def test_complete_tick_is_emitted_before_max_latency():
    buf = TimestampBuffer(["A", "B"], max_latency=10.0)
    buf.push("lidar", 1.0, "L", 1.0)
    buf.push("A", 1.01, "a", 1.0)       # after t: no later A message can be closer
    assert buf.poll(1.0) == []           # B may still deliver something within +-tol
    buf.push("B", 1.2, "b2", 1.0)        # B's watermark passes t + tol: B has nothing for this tick
    (tick,) = buf.poll(1.0)
    assert (tick.stamp, tick.forced, tick.missing, dict(tick.cameras)) == (1.0, False, ("B",), {"A": (1.01, "a")})


def test_missing_camera_waits_for_max_latency_and_is_counted():
    buf = TimestampBuffer(CAMS, max_latency=0.3)
    t = 10.0
    buf.push("lidar", t, "L", t + 0.1)
    for c, o in zip(CAMS[:-1], KEY_OFFSETS[:-1]):          # CAM_FRONT_LEFT never arrives
        buf.push(c, t + o, c, t + 0.12)
    assert buf.poll(t + 0.41) == []                          # newest arrival t+0.12, not yet 0.3 s old
    (tick,) = buf.poll(t + 0.42)
    assert tick.sync and tick.forced and tick.missing == ("CAM_FRONT_LEFT",)
    assert sorted(tick.cameras) == sorted(CAMS[:-1])
    assert buf.stats["missing_camera"]["CAM_FRONT_LEFT"] == 1 and buf.stats["forced"] == 1


def test_late_and_duplicate_messages_are_dropped_and_counted():
    buf = TimestampBuffer(["A"], max_latency=0.3)
    assert buf.push("lidar", 1.0, "L1", 1.0)
    assert buf.push("A", 1.0, "a1", 1.0)
    assert not buf.push("A", 1.0, "a1-again", 1.01)               # duplicate
    (tick,) = buf.poll(1.0)
    assert tick.cameras == {"A": (1.0, "a1")}
    assert not buf.push("lidar", 1.0, "L1-again", 1.1)            # duplicate of an emitted message
    assert not buf.push("A", 1.03, "a-late", 1.1)                  # inside the emitted tick's window
    assert not buf.push("lidar", 0.9, "L0", 1.1)                   # older than the last tick
    assert buf.push("A", 1.3, "a2", 1.3)
    s = buf.stats
    assert (s["duplicate"], s["late"], s["late_by_source"]) == (2, 2, {"lidar": 1, "A": 1})
    assert [t.cameras for t in buf.flush()] == [{"A": (1.3, "a2")}]


def test_unknown_source_and_bad_stamp_are_counted():
    buf = TimestampBuffer(["A"])
    assert not buf.push("radar", 1.0, "x")
    assert not buf.push("A", float("nan"), "x")
    assert (buf.stats["unknown_source"], buf.stats["bad_stamp"], buf.stats["accepted"]) == (1, 1, 0)


def test_time_jump_back_resets_and_flags_next_tick():
    buf = TimestampBuffer(["A"], max_latency=0.3)
    msgs = [("lidar", 50.0, "L50"), ("A", 50.01, "a50"), ("A", 50.2, "a50m"), ("lidar", 50.5, "L50.5"),
            ("lidar", 49.0, "L49"), ("A", 49.0, "a49"), ("lidar", 49.5, "L49.5")]
    ticks = []
    for k, (src, stamp, payload) in enumerate(msgs):
        buf.push(src, stamp, payload, arrival=float(k))        # arrival order = list order
        ticks += buf.poll(float(k))
    ticks += buf.flush()
    assert [(t.stamp, t.sync, t.reset_before) for t in ticks] == [
        (50.0, True, False), (50.2, False, False), (50.5, True, False),   # old timeline drained on reset
        (49.0, True, True), (49.5, True, False)]
    assert ticks[3].cameras == {"A": (49.0, "a49")}
    assert buf.stats["resets"] == 1 and buf.stats["late"] == 0


def test_implausible_stamps_are_dropped_and_counted_not_a_reset():
    buf = TimestampBuffer(["A"], max_latency=0.3, reset_jump=1.0, max_forward_jump=10.0)
    good = [("lidar", 50.0), ("A", 50.01), ("lidar", 50.5)]
    stray = [("lidar", 0.0), ("A", -3.0), ("lidar", 48.9), ("lidar", 2.0 ** 31 - 1), ("A", 61.0)]
    accepted = [buf.push(src, stamp, None, arrival=50.0) for src, stamp in good + stray + [("lidar", 49.2)]]
    ticks = buf.flush()
    assert accepted == [True] * 3 + [False] * 5 + [True]              # 49.2: a loop back inside the timeline
    assert buf.stats["implausible_stamp"] == 5 and buf.stats["late"] == 0 and buf.stats["resets"] == 1
    assert [(t.stamp, t.reset_before) for t in ticks] == [(50.0, False), (50.5, False), (49.2, True)]


def test_consecutive_stamps_of_an_earlier_bag_start_a_new_timeline():
    buf = TimestampBuffer(["A"], max_latency=0.3, timeline_confirm=3)
    assert buf.push("lidar", 50.0, "L50", 50.0)
    pushed = [buf.push("lidar", t, f"L{t}", 60.0) for t in (10.0, 10.5, 11.0, 11.5)]
    assert pushed == [False, False, True, True]
    ticks = buf.flush()
    assert [(t.stamp, t.reset_before) for t in ticks] == [(50.0, False), (11.0, True), (11.5, False)]
    assert buf.stats["implausible_stamp"] == 2 and buf.stats["resets"] == 1


def test_looped_bag_replays_the_same_ticks_after_a_reset():
    once = with_latency(scene(4), lambda s: 0.01)                 # 1.5 s of data, replayed once more
    loop_start = max(a for a, _, _, _ in once) + 1.0
    twice = once + [(a + loop_start, s, t, p) for a, s, t, p in once]
    buf = TimestampBuffer(CAMS)
    ticks = run(buf, twice)
    first, second = summary(ticks[:7]), summary(ticks[7:])
    assert first == expected_scene_ticks(4)
    assert second[0][4] is True and buf.stats["resets"] == 1
    assert [t[:3] for t in second] == [t[:3] for t in first]
    # keyframe images that arrive before the looped LiDAR message (offset <= 0 here) are dropped, counted
    assert dict(second[0][3]).keys() == {c for c, o in zip(CAMS, KEY_OFFSETS) if o > 0}
    assert buf.stats["duplicate"] + buf.stats["late"] == 3
    assert second[1:] == first[1:]


def test_async_grouping_window_and_repeated_camera():
    buf = TimestampBuffer(["A", "B", "C"], async_window=0.06)
    for src, stamp in [("A", 1.00), ("B", 1.05), ("C", 1.20), ("A", 1.21), ("B", 1.26), ("A", 1.30)]:
        buf.push(src, stamp, f"{src}{stamp}")
    ticks = buf.flush()
    assert [(t.stamp, {c: s for c, (s, _) in t.cameras.items()}) for t in ticks] == [
        (1.05, {"A": 1.00, "B": 1.05}),
        (1.26, {"C": 1.20, "A": 1.21, "B": 1.26}),
        (1.30, {"A": 1.30})]
    assert all(not t.sync and t.lidar is None and t.missing == () for t in ticks)


def test_second_message_of_a_camera_inside_window_starts_next_group():
    buf = TimestampBuffer(["A", "B"], async_window=0.06)
    for src, stamp in [("A", 1.00), ("A", 1.03), ("B", 1.05)]:
        buf.push(src, stamp, None)
    assert [(t.stamp, sorted(t.cameras)) for t in buf.flush()] == [(1.00, ["A"]), (1.05, ["A", "B"])]


def test_async_group_never_reaches_into_a_lidar_window():
    buf = TimestampBuffer(["A", "B"], sync_tolerance=0.05, async_window=0.2)
    for src, stamp in [("A", 0.80), ("B", 0.96), ("lidar", 1.0), ("A", 1.04)]:
        buf.push(src, stamp, src)
    ticks = buf.flush()
    assert [(t.stamp, t.sync, {c: s for c, (s, _) in t.cameras.items()}) for t in ticks] == [
        (0.80, False, {"A": 0.80}), (1.0, True, {"A": 1.04, "B": 0.96})]


def test_closest_camera_message_wins_and_others_are_superseded():
    buf = TimestampBuffer(["A"], sync_tolerance=0.05)
    for src, stamp in [("A", 0.96), ("lidar", 1.0), ("A", 1.02), ("A", 1.2)]:
        buf.push(src, stamp, f"{src}{stamp}")
    ticks = buf.flush()
    assert ticks[0].cameras == {"A": (1.02, "A1.02")}
    assert buf.stats["superseded"] == 1
    assert [(t.stamp, t.sync) for t in ticks] == [(1.0, True), (1.2, False)]


def test_async_disabled_drops_groups_with_a_count():
    buf = TimestampBuffer(CAMS, use_async=False)
    ticks = run(buf, with_latency(scene(), lambda s: 0.02))
    assert [t.sync for t in ticks] == [True] * 4
    assert buf.stats["async_disabled"] == 3 and buf.stats["async_ticks"] == 0


def test_async_group_waits_for_lidar_watermark():
    buf = TimestampBuffer(["A"], max_latency=5.0)
    buf.push("lidar", 1.0, "L1", 1.0)
    buf.push("A", 1.0, "a1", 1.0)
    buf.push("A", 1.25, "a2", 1.25)
    assert [t.stamp for t in buf.poll(1.3)] == [1.0]        # the mid image could still join a LiDAR at <=1.3
    buf.push("A", 1.5, "a3", 1.5)
    assert buf.poll(1.5) == []
    buf.push("lidar", 1.5, "L2", 1.6)
    assert [(t.stamp, t.sync) for t in buf.poll(1.6)] == [(1.25, False), (1.5, True)]


def test_same_pushes_give_same_ticks():
    rng = random.Random(3)
    msgs = with_latency(scene(6), lambda s: rng.uniform(0.0, 0.4))
    first = summary(run(TimestampBuffer(CAMS, max_latency=0.2), msgs))
    second = summary(run(TimestampBuffer(CAMS, max_latency=0.2), msgs))
    assert first == second and len(first) > 0


def test_constructor_validates_names():
    with pytest.raises(ValueError):
        TimestampBuffer(["A", "A"])
    with pytest.raises(ValueError):
        TimestampBuffer(["lidar"])


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["lidar", "A", "B"]), st.integers(0, 60), st.integers(0, 30),
                          st.booleans()), max_size=40))
def test_every_accepted_message_is_accounted_for(events):
    """Random pushes/polls: stamps strictly increase between resets and no accepted message is lost."""
    buf = TimestampBuffer(["A", "B"], max_latency=0.3)
    ticks, accepted = [], 0
    for k, (src, stamp_cs, delay_cs, poll) in enumerate(events):
        arrival = k * 0.05
        accepted += buf.push(src, stamp_cs / 20.0, (src, stamp_cs), arrival + delay_cs / 100.0)
        if poll:
            ticks += buf.poll(arrival)
    ticks += buf.flush()
    segment = []
    for t in ticks:
        if t.reset_before:
            segment = []
        assert all(t.stamp > s for s in segment)
        segment.append(t.stamp)
        cam_stamps = [s for s, _ in t.cameras.values()]
        if t.sync:
            assert all(abs(s - t.stamp) <= 0.05 + 1e-9 for s in cam_stamps)
        else:
            assert t.stamp == max(cam_stamps) and max(cam_stamps) - min(cam_stamps) <= 0.06 + 1e-9
    used = sum(len(t.cameras) + (t.lidar is not None) for t in ticks)
    s = buf.stats
    assert accepted == s["accepted"]
    assert used + s["superseded"] == accepted


def test_repeat_at_a_members_stamp_keeps_tick_stamps_strictly_increasing():
    # B repeats at A's stamp: A moves to the next group instead of two async ticks sharing stamp 2.85.
    buf = TimestampBuffer(["A", "B"], max_latency=0.3)
    for source, stamp in (("A", 2.85), ("B", 2.80), ("B", 2.85)):
        buf.push(source, stamp, None)
    ticks = buf.flush()
    assert [t.stamp for t in ticks] == [2.80, 2.85]
    assert [sorted(t.cameras) for t in ticks] == [["B"], ["A", "B"]]
