"""``l2world demo``: the paper's cart-pole experiment, scaled to this machine's CPU.

Generates scaled-down ``1-env``, ``4-envs`` and ``8k-envs-scope12`` plus the three evaluation
sets, trains one model per training set (keeping a snapshot every ``keep_every`` steps),
evaluates all of them on all evaluation sets, runs the diagnostics of the ER model (4-envs) and
the EL model (8k) that the paper's cart-pole section uses (``DIAGNOSTICS``: checkpoints,
shuffle, horizon, predictive coding, memory map) and writes the report, whose page then holds
every section. The stages run one after the other in this process (``experiments.runner``):
re-running skips those whose outputs are complete and continues where a killed run stopped.
"""

from __future__ import annotations

import functools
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
from l2world.experiments import outputs
from l2world.experiments.runner import Output, Stage, run_stages
from l2world.report.report import report
from l2world.run_config import build_run_config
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


def diagnostic(what: str, run: Path, sets: tuple, cfg, out: Path, threads: int = 0,
               log=print) -> bool:
    """One entry of DIAGNOSTICS (run, its evaluation sets); recorded in ``out/done.txt`` once
    it has run. One that cannot apply at this scale (trajectories too short for its T, too few
    trajectories per env) is skipped with its reason (False), so that a tiny smoke run still
    ends with a report (and it is tried again when the demo is re-run)."""
    fns = {"shuffle": diagnose_shuffle, "horizon": diagnose_horizon,
           "predictive-coding": diagnose_predictive, "memory-map": diagnose_memory}
    out.mkdir(parents=True, exist_ok=True)
    key = _key(what, run.name, sets)
    try:
        if what == "checkpoints":
            diagnose_checkpoints(run, list(sets), out, cfg, threads=threads)
        else:
            for d in sets:
                fns[what](run, d, out, cfg, threads=threads)
    except DiagnoseError as e:
        log(f"[demo] diagnostic {key} skipped: {e}")
        return False
    with open(out / "done.txt", "a") as f:
        f.write(key + "\n")
    return True


def _key(what: str, run: str, sets) -> str:
    return f"{what} {run} {' '.join(Path(d).name for d in sets)}"


def _recorded(done: Path, key: str) -> bool:
    return done.is_file() and key in done.read_text().splitlines()


def demo(out: str | Path = "demo-out", scale: float = 1 / 16, eval_scale: float = 0.5,
         presets=("cartpole", "cpu"), overrides=(), seed: int = 0, workers: int = 2,
         progress: bool = True, diagnostics: bool = True) -> Path:
    out = Path(out)
    t0 = time.perf_counter()
    # one seed fixes every stage: data, model initialisation, batch order and windows
    cfg = build_run_config("l2world-raw", presets, [f"optim.seed={seed}",
                                                    f"keep_every={KEEP_EVERY}", *overrides])
    data = {name: out / "data" / name for name in (*TRAIN_SETS, *EVAL_SETS)}
    runs = {name: out / "runs" / name for name in TRAIN_SETS}
    res, diag = out / "results", out / "diagnostics"
    stages = [Stage(f"data {name}", generate_cartpole,
                    (name, data[name], scale if name in TRAIN_SETS else eval_scale, seed,
                     workers), {"progress": progress}, outputs=(outputs.dataset(data[name]),))
              for name in data]
    stages += [Stage(f"train {name}", train, (cfg, data[name], runs[name]),
                     {"progress": progress}, (f"data {name}",),
                     (outputs.trained(runs[name], cfg.optim, data[name]),)) for name in runs]
    stages += [Stage(f"evaluate {name} on {ev}", evaluate, (runs[name], data[ev], res),
                     {"progress": progress}, (f"train {name}", f"data {ev}"),
                     (outputs.evaluated(res, runs[name], data[ev]),))
               for name in runs for ev in EVAL_SETS]
    for what, run, sets, dcfg in DIAGNOSTICS if diagnostics else ():
        key = _key(what, run, sets)
        stages.append(Stage(f"diagnostic {key}", diagnostic,
                            (what, runs[run], tuple(data[d] for d in sets), dcfg, diag,
                             cfg.runtime.threads),
                            inputs=(f"train {run}", *(f"data {d}" for d in sets)),
                            outputs=(Output(diag, functools.partial(_recorded,
                                                                    diag / "done.txt", key)),)))
    sources = [res] + ([diag] if diagnostics else [])
    # the report comes last, redone when a results or diagnostics file is newer than its page
    stages.append(Stage("report", report, (sources, out / "report"),
                        inputs=tuple(s.name for s in stages),
                        outputs=(outputs.report(out / "report" / "report.html", sources),)))
    run_stages(stages, jobs=1, threads=None,
               log=lambda m: print(f"[demo] {m} ({time.perf_counter() - t0:.0f} s)"))
    path = out / "report" / "report.md"
    print(f"[demo] done in {time.perf_counter() - t0:.0f} s; report: {path}")
    return path
