#!/bin/bash
# Every README figure of the shipped student, measured again in one run, with the previously shipped
# student beside it wherever a time is reported (times vary by day, so only a same-run pair compares).
#
#     benchmarks/shipped_figures.sh docs/training/fifteenth/student out/ship
#
# Run it alone on the machine (about 40 min on 2 cores): the timed figures are wall clock. Each step's
# stdout and stderr go to OUT/<step>.txt and OUT/<step>.err; the commands' outputs to OUT/runs/.
set -u
if [ $# -ne 2 ]; then
    echo "usage: benchmarks/shipped_figures.sh PREVIOUS_CHECKPOINT OUT_DIR" >&2
    exit 2
fi
PREV=$(realpath -m "$1")
OUT=$(realpath -m "$2")
if [ ! -f "$PREV.json" ] || [ ! -f "$PREV.safetensors" ]; then
    echo "shipped_figures: $PREV.json / $PREV.safetensors not found (give the checkpoint's stem)" >&2
    exit 2
fi
cd "$(dirname "$0")/.."
PY=.venv/bin/python
CLI=.venv/bin/panohair
TIME="/usr/bin/time -v"
mkdir -p "$OUT/runs"
FAILED=0

step() {
    local name=$1
    shift
    echo "== $name $(date +%T)"
    "$@" >"$OUT/$name.txt" 2>"$OUT/$name.err"
    local rc=$?
    echo "   rc=$rc $(date +%T)"
    [ $rc = 0 ] || FAILED=1
}

step surface $PY benchmarks/surface_error.py --json "$OUT/surface.json"
step hair_volume $PY benchmarks/hair_volume.py --seeds 1000-1099 --no-dense-baseline --json "$OUT/hair_volume.json"
# Seed 1000 again in fresh processes, the new student and the previous one: the day's speed.
step hair_volume_1000 $PY benchmarks/hair_volume.py --seeds 1000 --no-dense-baseline --json "$OUT/hair_volume_1000.json"
step hair_volume_1000_prev $PY benchmarks/hair_volume.py --seeds 1000 --no-dense-baseline \
    --json "$OUT/hair_volume_1000_prev.json" --checkpoint "$PREV"
step held_out $PY benchmarks/hair_volume.py --seeds 2000-2039 --resolution 256 --no-dense-baseline \
    --json "$OUT/held_out.json"
step strands $PY benchmarks/strands.py --seeds 1000-1009
step head_fit $PY benchmarks/head_fit.py --seeds 1000-1019
rm -rf "$OUT/runs/demo" "$OUT/runs/gen2" "$OUT/runs/gen_prev" "$OUT/runs/gen3"
step generate $TIME $CLI generate --seed 0 --out "$OUT/runs/demo"
step generate2 $TIME $CLI generate --seed 0 --out "$OUT/runs/gen2"
step generate_prev $TIME $CLI generate --seed 0 --out "$OUT/runs/gen_prev" --checkpoint "$PREV"
step generate3 $TIME $CLI generate --seed 0 --out "$OUT/runs/gen3"
rm -rf "$OUT/runs/g100k" "$OUT/runs/g100k_prev"
step grow100k $TIME $CLI grow --seed 0 --strands 100000 --out "$OUT/runs/g100k"
step grow100k_prev $TIME $CLI grow --seed 0 --strands 100000 --out "$OUT/runs/g100k_prev" --checkpoint "$PREV"
rm -rf "$OUT/runs/x1024" "$OUT/runs/x1024_prev"
step extract1024 $TIME $CLI extract --seed 0 --resolution 1024 --out "$OUT/runs/x1024"
step extract1024_prev $TIME $CLI extract --seed 0 --resolution 1024 --out "$OUT/runs/x1024_prev" --checkpoint "$PREV"
step sparse_grid $PY benchmarks/extract_grid.py --shapes trained --seed 1000
echo "done $(date +%T); failed steps: $FAILED (see $OUT/*.err)"
exit $FAILED
