#!/usr/bin/env bash
# Speed of two commits side by side, interleaved on one pinned core (base, new, base, new, ...), so that a
# change of machine load hits both alike. Both run from this checkout's venv with PYTHONPATH set to a clean
# export of each commit (git archive), so only the code differs.
#
# usage: tools/speed_ab.sh BASE_REV NEW_REV WHAT [WORK_DIR]
#   WHAT      bench   `fusion-poly bench --scenario $SCENARIO --cpu $CPU --json` (core: sync / async tick)
#             replay  `fusion-poly replay $BAGS --jobs 1` pinned to $CPU (whole replay: wall, process CPU; md5 of
#                     the submissions)
#             start   tools/node_start.py pinned to $CPU (node construction, first sync tick)
#             node    `fusion-poly bench --node --node-rates $RATES` (node latency over DDS)
#   WORK_DIR  scratch folder (default /tmp/speed_ab): the exports and every run's output
# Environment: ROUNDS (default 2), CPU (default 1), SCENARIO (default nuscenes), BAGS (default /tmp/abl/s0/bags),
#              RATES (default 1), NICE (niceness of both sides, default 0), ROS_DOMAIN_ID (for start, node).
set -euo pipefail

[ $# -ge 3 ] || { sed -n 2,16p "$0" >&2; exit 2; }
BASE=$1 NEW=$2 WHAT=$3 WORK=${4:-/tmp/speed_ab}
ROUNDS=${ROUNDS:-2} CPU=${CPU:-1} SCENARIO=${SCENARIO:-nuscenes} BAGS=${BAGS:-/tmp/abl/s0/bags} RATES=${RATES:-1}
REPO=$(cd "$(dirname "$0")/.." && pwd)
PY=$REPO/.venv/bin/python
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
RUN=(nice -n "${NICE:-0}" taskset -c "$CPU")

mkdir -p "$WORK" && WORK=$(cd "$WORK" && pwd)
cd "$WORK"                                   # a cwd of the repo would shadow the exports on sys.path
for rev in "$BASE" "$NEW"; do
    dir=$WORK/src_$(git -C "$REPO" rev-parse --short "$rev")
    if [ ! -d "$dir" ]; then
        mkdir -p "$dir.tmp" && git -C "$REPO" archive "$rev" | tar -x -C "$dir.tmp" && mv "$dir.tmp" "$dir"
        # bytecode as an installed tree has it (also under PYTHONDONTWRITEBYTECODE, which reads but never writes)
        "$PY" -m compileall -q "$dir" > /dev/null
        # load (or compile, on the export's first run) the numba kernels outside the timed runs
        PYTHONPATH=$dir "$PY" -c "import fusion_poly_ros.core.tracker as t; getattr(t, 'kernels', None) and t.kernels.warm_up()"
    fi
done

summary() {   # one bench --json line -> the figures compared
    "$PY" -c '
import json, sys
r = json.loads(sys.stdin.read().strip().splitlines()[-1]); st = r["stages_ms"]
med = lambda k: st[k]["sync"]["median"] if "sync" in st.get(k, {}) else float("nan")
print("sync median %.2f p99 %.2f cpu %.2f | async median %.2f | gaam %.2f fusion %.2f | %.1f ticks/s" % (
    r["sync_ms"]["median"], r["sync_ms"]["p99"], r["sync_cpu_ms"]["median"], r["async_ms"]["median"],
    med("gaam"), med("fusion"), r["ticks_per_s"]))'
}

for i in $(seq "$ROUNDS"); do
    for rev in "$BASE" "$NEW"; do
        short=$(git -C "$REPO" rev-parse --short "$rev")
        export PYTHONPATH=$WORK/src_$short
        echo -n "$WHAT $short round $i: "
        case $WHAT in
            bench)  "${RUN[@]}" "$PY" -m fusion_poly_ros.cli bench --scenario "$SCENARIO" --cpu "$CPU" --json 2>/dev/null \
                        | tee "$WORK/bench_${short}_$i.json" | summary ;;
            replay) TIMEFORMAT="process CPU %U s user + %S s sys"
                    { time "${RUN[@]}" "$PY" -m fusion_poly_ros.cli replay "$BAGS" --out "$WORK/replay_$short.json" \
                        --jobs 1 > "$WORK/replay_${short}_$i.log" 2>/dev/null; } 2> "$WORK/replay_${short}_$i.cpu"
                    echo "$(head -1 "$WORK/replay_${short}_$i.log"); $(cat "$WORK/replay_${short}_$i.cpu")"
                    md5sum "$WORK/replay_$short.json" ;;
            start)  "${RUN[@]}" "$PY" "$REPO/tools/node_start.py" 2>/dev/null | tail -1 ;;
            node)   echo; nice -n "${NICE:-0}" "$PY" -m fusion_poly_ros.cli bench --node --node-rates "$RATES" 2>&1 \
                        | tr '\r' '\n' | grep -E 'LiDAR .* Hz:|max sustained|no rate' ;;
            *)      echo "unknown WHAT $WHAT" >&2; exit 2 ;;
        esac
    done
done
