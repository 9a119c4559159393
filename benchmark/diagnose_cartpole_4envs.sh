#!/usr/bin/env bash
# Every `l2world diagnose` on the cart-pole 4-envs model of `l2world demo`'s recipe (preset
# cartpole cpu, data at scale 1/16, eval sets at 0.5), with keep_every=100 snapshots for the
# checkpoints diagnostic: the commands behind docs/diagnostics.md's numbers, CleanRL style.
# Machine: this project's shared 2-core CPU (AMD EPYC), torch 2.13.0+cpu; 25.8 min wall.
# OUT defaults to diag-cartpole; re-running resumes (generate and train skip what is done).
set -euo pipefail
O=${1:-diag-cartpole}
export OMP_NUM_THREADS=1
l2world generate cartpole --dataset 4-envs --out $O/data/4-envs --scale 0.0625 --workers 1 --no-progress
for s in eval-seen-4envs eval-scope2; do
  l2world generate cartpole --dataset $s --out $O/data/$s --scale 0.5 --workers 1 --no-progress
done
R=$O/runs/4-envs-demo
D="$O/data/eval-seen-4envs $O/data/eval-scope2"
l2world train --dataset $O/data/4-envs --out $R --preset cartpole cpu --threads 1 --set keep_every=100 --no-progress
l2world diagnose checkpoints --run $R --dataset $D --out $O/diag --threads 1 --contexts 1 10 100
l2world diagnose shuffle --run $R --dataset $D --out $O/diag --threads 1 --contexts 10 100
l2world diagnose horizon --run $R --dataset $D --out $O/diag --threads 1
l2world diagnose predictive-coding --run $R --dataset $D --out $O/diag --threads 1 --contexts 10 100
l2world diagnose bme --run $R --dataset $D --out $O/diag --threads 1
l2world diagnose memory-map --run $R --dataset $O/data/eval-seen-4envs --out $O/diag --threads 1 --include-seen
l2world diagnose memory-map --run $R --dataset $O/data/eval-scope2 --out $O/diag --threads 1 --per-env 2
l2world report $O/diag/checkpoints-results $O/diag --out $O/report
