#!/usr/bin/env bash
# The MiniWorld transfer study at the cpu preset (docs/miniworld.md quotes its numbers).
# Resumable: re-running skips every finished stage. MAZE_RUN: a trained maze image run
# (docs/results.md, benchmark/maze_icl.sh: runs/A-base, maze-cpu on custom-e256-n9-l1000).
set -euo pipefail
MAZE_RUN=${MAZE_RUN:-/work/exp/maze/runs/A-base}
OUT=${OUT:-/work/exp/mw}
export OMP_NUM_THREADS=1
NAME=mw-e64-l400-f25600
l2world generate miniworld --envs 64 --traj-len 400 --frames 25600 --resolution 32 \
    --out $OUT/$NAME --no-progress
l2world generate miniworld --eval-unseen-of $NAME --resolution 32 --out $OUT/unseen --no-progress
l2world generate miniworld --eval-seen-of $NAME --resolution 32 --out $OUT/seen --no-progress
l2world transfer --maze-run $MAZE_RUN --train $OUT/$NAME --eval $OUT/unseen $OUT/seen \
    --out $OUT/study --preset cpu --no-progress
