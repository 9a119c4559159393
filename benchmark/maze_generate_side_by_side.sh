#!/usr/bin/env bash
# End-to-end maze generation (`l2world bench maze-generate`: cpu-few-l at scale 0.4, 40K frames
# at 32x32, 2 workers), this checkout against the commit before the compiled motion/oracle
# kernels (4f60caf, Python pose update and oracle), alternating, so both see the same load.
# Usage: benchmark/maze_generate_side_by_side.sh [ROUNDS]   (from the repository root)
set -euo pipefail
ROUNDS=${1:-2}
OLD=$(mktemp -d)
git archive 4f60caf src/l2world | tar -x -C "$OLD"
for r in $(seq "$ROUNDS"); do
  for which in old new; do
    if [ "$which" = old ]; then pp="$OLD/src"; nc="$OLD/numba-cache"; else pp=""; nc=""; fi
    load=$(cut -d' ' -f1 /proc/loadavg)
    out=$(cd /tmp && env PYTHONPATH="$pp" ${nc:+NUMBA_CACHE_DIR=$nc} OMP_NUM_THREADS=1 \
      "$OLDPWD/.venv/bin/python" -c "
from l2world.bench.run import bench_maze_generate
r = bench_maze_generate()
print(r['frames_per_s'], r['seconds'])")
    echo "round $r $which: frames/s seconds = $out (load average before: $load)"
  done
done
rm -rf "$OLD"
