"""docs/benchmarks.md "GSA chunk form": one training step (fwd + bwd + AdamW) of the maze demo's
model (l2world-raw at preset maze-raw-cpu: D=128, 2 layers, 4 heads, 64 slots, batch 16 x 1000
steps in segments of 250, obs of a top-down-raw set: 75 values, 17 actions) on random data, with
the chunk form's exact pair-weight path (the form before issue 19) and its default path, the
two alternated in one process. Prints one JSON line.

    taskset -c 1 env OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE python benchmark/gsa_train_step.py
"""

import json
import statistics
import sys
import time

import torch

import l2world.models.ops.gsa as gsa_ops
from l2world.data.maze_topdown import topdown_spec
from l2world.models.ops.gsa.chunk import gsa_chunk_path
from l2world.run_config import build_run_config
from l2world.runs import build_model
from l2world.train.trainer import accumulate

REPEATS = int(sys.argv[1]) if len(sys.argv) > 1 else 5
torch.set_num_threads(1)
cfg = build_run_config("l2world-raw", ["maze-raw-cpu"])
spec = topdown_spec("topdown-raw", 15, window=5)  # the demo's 5 x 5 window: 75 values
B, T, segment = cfg.optim.batch_size, 1000, cfg.data.segment_len or 1000
gen = torch.Generator().manual_seed(0)
batch = {"obs": torch.rand(B, T, spec.obs_shape[0], generator=gen),
         "action": torch.randint(0, spec.n_actions, (B, T), generator=gen)}
paths = {"exact (before)": "exact", "auto (after)": "auto"}
fast = gsa_ops.gsa_chunk


def step(model, opt, path):
    gsa_ops.gsa_chunk = lambda *a, **kw: gsa_chunk_path(*a, **kw, path=path)
    try:
        loss, _ = accumulate(model, batch, segment)
    finally:
        gsa_ops.gsa_chunk = fast
    opt.step()
    opt.zero_grad(set_to_none=True)
    return loss


runs = {}
for name in paths:  # same initial weights, each its own optimizer
    torch.manual_seed(0)
    model = build_model(cfg, spec)
    runs[name] = (model, torch.optim.AdamW(model.parameters(), lr=cfg.optim.lr))
samples = {name: [] for name in paths}
losses = {name: [] for name in paths}
for r in range(REPEATS + 1):
    for name in list(paths)[r % 2:] + list(paths)[:r % 2]:
        start = time.perf_counter()
        losses[name].append(step(*runs[name], paths[name]))
        if r:  # the first round warms the allocator
            samples[name].append(time.perf_counter() - start)
med = {name: statistics.median(s) for name, s in samples.items()}
print(json.dumps({"preset": "maze-raw-cpu", "batch": [B, T], "segment_len": segment,
                  "chunk_size": cfg.runtime.chunk_size, "threads": 1,
                  "seconds_per_step": med, "seconds_all": samples, "losses": losses,
                  "speedup": med["exact (before)"] / med["auto (after)"]}))
