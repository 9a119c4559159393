"""``l2world demo``: the paper's cart-pole experiment, scaled to this machine's CPU.

Generates scaled-down ``1-env``, ``4-envs`` and ``8k-envs-scope12`` plus the three evaluation
sets, trains one model per training set, evaluates all of them on all evaluation sets and
writes the report. Every stage resumes: re-running continues where a killed run stopped.
"""

from __future__ import annotations

import time
from pathlib import Path

from l2world.data.generate import generate_cartpole
from l2world.eval.evaluate import evaluate
from l2world.report.report import report
from l2world.train.config import build_run_config
from l2world.train.trainer import train

TRAIN_SETS = ("1-env", "4-envs", "8k-envs-scope12")
EVAL_SETS = ("eval-seen-4envs", "eval-scope1", "eval-scope2")


def demo(out: str | Path = "demo-out", scale: float = 1 / 16, eval_scale: float = 0.5,
         presets=("cartpole", "cpu"), overrides=(), seed: int = 0, workers: int = 2,
         progress: bool = True) -> Path:
    out = Path(out)
    t0 = time.perf_counter()
    # one seed fixes every stage: data, model initialisation, batch order and windows
    cfg = build_run_config("l2world-raw", presets, [f"optim.seed={seed}", *overrides])
    data = {}
    for name in TRAIN_SETS:
        data[name] = generate_cartpole(name, out / "data" / name, scale, seed, workers,
                                       progress=progress)
    for name in EVAL_SETS:
        data[name] = generate_cartpole(name, out / "data" / name, eval_scale, seed, workers,
                                       progress=progress)
    print(f"[demo] data ready ({time.perf_counter() - t0:.0f} s)")
    runs = {}
    for name in TRAIN_SETS:
        runs[name] = train(cfg, data[name], out / "runs" / name, progress=progress)
        print(f"[demo] trained {name} ({time.perf_counter() - t0:.0f} s)")
    for name, run in runs.items():
        for ev in EVAL_SETS:
            evaluate(run, data[ev], out / "results", progress=progress)
    print(f"[demo] evaluated ({time.perf_counter() - t0:.0f} s)")
    path = report([out / "results"], out / "report")
    print(f"[demo] done in {time.perf_counter() - t0:.0f} s; report: {path}")
    return path
