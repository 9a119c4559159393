#!/usr/bin/env bash
# "No behaviour change" check (issue 20): `l2world demo maze --plan PLAN` at commit A and at
# commit B (default HEAD), one thread on CORE, then every results file compared value for value
# and the findings and report compared with paths and seconds left out. Exit 1 if they differ.
# DEMO=cartpole runs the cart-pole demo instead, at its test's tiniest scale (tests/test_demo.py).
# Usage: A=cadf065 [B=HEAD] [PLAN=tiny] [DEMO=maze|cartpole] [OUT=/tmp/same] bash benchmark/demo_maze_same.sh
set -euo pipefail
A=${A:?the commit to compare with}; B=${B:-HEAD}; PLAN=${PLAN:-tiny}; CORE=${CORE:-1}
DEMO=${DEMO:-maze}; OUT=${OUT:-/tmp/demo-$DEMO-same}; L2=${L2:-$(command -v l2world)}; PY=$(dirname "$L2")/python
repo=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
export OMP_NUM_THREADS=1
for v in A B; do
  c=${!v}; rm -rf "$OUT/src-$v" "$OUT/demo-$v"; mkdir -p "$OUT/src-$v"
  git -C "$repo" archive "$c" src | tar -x -C "$OUT/src-$v"
  if [ "$DEMO" = cartpole ]; then
    args=(demo --scale 0.002 --eval-scale 0.01 --preset cartpole tiny --workers 1)
  else
    args=(demo maze --plan "$PLAN")
  fi
  PYTHONPATH="$OUT/src-$v/src" taskset -c "$CORE" "$L2" "${args[@]}" \
    --out "$OUT/demo-$v" --no-progress > "$OUT/demo-$v.log" 2>&1
done
"$PY" - "$OUT/demo-A" "$OUT/demo-B" <<'PY'
import glob, json, os, sys
import pyarrow.parquet as pq
a, b = sys.argv[1:]
files = lambda d: {os.path.relpath(p, d) for p in glob.glob(f"{d}/results/**/*.parquet", recursive=True)}
fa, fb = files(a), files(b)
bad = [f"only in one: {sorted(fa ^ fb)}"] if fa != fb else []
for f in sorted(fa & fb):
    ta, tb = pq.read_table(f"{a}/{f}"), pq.read_table(f"{b}/{f}")
    if ta.column_names != tb.column_names or ta.num_rows != tb.num_rows:
        bad.append(f"{f}: columns or rows differ")
    else:
        bad += [f"{f}: {c}" for c in ta.column_names if ta[c].to_pylist() != tb[c].to_pylist()]
def strip(d, root):
    if isinstance(d, dict):
        return {k: strip(v, root) for k, v in d.items() if k not in ("seconds",)}
    if isinstance(d, list):
        return [strip(v, root) for v in d]
    return d.replace(root, "OUT") if isinstance(d, str) else d
js = [f"{d}/results/demo-maze.json" for d in (a, b)]
if any(map(os.path.exists, js)):  # the maze demo's findings (the cart-pole demo has none)
    ja, jb = (strip(json.load(open(j)), d) if os.path.exists(j) else None for j, d in zip(js, (a, b)))
    if ja != jb:
        bad.append("results/demo-maze.json differs")
ra, rb = (open(f"{d}/report/report.md").read().replace(d, "OUT") for d in (a, b))
if ra != rb:
    bad.append("report/report.md differs")
print(f"{len(fa & fb)} results files compared; " + ("identical" if not bad else "DIFFER:\n  " + "\n  ".join(bad)))
sys.exit(1 if bad else 0)
PY
