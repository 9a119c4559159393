#!/usr/bin/env bash
# The GPU checks of issue 21 in one run, sized for <= 8 minutes on one H100:
#   1. pytest -m gpu tests/gpu: fla's Triton GSA kernel against ours (outputs, states,
#      gradients), a bf16 step of every registered model, kill/resume bit-identical, the tiny
#      maze demo trained on CUDA (skipped without CUDA);
#   2. l2world bench gsa and bench model on the device, tokens/s (tiny sizes on a CPU).
# Writes one JSON: $OUT/gpu-check.json when $OUT is a folder, $OUT when it is a file path,
# else ./gpu-check.json. Usage: scripts/gpu-check.sh   (from anywhere; exit 1 if a check failed)
set -u
cd "$(dirname "$0")/.."
RESULT=${OUT:-gpu-check.json}
[ -d "$RESULT" ] && RESULT="$RESULT/gpu-check.json"
PY=.venv/bin/python
if [ ! -x "$PY" ]; then  # the one install: the pinned versions, fla's kernel included
    python3 -m venv .venv && "$PY" -m pip install -q -c constraints.txt -e '.[test,fla]' || exit 1
fi
TMP=$(mktemp -d)
DEVICE=$("$PY" -c 'import torch; print("cuda" if torch.cuda.is_available() else "cpu")')
if [ "$DEVICE" = cuda ]; then
    GSA=(--device cuda --seq-lens 1000,4000,16000 --repeats 3)
    MODEL=(--device cuda --seq-lens 1000,4000 --threads 1 --repeats 3 --max-seconds 5)
else  # the CPU smoke sizes: the script itself is checked, not the speed
    GSA=(--seq-lens 64 --tokens-per-batch 256 --d-model 32 --heads 2 --slots 8 --repeats 1
         --variants chunk,fla,sdpa)
    MODEL=(--seq-lens 32 --tokens-per-batch 64 --d-model 16 --heads 2 --slots 4 --layers 2
           --threads 1 --repeats 1 --positions 5,50 --decode-steps 2)
fi

step() {  # step NAME SECONDS CMD...: run with a time limit, record rc and wall time
    local name=$1 limit=$2; shift 2
    local t0=$EPOCHREALTIME
    echo "== $name: $*" >&2
    timeout "$limit" "$@" > "$TMP/$name.log" 2>&1
    echo "$name $? $t0 $EPOCHREALTIME" >> "$TMP/steps"
    tail -n 3 "$TMP/$name.log" >&2
}
step tests 330 "$PY" -m pytest -q -m gpu tests/gpu -rs --junitxml="$TMP/junit.xml"
step bench-gsa 75 .venv/bin/l2world bench gsa "${GSA[@]}" --out "$TMP/bench-gsa.json"
step bench-model 75 .venv/bin/l2world bench model "${MODEL[@]}" --no-memory --no-world-models \
    --out "$TMP/bench-model.json"

"$PY" - "$TMP" "$RESULT" "$DEVICE" <<'PY'
import json, sys, xml.etree.ElementTree as ET
from pathlib import Path
import torch
tmp, result, device = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
steps = {n: {"rc": int(rc), "seconds": round(float(t1) - float(t0), 1), "passed": rc == "0"}
         for n, rc, t0, t1 in (line.split() for line in (tmp / "steps").read_text().splitlines())}
tests = []
if (tmp / "junit.xml").exists():
    for case in ET.parse(tmp / "junit.xml").iter("testcase"):
        outcome = next((c.tag for c in case if c.tag in ("failure", "error", "skipped")), "passed")
        reason = next((c.get("message") for c in case if c.tag != "system-out"), None)
        tests.append({"test": f"{case.get('classname')}::{case.get('name')}",
                      "outcome": outcome, "seconds": float(case.get("time", 0)), "reason": reason})
bench = {n: json.loads((tmp / f"{n}.json").read_text()) if (tmp / f"{n}.json").exists()
         else {"skipped": f"no JSON (rc {steps[n]['rc']})",
               "log_tail": (tmp / f"{n}.log").read_text()[-800:]}
         for n in ("bench-gsa", "bench-model")}
ok = all(s["passed"] for s in steps.values()) and not any(
    t["outcome"] in ("failure", "error") for t in tests)
result.write_text(json.dumps({
    "passed": ok, "device": device, "note": None if device == "cuda" else
    "no CUDA device: the gpu tests skipped, the benches ran at CPU smoke sizes", "torch": torch.__version__, "cuda": torch.version.cuda,
    "gpu": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
    "steps": steps, "tests": tests, "bench": bench}, indent=1, default=str))
print(f"{'all checks passed' if ok else 'FAILED'} on {device}: {result}")
sys.exit(0 if ok else 1)
PY
