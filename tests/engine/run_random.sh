#!/bin/sh
# The randomized benchmark's verdicts of this checkout for seeds 2026 and 7, compared draw by
# draw with the references: sh tests/engine/run_random.sh OUTDIR
set -e
out=${1:?usage: run_random.sh OUTDIR}
mkdir -p "$out"
here=$(dirname "$0")
for seed in 2026 7; do
  mpm compare --random 200 --random-seed "$seed" --detectors sensitivity --json \
    --out-dir "$out/draws-$seed" > "$out/sensitivity-$seed.json"
  python "$here/compare_verdicts.py" "$here/reference/sensitivity-$seed.json" \
    "$out/sensitivity-$seed.json" > "$out/diff-$seed.txt" || true
  tail -1 "$out/diff-$seed.txt"
done
