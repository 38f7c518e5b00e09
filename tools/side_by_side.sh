#!/usr/bin/env bash
# Side-by-side speed of our tracker and an external checkout of the official Fusion-Poly code on the same
# synthetic nuScenes data, one core, single-threaded BLAS. Contains no external code: it only imports the
# checkout's loader and tracker classes from a separate venv and times their per-frame calls.
#
# usage: tools/side_by_side.sh OFFICIAL_DIR OFFICIAL_PYTHON [WORK_DIR] [CORE]
#   OFFICIAL_DIR     checkout of the official code (outside this repo), with config/nusc_config_high.yaml
#   OFFICIAL_PYTHON  python of the venv the official code runs in
#   WORK_DIR         scratch folder (default /tmp/sidebyside_run); data, bags, results and timings go there
#   CORE             CPU to pin both runs to (default 0)
# Environment: SCENES (default 3), SEED (default 0), REPEAT (timed runs per side, default 3),
#              OFFICIAL_CONFIG (default OFFICIAL_DIR/config/nusc_config_high.yaml), NOFILES=0 (skip the
#              official run without its per-frame time files),
#              OURS=head (default: time a clean export of the committed HEAD) or OURS=worktree,
#              OURS_CONFIG (tracker YAML of our side, default config/nuscenes.yaml; official.yaml for the
#              profile of the official code), REUSE_DATA=DIR (use DIR/data and DIR/bags, e.g. /tmp/abl/s0, instead
#              of running synth and convert). The end compares the per-keyframe track counts of both sides.
set -euo pipefail

