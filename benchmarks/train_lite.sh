#!/usr/bin/env bash
# Train the `lite` weights from scratch: the whole recipe of docs/experiments.md in one command.
#
#   bash benchmarks/train_lite.sh                  # -> runs/recipe/lite.pt (+ lite.json)
#   WEIGHTS_OUT=fcooper/weights/lite.pt bash benchmarks/train_lite.sh   # what ships
#
# Everything is trained into $OUT (default runs/recipe); WEIGHTS_OUT, if given, receives a copy
# of the result and its manifest at the end. Stages (rerun the same command after an
# interruption: a finished stage, whose weights file in $OUT exists, is skipped, and an
# unfinished one resumes from its last checkpoint; a finished recipe reruns in seconds):
#   1. single vehicle, 6000 steps, from random weights (paper eq. 3);
#   2. fused fine-tune from stage 1: each sample draws a mode (none, none, vff, sff, raw) and
#      1..K neighbours, believed poses perturbed (0.2 m, 1 deg), 2400 steps, with online
#      hard-negative mining (each sample's 128 highest-loss background anchors: the clutter
#      it took for cars);
#   3. kerbside fine-tune from stage 2 (issue #26): the same fused settings with the residential
#      street added to the scenarios (parked rows on both kerbs, tight bumper gaps, walls and
#      hedges behind them), 2400 steps; one sensor height (other mountings are levelled on the
#      vehicle, fcooper.mounting: augmenting the height cost 3D AP, docs/experiments.md);
# then the SFF channel ranking and every feature channel's largest value (the edge's
# plausibility bound) go into the manifest, and the manifest records this recipe
# (`recipe`: the command; `commit`: the code's git commit at the end of the run; stage 1's
# command, seeds and metrics nest under `init_weights`). Scenes are simulated from the fixed
# train / val seeds on first use into $OUT/data. About 3 h on one core of the 2-core session
# box (THREADS=2 on an idle box: about 2.3 h).
#
# RECIPE_SMOKE=1 runs every stage for 2 steps on one scene per scenario and sensor (the test
# suite's check that the recipe runs end to end; its weights are worthless).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs/recipe}
WEIGHTS_OUT=${WEIGHTS_OUT:-$OUT/lite.pt}
THREADS=${THREADS:-1}
PY=${PYTHON:-python}
if [ "${RECIPE_SMOKE:-0}" = 1 ]; then
    SCENES=1 FRAMES=1 STEPS1=2 STEPS2=2 STEPS3=2 VAL=2
else
    SCENES=40 FRAMES=4 STEPS1=6000 STEPS2=2400 STEPS3=2400 VAL=800
fi
COMMON=(--preset lite --scenes "$SCENES" --frames "$FRAMES" --data-root "$OUT/data" --threads "$THREADS" --seed 0)
FUSED=(--lr 5e-4 --fusion none,none,vff,sff,raw --pose-noise-m 0.2 --pose-noise-deg 1
    --hard-negatives 128)
KERB=(--scenarios multi-lane,intersection,parking-lot,residential)

stage() {  # stage WEIGHTS ARGS...: train unless WEIGHTS is there already
    local weights=$1
    shift
    if [ -f "$weights" ]; then
        echo "done already: $weights"
    else
        "$PY" -m fcooper train "${COMMON[@]}" --resume "$@" --weights-out "$weights"
    fi
}
TRAINED=$OUT/lite.pt  # the recipe's own output; WEIGHTS_OUT, if elsewhere, gets a copy
stage "$OUT/lite1/lite.pt" --steps "$STEPS1" --val-every "$VAL" --out "$OUT/lite1"
stage "$OUT/lite2/lite.pt" "${FUSED[@]}" --steps "$STEPS2" --val-every "$VAL" \
    --init-weights "$OUT/lite1/lite.pt" --out "$OUT/lite2"
stage "$TRAINED" "${FUSED[@]}" "${KERB[@]}" --steps "$STEPS3" --val-every "$VAL" \
    --init-weights "$OUT/lite2/lite.pt" --out "$OUT/lite3"
if grep -q '"recipe"' "$OUT/lite.json" 2>/dev/null; then  # ranked and recorded by an earlier run
    echo "done already: $OUT/lite.json"
else
    "$PY" -m fcooper rank-channels --weights "$TRAINED" --data-root "$OUT/data" --scenes 1 \
        --frames "$FRAMES" --threads "$THREADS"
    "$PY" -m fcooper feature-bounds --weights "$TRAINED" --data-root "$OUT/data" --scenes 1 \
        --frames "$FRAMES" --threads "$THREADS"
    RECIPE="bash benchmarks/train_lite.sh"
    [ "${RECIPE_SMOKE:-0}" = 1 ] && RECIPE="RECIPE_SMOKE=1 $RECIPE"
    COMMIT=$(git describe --always --dirty 2>/dev/null || echo unknown)  # the code that trained
    "$PY" -c 'import sys, pathlib, fcooper.model.weights as w
w.update_manifest(pathlib.Path(sys.argv[1]), {"recipe": sys.argv[2], "commit": sys.argv[3]})' \
        "$TRAINED" "$RECIPE" "$COMMIT"
fi
if [ "$(realpath -m "$WEIGHTS_OUT")" != "$(realpath -m "$TRAINED")" ]; then
    "$PY" -c 'import sys, shutil, pathlib, fcooper.model.weights as w
src, dst = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
dst.parent.mkdir(parents=True, exist_ok=True)
shutil.copyfile(src, dst)
shutil.copyfile(w.manifest_path(src), w.manifest_path(dst))
w.update_manifest(dst, {"file": dst.name})' "$TRAINED" "$WEIGHTS_OUT"
fi
echo "trained: $WEIGHTS_OUT"
