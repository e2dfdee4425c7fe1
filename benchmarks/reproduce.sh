#!/usr/bin/env bash
# Regenerate every table and plot in benchmarks/results/ from the shipped weights.
#
#   bash benchmarks/reproduce.sh     # in the project's venv; about 1.75 h on 2 CPU cores from a
#                                    # clean clone (test scenes simulated included)
#
# The accuracy and payload benchmarks run as two streams side by side, one torch thread each
# (two OpenMP threads per process on a 2-core box made steps 10-20x slower); the timing
# benchmarks run last, alone, and set their own thread counts: the detector and the edge, the
# service over real sockets (end to end, load, slots), the link emulator (its capacity rows
# read payload.md) and the simulator. Test scenes are simulated once
# into the scene cache and shared: $FCOOPER_DATA if set, else runs/data here (the commands'
# own default is ~/.cache/fcooper/data). Each step's log goes to runs/reproduce/<step>.log
# (progress lines included); the script stops at the first failing step and names it.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1 PYTHONPATH="${PYTHONPATH:-}:."
export FCOOPER_DATA="${FCOOPER_DATA:-$PWD/runs/data}"
PY=${PYTHON:-python}
LOGS=runs/reproduce
mkdir -p "$LOGS"

step() {  # step NAME COMMAND...: run one step, its output into $LOGS/NAME.log
    local name=$1
    shift
    local start=$SECONDS
    if "$@" >"$LOGS/$name.log" 2>&1; then
        echo "done   $name ($((SECONDS - start)) s)"
    else
        echo "FAILED $name: see $LOGS/$name.log" >&2
        return 1
    fi
}

# The test scenes both streams read, simulated once up front so they never race.
step baseline "$PY" -m fcooper evaluate --split test --fusion none --out benchmarks/results/baseline

accuracy() {
    step table1 "$PY" benchmarks/table1.py
    step robustness "$PY" benchmarks/robustness.py
    step domain "$PY" benchmarks/domain.py
    step area "$PY" benchmarks/area.py
}
bytes() {
    step channels "$PY" benchmarks/channels.py
    step payload "$PY" benchmarks/payload.py
    step realism "$PY" benchmarks/realism.py
    step recall "$PY" benchmarks/recall.py
}
accuracy &
a=$!
bytes &
b=$!
status=0
wait $a || status=1
wait $b || status=1
[ $status -eq 0 ] || exit $status
# Timings last and alone: a busy second core would be measured too.
step edge_speed "$PY" benchmarks/edge_speed.py
step detector_speed "$PY" benchmarks/detector_speed.py
step end_to_end "$PY" benchmarks/end_to_end.py
step corridor "$PY" benchmarks/corridor.py
step load "$PY" benchmarks/load.py
step slots "$PY" benchmarks/slots.py
step link "$PY" benchmarks/link.py
step fuzz "$PY" benchmarks/fuzz.py
step soak "$PY" benchmarks/soak.py
step scale "$PY" benchmarks/scale.py  # needs redis-server and nginx
step sim_speed "$PY" benchmarks/sim_speed.py
