"""``l2world diagnose bme`` (paper Sec. 4.1, the cart-pole family's plug-in): per evaluation
environment, the best-matching error (``eval.bme``: the smallest one-step error that the true
simulator of any training environment makes on that env's trajectories) against the model's
own one-step error at T > ``t_min`` - 1. A model below the BME on unseen envs predicts better
than any environment it was trained on could: it learned the new env in context (EL); one at
or above it at most recognises a training env (ER).

It needs the simulator, so only cart-pole sets qualify. The evaluation's results go to
``OUT/bme-results/``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from l2world.eval.aggregate import bme_pairs
from l2world.eval.diagnose.common import (DiagnoseError, env_summary, header, open_eval,
                                          result_path, write_result)
from l2world.eval.evaluate import evaluate
from l2world.eval.results import read_results


@dataclass(frozen=True)
class BMEConfig:
    t_min: int = 101  # the model's error at positions t >= t_min
    transitions: int = 256  # transitions per env scored by each simulator
    batch_size: int = 512
    seed: int = 0


def diagnose_bme(run, dataset, out, cfg: BMEConfig = BMEConfig(), checkpoint=None,
                 device: str = "cpu", threads: int = 0, command: str | None = None) -> Path:
    o = open_eval(run, dataset, checkpoint, device, threads, cfg.seed)
    if o.ds.manifest.get("kind") != "cartpole":
        raise DiagnoseError(f"bme is the cart-pole family's plug-in (it needs the simulator); "
                            f"{dataset} is a {o.ds.manifest.get('kind')!r} set")
    path = evaluate(run, dataset, Path(out) / "bme-results", cfg.batch_size, checkpoint,
                    cfg.transitions, device, progress=False, threads=threads, contexts=(1,),
                    horizons=(1,), seed=cfg.seed)
    pairs = [p for p in bme_pairs(read_results([path]), cfg.t_min) if len(p["bme"])]
    if not pairs:
        raise DiagnoseError(f"{path}: no env has both a BME and model errors at t >= "
                            f"{cfg.t_min}")
    p = pairs[0]
    below = p["error"] < p["bme"]
    payload = {**header("bme", o, cfg.seed, asdict(cfg), command), "metric": "mse",
               "results_file": str(path), "env_id": [str(e) for e in p["env_id"].tolist()],
               "seen": p["seen"].tolist(), "bme": p["bme"].tolist(),
               "error": p["error"].tolist(),
               "error_summary": env_summary(p["env_id"], p["seen"], p["error"]),
               "bme_summary": env_summary(p["env_id"], p["seen"], p["bme"]),
               "fraction_below": {s: float(np.mean(below[p["seen"] == f]))
                                  for f, s in ((True, "seen"), (False, "unseen"))
                                  if (p["seen"] == f).any()}}
    return write_result(result_path(out, "bme", o.name, payload["dataset"], o.step, cfg.seed),
                        payload)
