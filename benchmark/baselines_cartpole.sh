#!/bin/bash
# docs/baselines.md "Cart-pole check": L2World vs dreamer vs nwm on the same data, the same
# preset (cartpole cpu) and the same budget (300 optimizer steps of 32 x 200 frames each).
set -e
OUT=${OUT:-baselines-out}
export OMP_NUM_THREADS=1
L2=${L2:-l2world}
$L2 generate cartpole --dataset 4-envs --scale 0.0625 --out $OUT/d4 --workers 1
$L2 generate cartpole --dataset eval-seen-4envs --scale 0.0625 --out $OUT/e4 --workers 1
for m in l2world-raw dreamer nwm; do
  $L2 train --model $m --dataset $OUT/d4 --out $OUT/runs/$m --preset cartpole cpu \
    --set max_steps=300 threads=1
  $L2 evaluate --run $OUT/runs/$m --dataset $OUT/e4 --out $OUT/res --threads 1 \
    --horizons 1 2 4 8 --contexts 10 50 150
done
$L2 report $OUT/res --out $OUT/report
