#!/usr/bin/env bash
# The top-down rung of the maze experiments (docs/results.md, "Maze: the top-down rung"): the
# exact commands behind its numbers. Machine: this project's shared 2-core CPU (reports AMD
# EPYC), torch 2.13.0+cpu. OUT defaults to /work/exp/td.
set -euo pipefail
OUT=${OUT:-/work/exp/td}
SET=custom-e256-n9-l1000-f256000   # the same 256 9x9 mazes as benchmark/maze_icl.sh
L2=${L2:-l2world}

# T1: frames through the VAE
$L2 generate maze --view topdown --envs 256 --traj-len 1000 --frames 256000 --maze-size 9 --out $OUT/td9 --workers 2
$L2 generate maze --view topdown --eval-unseen-of $SET --out $OUT/td9-unseen
$L2 generate maze --view topdown --eval-seen-of $SET --out $OUT/td9-seen
$L2 train-vae --dataset $OUT/td9 --preset cpu32 --set max_steps=1500 threads=1 --out $OUT/vae
OMP_NUM_THREADS=1 $L2 encode --vae $OUT/vae --dataset $OUT/td9 --out $OUT/td9-lat
$L2 train --dataset $OUT/td9-lat --model l2world-image --preset maze-cpu --out $OUT/runs/T1 \
  --set threads=1 max_steps=600 warmup_steps=50 ckpt_every=100 keep_every=100
for d in td9-unseen td9-seen; do
  $L2 evaluate --run $OUT/runs/T1 --dataset $OUT/$d --out $OUT/res --restart 1 10 100 --threads 1 --batch-size 16
done

# R1: the same window as a raw vector of cell colours, l2world-raw (no VAE)
$L2 generate maze --view topdown-raw --envs 256 --traj-len 1000 --frames 256000 --maze-size 9 --out $OUT/raw9 --workers 2
$L2 generate maze --view topdown-raw --eval-unseen-of $SET --out $OUT/raw9-unseen
$L2 generate maze --view topdown-raw --eval-seen-of $SET --out $OUT/raw9-seen
$L2 train --dataset $OUT/raw9 --model l2world-raw --preset cartpole cpu --out $OUT/runs/R1 \
  --set threads=1 d_model=128 n_layers=2 n_slots=64 batch_size=16 seq_len=0 segment_len=250 \
        max_steps=800 warmup_steps=50 ckpt_every=100 keep_every=200 log_every=25
for d in raw9-unseen raw9-seen; do
  $L2 evaluate --run $OUT/runs/R1 --dataset $OUT/$d --out $OUT/res-raw --restart 1 10 100 --threads 1 --batch-size 16
done
# tables: l2world.eval.control.horizon_control on the results (metric psnr for T1, mse for R1)
