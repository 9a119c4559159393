#!/usr/bin/env bash
# The maze-memory study (issue 18, docs/results.md "Maze memory: the ladder"): the demo's CPU
# rung (256 unseen-able 15x15 mazes, a 5x5 top-down window as raw cells, 1000-step
# trajectories) and one model per rung of the ladder, each trained with the demo's preset and
# budget and evaluated on unseen mazes with the horizon control (restart 1, 10, 100 steps back).
# Usage: OUT=/work/exp bash benchmark/maze_memory.sh [RUNG ...] (default: every rung below but
# recall-short, the long-vs-short pair's short side, which also generates the short set, and the
# data lever's base-goto and recall-goto, trained on a go-to-random-point set they generate).
# STEPS sets every rung's budget (the demo's 400 by default; a GPU takes 10-50x more).
# CORE=1 pins everything to that core (this 2-core machine: one run per core).
# SEED=1 generates the sets and trains at that seed (the demo's --seed; give it its own OUT).
set -euo pipefail
OUT=${OUT:-/work/exp}
L2=${L2:-l2world}
STEPS=${STEPS:-400}
KEEP=${KEEP:-$(( STEPS > 1600 ? STEPS / 16 : 100 ))}  # snapshot every KEEP steps (for the tracker)
PIN=${CORE:+taskset -c $CORE}
SEED=${SEED:-0}
G="--seed $SEED"
export OMP_NUM_THREADS=1
SET=custom-e256-n15-l1000-f256000
cd "$OUT"
[ -f data/many/manifest.json ] || $PIN $L2 generate maze --envs 256 --traj-len 1000 \
    --frames 256000 --maze-size 15 --view topdown-raw --window 5 --out data/many --workers 1 $G
needs_short=false; needs_goto=false
for r in "$@"; do [ "$r" = recall-short ] && needs_short=true; [ "${r%-goto}" != "$r" ] && needs_goto=true; done
$needs_short && { [ -f data/short/manifest.json ] || $PIN $L2 generate maze --envs 256 \
    --traj-len 100 --frames 256000 --maze-size 15 --view topdown-raw --window 5 --out data/short \
    --workers 1 $G; }
# the data lever: the same mazes and sizes, walked by go-to-random-point (Memory Maze's policy)
$needs_goto && { [ -f data/many-goto/manifest.json ] || $PIN $L2 generate maze --envs 256 \
    --traj-len 1000 --frames 256000 --maze-size 15 --view topdown-raw --window 5 \
    --behaviour goto --out data/many-goto --workers 1 $G; }
[ -f data/unseen/manifest.json ] || $PIN $L2 generate maze --eval-unseen-of $SET \
    --view topdown-raw --window 5 --out data/unseen --workers 1 $G

declare -A RUNGS=(
  [base]=""                                                      # today's L2World (GSA)
  [conv]="short_conv=4"                                          # + fla's short convolution
  [gates]="short_conv=4 gate_half_life_min=10 gate_half_life_max=1000"  # + half-lives 10-1000
  [hybrid]="mixers=ag short_conv=4 gate_half_life_min=10 gate_half_life_max=1000"  # attention + GSA
  [nope]="mixers=ag short_conv=4 gate_half_life_min=10 gate_half_life_max=1000 rope=false"  # no RoPE
  [lookup]="mixers=ag short_conv=4 gate_half_life_min=10 gate_half_life_max=1000 rope=false lookup_init=true"  # + lookup init
  [transformer]="short_conv=4"                                   # --model transformer
  [recall]="recall_head=true"                                    # today's GSA + the recall head
  [state]="n_slots=256"                                          # more state: 4x the GSA slots
  [heads]="n_heads=8"                                            # more heads: 8 of size 16 (same state)
  [width]="d_model=256"                                          # wider: head size 64, 2x the state
  [recall-short]="recall_head=true batch_size=160"  # the same on the short set (100-step trajectories)
  [base-goto]=""                                    # today's L2World on the go-to-random-point set
  [recall-goto]="recall_head=true"                  # the recall head on it
)
order=(${@:-recall hybrid lookup nope transformer conv gates base})
for rung in "${order[@]}"; do
  model=l2world-raw; [ "$rung" = transformer ] && model=transformer
  data=data/many; [ "$rung" = recall-short ] && data=data/short
  [ "${rung%-goto}" != "$rung" ] && data=data/many-goto  # evaluated on the same unseen (tour) set
  run=runs/ladder-$rung-s$STEPS; [ "$SEED" = 0 ] || run=$run-seed$SEED
  $PIN $L2 train --dataset $data --model $model --preset maze-raw-cpu --out $run \
    --no-progress --set max_steps=$STEPS ckpt_every=$KEEP keep_every=$KEEP threads=1 optim.seed=$SEED ${RUNGS[$rung]}
  $PIN $L2 evaluate --run $run --dataset data/unseen --out results --restart 1 10 100 \
    --threads 1 --batch-size 16 --no-progress --seed $SEED
done