[ $# -ge 2 ] || { sed -n 5,16p "$0" >&2; exit 2; }
OFFICIAL=$(cd "$1" && pwd)
OFFPY=$2
WORK=${3:-/tmp/sidebyside_run}
CORE=${4:-0}
SCENES=${SCENES:-3}
SEED=${SEED:-0}
REPEAT=${REPEAT:-3}
CONFIG=${OFFICIAL_CONFIG:-$OFFICIAL/config/nusc_config_high.yaml}
OURS_CONFIG=${OURS_CONFIG:-nuscenes.yaml}
REPO=$(cd "$(dirname "$0")/.." && pwd)
OURPY=$REPO/.venv/bin/python
FP=$REPO/.venv/bin/fusion-poly
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 NUMEXPR_NUM_THREADS=1 VECLIB_MAXIMUM_THREADS=1
PIN=(taskset -c "$CORE")

[ -f "$CONFIG" ] || { echo "side_by_side: no config $CONFIG" >&2; exit 2; }
[ -x "$OFFPY" ] || { echo "side_by_side: $OFFPY is not an executable python" >&2; exit 2; }
mkdir -p "$WORK"
DATA=$WORK/data
TOOLS=$WORK/tools
mkdir -p "$TOOLS"

# Our side runs the committed HEAD (an export on PYTHONPATH), not uncommitted edits in the work tree,
# unless OURS=worktree.
if [ "${OURS:-head}" = head ]; then
    SRC=$WORK/ours_src
    rm -rf "$SRC" && mkdir -p "$SRC"
    git -C "$REPO" archive HEAD | tar -x -C "$SRC"
    export PYTHONPATH=$SRC
fi
cd "$WORK"                                   # a cwd of the repo would shadow the export on sys.path

# ---------------------------------------------------------------- harness for the official code (ours)
cat > "$TOOLS/time_official.py" <<'EOF'
"""Time the official loader + tracker frame by frame; nuScenes tables and JSONs are loaded before the clock."""
import argparse, contextlib, json, os, sys, time


class _NoDump:
    """Stands in for the json module inside the official modules (drops their per-frame time files)."""

    @staticmethod
    def dump(*args, **kwargs):
        return None


def first_tokens(data: str) -> list:
    scenes = json.load(open(os.path.join(data, 'v1.0-trainval', 'scene.json')))
    return [s['first_sample_token'] for s in scenes]


def box_record(token: str, box) -> dict:
    return {"sample_token": token,
            "translation": [float(v) for v in box.center], "size": [float(v) for v in box.wlh],
            "rotation": [float(v) for v in box.orientation], "velocity": [float(v) for v in box.velocity[:2]],
            "tracking_id": str(box.tracking_id), "tracking_name": box.name, "tracking_score": float(box.score)}


def run(a) -> dict:
    tok_path = os.path.join(a.out, 'first_tokens.json')
    json.dump(first_tokens(a.data), open(tok_path, 'w'))
    sys.path.insert(0, a.official)
    os.chdir(a.out)                      # the official code writes its time files relative to the cwd
    import yaml
    import dataloader.nusc_loader as loader_mod
    import tracking.nusc_tracker as tracker_mod
    if a.no_time_files:
        loader_mod.json = tracker_mod.json = _NoDump()
    config = yaml.load(open(a.config), Loader=yaml.Loader)
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(open(os.devnull, 'w')):
        loader = loader_mod.NuScenesloader(os.path.join(a.data, 'detections_3d.json'),
                                           os.path.join(a.data, 'detections_2d.json'), tok_path, a.data, config)
        tracker = tracker_mod.Tracker(config=loader.config, nusc=loader.nusc)
    load_s = time.perf_counter() - t0
    stats = {k: {'n': 0, 'pre_s': 0.0, 'track_s': 0.0} for k in ('key', 'mid')}
    results = {}
    loop0 = time.perf_counter()
    with contextlib.redirect_stdout(open(os.devnull, 'w')):
        for i in range(len(loader)):
            s0 = time.perf_counter()
            frame = loader[i]            # pre-processing: projection, fusion, GAAM, score filter, NMS
            s1 = time.perf_counter()
            tracker.tracking(frame)      # predict, 3-stage association, update, lifecycle
            s2 = time.perf_counter()
            st = stats['key' if frame['is_key_frame'] else 'mid']
            st['n'] += 1
            st['pre_s'] += s1 - s0
            st['track_s'] += s2 - s1
            if frame['is_key_frame']:
                token = frame['sample_token']
                boxes = [] if 'no_val_track_result' in frame else frame.get('box_track_res', [])
                recs = sorted((box_record(token, b) for b in boxes), key=lambda r: -r['tracking_score'])
                results[token] = recs[:500]
    loop_s = time.perf_counter() - loop0
    meta = {"use_camera": True, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False}
    json.dump({'results': results, 'meta': meta}, open(os.path.join(a.out, 'results.json'), 'w'))
    n = stats['key']['n'] + stats['mid']['n']
    summary = {'load_s': load_s, 'loop_s': loop_s, 'frames': n, 'frames_per_s': n / loop_s}
    for k, st in stats.items():
        if st['n']:
            summary[k] = {'n': st['n'], 'ms_per_frame': 1e3 * (st['pre_s'] + st['track_s']) / st['n'],
                          'preprocess_ms': 1e3 * st['pre_s'] / st['n'], 'tracking_ms': 1e3 * st['track_s'] / st['n']}
    return summary


def main() -> int:
    ap = argparse.ArgumentParser()
    for name in ('--official', '--data', '--config', '--out'):
        ap.add_argument(name, required=True)
    ap.add_argument('--no-time-files', action='store_true', help='drop the per-frame time JSON dumps')
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    summary = run(a)
    json.dump(summary, open(os.path.join(a.out, 'timing.json'), 'w'), indent=1)
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
EOF

# ---------------------------------------------------------------- our pure core loop
cat > "$TOOLS/time_core.py" <<'EOF'
"""Record the ticks replay builds from the bags, then time FusionPolyTracker.step alone over them."""
import json, sys, time
import fusion_poly_ros.bags.replay as replay
import fusion_poly_ros.pipeline as pipeline
from fusion_poly_ros.threads import single_blas
from fusion_poly_ros.core.tracker import FusionPolyTracker


class Recorder(FusionPolyTracker):
    """A tracker that also logs its ticks and resets (events of the current bag)."""
    events: list = []

    def reset(self) -> None:
        super().reset()
        Recorder.events.append(None)

    def step(self, tick):
        Recorder.events.append(tick)
        return super().step(tick)


def main(bags: list, out: str, repeat: int, config_name: str) -> int:
    config = pipeline.load_tracker_config(config_name)
    pipeline.FusionPolyTracker = Recorder
    per_bag = []
    for bag in bags:
        Recorder.events = []
        replay.replay_bag(bag, config)
        per_bag.append(list(Recorder.events))
    best = None
    with single_blas():
        for _ in range(repeat):
            acc = {True: [0, 0.0], False: [0, 0.0]}
            for events in per_bag:
                tracker = FusionPolyTracker(config)
                for tick in events:
                    if tick is None:
                        tracker.reset()
                        continue
                    t0 = time.perf_counter()
                    tracker.step(tick)
                    dt = time.perf_counter() - t0
                    acc[tick.sync][0] += 1
                    acc[tick.sync][1] += dt
            total = acc[True][1] + acc[False][1]
            if best is None or total < best['loop_s']:
                n = acc[True][0] + acc[False][0]
                best = {'loop_s': total, 'ticks': n, 'ticks_per_s': n / total,
                        'sync': {'n': acc[True][0], 'ms_per_tick': 1e3 * acc[True][1] / max(acc[True][0], 1)},
                        'async': {'n': acc[False][0], 'ms_per_tick': 1e3 * acc[False][1] / max(acc[False][0], 1)}}
    json.dump(best, open(out, 'w'), indent=1)
    print(json.dumps(best))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[4:], sys.argv[1], int(sys.argv[2]), sys.argv[3]))
