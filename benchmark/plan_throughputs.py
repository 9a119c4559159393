"""The measured throughputs behind `l2world demo maze --dry-run` (l2world.plan_resources):
data generation per worker (top-down raw cells, first-person frames at 32 and 128 px), one
training step of the cpu plan's model (l2world-raw, maze-raw-cpu, batch 16 x 1000 in segments
of 250, random data: fwd + bwd + AdamW) with its counted FLOPs, and the resident memory of a
process that has imported torch and l2world. One torch thread. Writes docs/bench/plan.json
(or the path given).

    taskset -c 1 env OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE python benchmark/plan_throughputs.py
"""

import json
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from l2world.bench.run import machine
from l2world.data.maze import generate_maze
from l2world.data.maze_sets import custom_name
from l2world.data.maze_topdown import generate_topdown, topdown_spec
from l2world.run_config import build_run_config
from l2world.runs import build_model
from l2world.train.trainer import accumulate

OUT = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("docs/bench/plan.json")
torch.set_num_threads(1)


def rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def gen_fps(fn, name: str, **kw) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        fn(name, Path(tmp) / "warm", workers=1, progress=False, **kw)  # compiled kernels cached
        with tempfile.TemporaryDirectory() as tmp2:
            t0 = time.perf_counter()
            root = fn(name, Path(tmp2) / "set", workers=1, progress=False, **kw)
            seconds = time.perf_counter() - t0
            m = json.loads((root / "manifest.json").read_text())
    frames = m["config"]["n_frames"]
    return {"set": name, **kw, "workers": 1, "frames": frames, "seconds": round(seconds, 3),
            "frames_per_s": round(frames / seconds, 1)}


result = {"bench": "plan", "machine": machine(), "time": time.strftime("%Y-%m-%d %H:%M:%S"),
          "load_average_start": os.getloadavg(), "torch_threads": 1,
          "rss_after_import_mib": round(rss_mib(), 1)}
result["generate"] = {
    "topdown-raw": gen_fps(generate_topdown, custom_name(32, 1000, 32_000, 15),
                           view="topdown-raw", window=5),
    "first-person-32": gen_fps(generate_maze, custom_name(16, 1000, 16_000, 15), resolution=32),
    "first-person-128": gen_fps(generate_maze, custom_name(8, 1000, 8000, 15), resolution=128),
}
result["rss_after_generate_mib"] = round(rss_mib(), 1)

cfg = build_run_config("l2world-raw", ["maze-raw-cpu"])
spec = topdown_spec("topdown-raw", 5, 5)
B, T, segment = cfg.optim.batch_size, 1000, cfg.data.segment_len
g = torch.Generator().manual_seed(0)
batch = {"obs": torch.rand(B, T, spec.obs_shape[0], generator=g),
         "action": torch.randint(0, spec.n_actions, (B, T), generator=g)}
torch.manual_seed(0)
model = build_model(cfg, spec)
opt = torch.optim.AdamW(model.parameters(), lr=cfg.optim.lr)


def step():
    accumulate(model, batch, segment)
    opt.step()
    opt.zero_grad(set_to_none=True)


with FlopCounterMode(display=False) as fc:
    step()
samples = []
for _ in range(3):
    t0 = time.perf_counter()
    step()
    samples.append(time.perf_counter() - t0)
result["train"] = {"model": "l2world-raw", "presets": ["maze-raw-cpu"], "batch": B, "T": T,
                   "segment_len": segment,
                   "params": sum(p.numel() for p in model.parameters()),
                   "flops_per_step": fc.get_total_flops(),
                   "seconds_all": [round(s, 3) for s in samples],
                   "step_s": round(statistics.median(samples), 3),
                   "peak_rss_mib": round(rss_mib(), 1)}
result["load_average_end"] = os.getloadavg()
text = json.dumps(result, indent=1)
print(text)
OUT.write_text(text + "\n")
