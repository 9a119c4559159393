#!/bin/bash
# docs/baselines.md "Maze check": dreamer and nwm at the maze-cpu preset on the latent store and
# the unseen eval set of benchmark/maze_icl.sh (run that first), with its A-base run's budget
# (220 steps of 8 x 1000 frames, warm-up 20). nwm was stopped (SIGINT) at step 145 for time;
# rerunning its train command resumes it.
set -e
OUT=${OUT:-/work/exp/maze}
B=${B:-baselines-maze-out}
L2=${L2:-l2world}
export OMP_NUM_THREADS=1
for m in dreamer nwm; do
  $L2 train --dataset $OUT/c9-lat --model $m --preset maze-cpu --no-progress --out $B/runs/$m \
    --set threads=1 max_steps=220 warmup_steps=20 ckpt_every=20
  $L2 evaluate --run $B/runs/$m --dataset $OUT/c9-unseen --out $B/res --threads 1 \
    --batch-size 16 --no-progress
done
cp $OUT/res/A-base__eval-unseen-* $B/res/
$L2 report $B/res --out $B/report
