#!/usr/bin/env bash
# Maze in-context learning on the CPU (docs/results.md, "Maze: in-context learning of
# first-person frames (CPU)"): the exact commands behind its numbers, CleanRL style.
# Machine: this project's shared 2-core Xeon, torch 2.13.0+cpu. OUT defaults to /work/exp/maze.
set -euo pipefail
OUT=${OUT:-/work/exp/maze}
SET=custom-e256-n9-l1000-f256000
L2=${L2:-l2world}

# data: 256 envs on 9x9 grids, one 1000-step trajectory each; 16 unseen + 16 seen eval envs
$L2 generate maze --envs 256 --traj-len 1000 --frames 256000 --maze-size 9 --out $OUT/c9 --workers 2
$L2 generate maze --eval-unseen-of $SET --out $OUT/c9-unseen --workers 1
$L2 generate maze --eval-seen-of $SET --out $OUT/c9-seen --workers 1

# stage 1: conv VAE (cpu32, 1000 steps instead of 1500: time), then the latent store
$L2 train-vae --dataset $OUT/c9 --preset cpu32 --set max_steps=1000 threads=1 --out $OUT/vae
OMP_NUM_THREADS=1 $L2 encode --vae $OUT/vae --dataset $OUT/c9 --out $OUT/c9-lat

# stage 2: the ablation. A, B and C ran side by side, 1 thread each; 220 steps (not the preset's
# 1500) because a step took ~6.5 s on the shared machine (1.8M tokens per model)
C="--dataset $OUT/c9-lat --model l2world-image --preset maze-cpu --no-progress"
S="threads=1 max_steps=220 warmup_steps=20 ckpt_every=50"
$L2 train $C --out $OUT/runs/A-base --set $S
$L2 train $C --out $OUT/runs/B-mask-long --set $S mask_rate_min=0.2 mask_rate_max=0.5 \
  mask_span_min=50 mask_span_max=200 mask_loss_weight=3 long_memory_heads=2
$L2 train $C --out $OUT/runs/C-long --set $S long_memory_heads=2

# evaluation with the horizon control (w = 1, 10, 100)
# (run here as 5 processes side by side: A and B on both sets, C on the unseen set only)
for r in A-base B-mask-long C-long; do
  sets="$OUT/c9-unseen"; [ $r != C-long ] && sets="$sets $OUT/c9-seen"
  for d in $sets; do
    $L2 evaluate --run $OUT/runs/$r --dataset $d --out $OUT/res --restart 1 10 100 --threads 1 \
      --batch-size 16 --no-progress
  done
done

# tables and figures (docs/results.md): l2world.eval.control.horizon_control on $OUT/res, and
# PSNR vs t via l2world.eval.aggregate.error_vs_context (scripts kept outside the repo)
