#!/usr/bin/env bash
# Issue 19's end-to-end check: the maze demo's training stage (`l2world train` of the many set,
# l2world-raw, preset maze-raw-cpu, the plain GSA model) at BEFORE (default 87e91bf: the last
# commit before the GSA fast path) and at HEAD, alternated ROUNDS times, same steps, one thread
# on CORE. Prints the wall time of each whole command (startup included), the median step time
# and the last loss, so the speed-up and "same results" are read in one run.
# Usage: DATA=/work/exp/data/many OUT=/tmp/stage STEPS=40 bash benchmark/demo_train_stage.sh
set -euo pipefail
BEFORE=${BEFORE:-87e91bf}; STEPS=${STEPS:-40}; ROUNDS=${ROUNDS:-2}; CORE=${CORE:-1}
OUT=${OUT:-/tmp/demo-train-stage}; DATA=${DATA:?a top-down-raw many set (l2world demo maze makes one)}
L2=${L2:-$(command -v l2world)}
repo=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
mkdir -p "$OUT"
for v in before head; do
  rm -rf "$OUT/src-$v"; mkdir -p "$OUT/src-$v"
  git -C "$repo" archive "$([ $v = before ] && echo "$BEFORE" || echo HEAD)" src | tar -x -C "$OUT/src-$v"
done
export OMP_NUM_THREADS=1
for i in $(seq "$ROUNDS"); do
  for v in before head; do
    run="$OUT/run-$v-$i"; rm -rf "$run"
    s=$(date +%s.%N)
    PYTHONPATH="$OUT/src-$v/src" taskset -c "$CORE" "$L2" train --dataset "$DATA" --model l2world-raw \
      --preset maze-raw-cpu --out "$run" --no-progress --set max_steps="$STEPS" threads=1 > "$run.log" 2>&1
    e=$(date +%s.%N)
    python3 - "$v" "$i" "$run" "$s" "$e" <<'PY'
import json, statistics, sys
v, i, run, s, e = sys.argv[1:]
rows = [json.loads(l) for l in open(f"{run}/metrics.jsonl")]
rows = [r for r in rows if "step_s" in r]
print(f"{v} round {i}: wall {float(e) - float(s):.1f} s, median step {statistics.median(r['step_s'] for r in rows):.3f} s, "
      f"loss at step {rows[-1]['step']} {rows[-1]['loss']:.10f}")
PY
  done
done
