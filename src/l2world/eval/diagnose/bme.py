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
from l2world.eval.diagnose.cli import config_of, shown
from l2world.eval.diagnose.common import (DiagnoseError, env_summary, header, open_eval,
                                          result_path, write_result)
from l2world.eval.diagnose.figures import SPLIT_NAMES, cell, label, md_table
from l2world.eval.diagnose.registry import Diagnostic, per_dataset, register_diagnostic
from l2world.eval.evaluate import evaluate
from l2world.eval.results import read_results


@dataclass(frozen=True, kw_only=True)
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


def _arguments(p) -> None:
    p.add_argument("--t-min", type=int, help="the model's error at t >= this (default "
                   f"{shown(BMEConfig, 't_min')})")
    p.add_argument("--transitions", type=int,
                   help=f"transitions per env (default {shown(BMEConfig, 'transitions')})")


def _config(a) -> BMEConfig:
    return config_of(BMEConfig, a)


def plot_bme_results(results, path) -> None:
    # the report's own BME scatter, so that both figures read alike; imported when drawing
    # only (the figure is the report's; running the diagnostic does not need it)
    from l2world.report.report import plot_bme
    plot_bme([{"dataset": r["dataset"], "train_set": label(r), "bme": np.array(r["bme"]),
               "error": np.array(r["error"]), "seen": np.array(r["seen"], bool)}
              for r in results], path)


def table_bme(results) -> list[str]:
    rows = []
    for r in results:
        for split in SPLIT_NAMES:
            if split in r["bme_summary"]:
                b, e = r["bme_summary"][split], r["error_summary"][split]
                rows.append([label(r), r["dataset"], split, b["n_envs"], cell(b["mean"], b["ci"]),
                             cell(e["mean"], e["ci"]), f"{r['fraction_below'][split]:.2f}"])
    return md_table(["run", "dataset", "split", "envs", "BME", "model error", "envs below BME"],
                    rows)


register_diagnostic(Diagnostic(
    name="bme", rank=60, title="best-matching error (cart-pole)",
    help="cart-pole: best-matching error against the model's error per env",
    about="Per environment the best-matching error (the best training env's true simulator on "
          "its trajectories) against the model's one-step error late in the context; below the "
          "diagonal the model beats every training environment (EL).",
    add_arguments=_arguments, run=per_dataset(diagnose_bme, _config), plot=plot_bme_results,
    table=table_bme, metric=False))
