"""Where a bag replay's wall time goes: exclusive seconds per component (nested timers subtracted).

Wraps, for the code tree on PYTHONPATH, the tracker's `step`, every message decoder, the timestamp buffer's
push / poll, the tick builder, the pose buffer and the bag reading, replays the bags one after the other in
this process (as `fusion-poly replay --jobs 1` does) and writes the submission to a scratch file.

usage: taskset -c 1 python tools/replay_phases.py BAG_OR_DIR [...]
"""
import sys
import tempfile
import time
from collections import defaultdict

import fusion_poly_ros.bags.replay as replay
from fusion_poly_ros import frontend, pipeline, sync
from fusion_poly_ros.bags import bagio
from fusion_poly_ros.core.tracker import FusionPolyTracker

SPENT: dict[str, float] = defaultdict(float)
_STACK: list[float] = []


def timed(name: str, fn):
    """`fn` with its exclusive wall time added to SPENT[name]."""
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        _STACK.append(0.0)
        try:
            return fn(*args, **kwargs)
        finally:
            dt = time.perf_counter() - t0
            SPENT[name] += dt - _STACK.pop()
            if _STACK:
                _STACK[-1] += dt
    return wrapper


def main(paths: list[str]) -> None:
    FusionPolyTracker.step = timed("tracker.step", FusionPolyTracker.step)
    for kind, fn in list(replay.DECODERS.items()):
        replay.DECODERS[kind] = timed(f"decode.{kind}", fn)
    sync.TimestampBuffer.push = timed("buffer.push", sync.TimestampBuffer.push)
    sync.TimestampBuffer.poll = timed("buffer.poll", sync.TimestampBuffer.poll)
    frontend.TickBuilder.build = timed("tick.build", frontend.TickBuilder.build)
    frontend.PoseBuffer.add = timed("pose.add", frontend.PoseBuffer.add)
    frontend.PoseBuffer.at_many = timed("pose.at_many", frontend.PoseBuffer.at_many)
    pipeline.Pipeline._report_builder_drops = timed("tick.drops", pipeline.Pipeline._report_builder_drops)
    read = bagio.read_messages
    replay.read_messages = timed("bag.read", lambda path, topics=None: iter(list(read(path, topics))))
    config = replay.tracker_config(None)
    t0 = time.perf_counter()
    results = [timed("replay.rest", replay.replay_bag)(b, config) for b in bagio.find_bags(paths)]
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        replay.write_submission(f"{tmp}/results.json", replay.submission_results(results))
    SPENT["write"] = time.perf_counter() - t1
    total = time.perf_counter() - t0
    print(f"total {total:.2f} s: " + ", ".join(f"{k} {v:.2f}" for k, v in sorted(SPENT.items(), key=lambda kv: -kv[1])))


if __name__ == "__main__":
    main(sys.argv[1:])
