"""``l2world demo``: the paper's cart-pole experiment, scaled to this machine's CPU.

Generates scaled-down ``1-env``, ``4-envs`` and ``8k-envs-scope12`` plus the three evaluation
sets, trains one model per training set (keeping a snapshot every ``keep_every`` steps),
evaluates all of them on all evaluation sets, runs the diagnostics of the ER model (4-envs) and
the EL model (8k) that the paper's cart-pole section uses (``DIAGNOSTICS``: checkpoints,
shuffle, horizon, predictive coding, memory map) and writes the report, whose page then holds
every section. Every stage resumes: re-running continues where a killed run stopped.
"""

from __future__ import annotations

import time
from pathlib import Path

from l2world.data.generate import generate_cartpole
from l2world.eval.diagnose.checkpoints import CheckpointsConfig, diagnose_checkpoints
from l2world.eval.diagnose.common import DiagnoseError
from l2world.eval.diagnose.horizon import HorizonConfig, diagnose_horizon
from l2world.eval.diagnose.memory import MemoryConfig, diagnose_memory
from l2world.eval.diagnose.predictive import PredictiveConfig, diagnose_predictive
from l2world.eval.diagnose.shuffle import ShuffleConfig, diagnose_shuffle
from l2world.eval.evaluate import evaluate
from l2world.report.report import report
from l2world.train.config import build_run_config
from l2world.train.trainer import train

TRAIN_SETS = ("1-env", "4-envs", "8k-envs-scope12")
EVAL_SETS = ("eval-seen-4envs", "eval-scope1", "eval-scope2")
KEEP_EVERY = 100  # snapshots for the checkpoints diagnostic (600 steps: 6 of them)
SEEN, UNSEEN = "eval-seen-4envs", "eval-scope2"
ER, EL = "4-envs", "8k-envs-scope12"  # the recogniser and the learner
# (diagnostic, run, evaluation sets, config): docs/diagnostics.md shows them on these runs
DIAGNOSTICS = (
    ("checkpoints", ER, (SEEN, UNSEEN), CheckpointsConfig(contexts=(1, 10, 100))),
    ("shuffle", ER, (SEEN, UNSEEN), ShuffleConfig(contexts=(10, 100))),
    ("shuffle", EL, (UNSEEN,), ShuffleConfig(contexts=(10, 100))),
    ("horizon", ER, (SEEN, UNSEEN), HorizonConfig(windows=(1, 10, 100))),
    ("horizon", EL, (UNSEEN,), HorizonConfig(windows=(1, 10, 100))),
    ("predictive-coding", EL, (UNSEEN,), PredictiveConfig(contexts=(10, 100))),
    ("memory-map", ER, (SEEN,), MemoryConfig(include_seen=True)),
    ("memory-map", EL, (UNSEEN,), MemoryConfig(per_env=2)),
)


def run_diagnostics(runs: dict, data: dict, out: Path, threads: int = 0, log=print) -> None:
    """Every entry of DIAGNOSTICS whose result is not there yet; one that cannot apply at this
    scale (trajectories too short for its T, too few trajectories per env) is skipped with
    its reason, so that a tiny smoke run still ends with a report."""
    fns = {"shuffle": diagnose_shuffle, "horizon": diagnose_horizon,
           "predictive-coding": diagnose_predictive, "memory-map": diagnose_memory}
    out.mkdir(parents=True, exist_ok=True)
    done = out / "done.txt"
    finished = set(done.read_text().splitlines()) if done.exists() else set()
    for what, run, sets, cfg in DIAGNOSTICS:
        key = f"{what} {run} {' '.join(sets)}"
        if key in finished:
            continue
        try:
            if what == "checkpoints":
                diagnose_checkpoints(runs[run], [data[d] for d in sets], out, cfg,
                                     threads=threads)
            else:
                for d in sets:
                    fns[what](runs[run], data[d], out, cfg, threads=threads)
        except DiagnoseError as e:
            log(f"[demo] diagnostic {key} skipped: {e}")
            continue
        with open(done, "a") as f:
            f.write(key + "\n")
        log(f"[demo] diagnostic {key} done")


def demo(out: str | Path = "demo-out", scale: float = 1 / 16, eval_scale: float = 0.5,
         presets=("cartpole", "cpu"), overrides=(), seed: int = 0, workers: int = 2,
         progress: bool = True, diagnostics: bool = True) -> Path:
    out = Path(out)
    t0 = time.perf_counter()
    # one seed fixes every stage: data, model initialisation, batch order and windows
    cfg = build_run_config("l2world-raw", presets, [f"optim.seed={seed}",
                                                    f"keep_every={KEEP_EVERY}", *overrides])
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
    if diagnostics:
        run_diagnostics(runs, data, out / "diagnostics", threads=cfg.runtime.threads)
        print(f"[demo] diagnostics done ({time.perf_counter() - t0:.0f} s)")
    path = report([out / "results"] + ([out / "diagnostics"] if diagnostics else []),
                  out / "report")
    print(f"[demo] done in {time.perf_counter() - t0:.0f} s; report: {path}")
    return path