EOF

echo "== versions"
echo "ours: $(git -C "$REPO" rev-parse --short HEAD) from $("$OURPY" -c 'import fusion_poly_ros,os;print(os.path.dirname(fusion_poly_ros.__file__))') ($("$OURPY" -c 'import sys,numpy,scipy,shapely;print(sys.version.split()[0],"numpy",numpy.__version__,"scipy",scipy.__version__,"shapely",shapely.__version__)'))"
echo "official venv: $("$OFFPY" -c 'import sys,numpy,scipy,shapely,lap;print(sys.version.split()[0],"numpy",numpy.__version__,"scipy",scipy.__version__,"shapely",shapely.__version__,"lap",lap.__version__)')"

if [ -n "${REUSE_DATA:-}" ]; then            # an existing `synth` output and its converted bags
    echo "== data: reusing $REUSE_DATA/data and $REUSE_DATA/bags"
    rm -rf "$DATA" "$WORK/bags" && ln -s "$(cd "$REUSE_DATA" && pwd)/data" "$DATA"
    ln -s "$(cd "$REUSE_DATA" && pwd)/bags" "$WORK/bags"
else
    echo "== data: $SCENES synthetic scenes, seed $SEED -> $DATA"
    "$FP" synth --out "$DATA" --scenes "$SCENES" --seed "$SEED" 2>/dev/null | tail -1
    rm -rf "$WORK/bags"
    "$FP" convert --dataroot "$DATA" --version v1.0-trainval --split val --det3d "$DATA/detections_3d.json" \
        --det2d "$DATA/detections_2d.json" --out "$WORK/bags" 2>/dev/null | tail -1
fi

echo "== ours: warm-up replay (untimed: loads, or on the export's first run compiles, the numba kernels)"
"${PIN[@]}" "$FP" replay "$WORK/bags" --out "$WORK/ours/warmup.json" --jobs 1 >/dev/null 2>&1

# official and ours alternate, so that a change of machine load hits both sides alike
for i in $(seq "$REPEAT"); do
    echo "== official, run $i (per-frame time files on, as shipped)"
    "${PIN[@]}" "$OFFPY" "$TOOLS/time_official.py" --official "$OFFICIAL" --data "$DATA" --config "$CONFIG" \
        --out "$WORK/official/run$i"
    echo "== ours: replay --jobs 1, run $i"
    "${PIN[@]}" "$FP" replay "$WORK/bags" --config "$OURS_CONFIG" --out "$WORK/ours/results.json" --jobs 1 2>/dev/null
done
if [ "${NOFILES:-1}" = 1 ]; then
    echo "== official, per-frame time files off"
    "${PIN[@]}" "$OFFPY" "$TOOLS/time_official.py" --official "$OFFICIAL" --data "$DATA" --config "$CONFIG" \
        --out "$WORK/official/nofiles" --no-time-files
fi
echo "== ours: core loop (FusionPolyTracker.step over the replayed ticks, best of $REPEAT)"
"${PIN[@]}" "$OURPY" "$TOOLS/time_core.py" "$WORK/ours/core_timing.json" "$REPEAT" "$OURS_CONFIG" "$WORK"/bags/*

echo "== AMOTA on the same scenes (devkit via fusion-poly eval), ours with $OURS_CONFIG"
"$FP" eval "$WORK/official/run1/results.json" --dataroot "$DATA" --out "$WORK/official/eval" 2>/dev/null | tail -3
"$FP" eval "$WORK/ours/results.json" --dataroot "$DATA" --out "$WORK/ours/eval" 2>/dev/null | tail -3

echo "== per-keyframe track counts, official vs ours ($OURS_CONFIG)"
"$OURPY" "$REPO/tools/compare_counts.py" "$WORK/official/run1/results.json" "$WORK/ours/results.json" \
    --json "$WORK/counts.json"
