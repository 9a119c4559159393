"""``l2world diagnose checkpoints`` (paper Sec. 4.1, "Over-training reduces generalization when
training environments are insufficient"): several saved checkpoints of one run evaluated side
by side on seen and unseen sets, the one-step error vs context length T per checkpoint.

The checkpoints are the run's snapshots (``runtime.keep_every``: ``RUN/snapshots/
step-NNNNNNN.pt``, each a real save at its own step) and its final ``RUN/ckpt.pt``; ``steps``
picks some of them. Each (checkpoint, set) is one ``l2world evaluate`` results file in
``OUT/checkpoints-results/`` (keyed by step, so they never overwrite each other); the summary
holds, per set and checkpoint, the error by T range and the curve vs T (mean, 95 % CI over
envs; ``eval.aggregate``), and the paired difference to the last checkpoint per env
(``vs_last``: the same envs, so a small consistent change shows through the envs' spread).
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from l2world.eval.aggregate import error_in_range, error_vs_context
from l2world.eval.diagnose.cli import config_of, shown
from l2world.eval.diagnose.common import (SPLITS, DiagnoseError, header, open_eval,
                                          pick_metric, result_path, tolist, write_result)
from l2world.eval.diagnose.figures import (SPLIT_NAMES, band, cell, log_limits, md_table,
                                           panels, save)
from l2world.eval.diagnose.registry import Diagnostic, register_diagnostic
from l2world.eval.evaluate import evaluate
from l2world.eval.metrics import metric_info
from l2world.eval.results import read_results
from l2world.eval.stats import mean_ci, per_env_mean

RANGES = ((1, 1), (2, 10), (11, 100), (101, 10**9))
SNAPSHOT = re.compile(r"step-(\d+)\.pt$")


def _range_name(a: int, b: int) -> str:
    return str(a) if a == b else (f">={a}" if b >= 10**9 else f"{a}-{b}")


@dataclass(frozen=True, kw_only=True)
class CheckpointsConfig:
    steps: tuple[int, ...] = ()  # checkpoint steps to evaluate; () = every snapshot + final
    contexts: tuple[int, ...] = (1, 10, 100, 1000, 10000)
    horizons: tuple[int, ...] = (1,)
    metric: str | None = None
    batch_size: int = 512
    seed: int = 0


def _rows(res: dict, metric: str, step: int, seen: bool) -> dict | None:
    """The rows of one checkpoint step and split (None: no rows of ``metric``)."""
    keep = (res["step"] == step) & (res["seen"].astype(bool) == seen)
    part = {k: v[keep] for k, v in res.items()}
    return part if (part["metric"] == metric).any() else None


def paired_difference(a: dict, b: dict, t_lo: int, t_hi: int, metric: str) -> list | None:
    """[mean, CI, n_envs] over envs of (env mean of a - env mean of b) for T in [t_lo, t_hi],
    on the envs both have: checkpoints compared on the same envs, so the spread between envs
    (wide with few of them) does not hide a consistent difference."""
    means = []
    for part in (a, b):
        sel = (part["metric"] == metric) & (part["t"] >= t_lo) & (part["t"] <= t_hi)
        if "k" in part:
            sel &= part["k"] == 1
        means.append(dict(zip(*(x.tolist() for x in per_env_mean(part["env_id"][sel],
                                                                    part["value"][sel])))))
    common = sorted(set(means[0]) & set(means[1]))
    if not common:
        return None
    return [*mean_ci(np.array([means[0][e] - means[1][e] for e in common])), len(common)]


def run_checkpoints(run) -> dict[int, Path]:
    """{step: checkpoint file} of a run: its snapshots and its final ckpt.pt."""
    run = Path(run)
    found = {int(m.group(1)): p for p in sorted((run / "snapshots").glob("step-*.pt"))
             if (m := SNAPSHOT.search(p.name))}
    final = run / "ckpt.pt"
    if final.is_file():
        step = int(torch.load(final, map_location="cpu", weights_only=False).get("step", -1))
        found.setdefault(step, final)
    if not found:
        raise DiagnoseError(f"{run}: no checkpoints (ckpt.pt or snapshots/step-*.pt)")
    return dict(sorted(found.items()))


def diagnose_checkpoints(run, datasets, out, cfg: CheckpointsConfig = CheckpointsConfig(),
                         device: str = "cpu", threads: int = 0, command: str | None = None
                         ) -> list[Path]:
    """One summary per evaluation set (keyed by the run's last evaluated step)."""
    have = run_checkpoints(run)
    steps = list(cfg.steps) or list(have)
    missing = [s for s in steps if s not in have]
    if missing:
        raise DiagnoseError(f"{run}: no checkpoint at step {missing[0]}; saved: "
                            f"{', '.join(map(str, have))} (train with --set keep_every=N)")
    if len(steps) < 2:
        print(f"note: {run} has one checkpoint ({steps[0]}); keep snapshots with "
              "--set keep_every=N to compare several")
    paths = []
    for ds in datasets:
        files = [evaluate(run, ds, Path(out) / "checkpoints-results", cfg.batch_size,
                          checkpoint=have[s], device=device, progress=False, threads=threads,
                          contexts=cfg.contexts, horizons=cfg.horizons, seed=cfg.seed)
                 for s in steps]
        res = read_results(files)
        metric = pick_metric([m for m in dict.fromkeys(res["metric"].tolist())
                              if m != "bme" and "@" not in m], cfg.metric)
        rows = []
        for s in steps:
            for flag, split in SPLITS:
                part = _rows(res, metric, s, flag)
                if part is None:
                    continue
                last = _rows(res, metric, steps[-1], flag)
                ranges = {_range_name(a, b): error_in_range(part, a, b, metric)
                          for a, b in RANGES}
                curve = error_vs_context(part, metric=metric)[0]
                rows.append({"step": s, "split": split, "checkpoint": str(have[s]),
                             "T": tolist(curve["T"]), "mean": tolist(curve["mean"]),
                             "ci": tolist(curve["ci"]), "n_envs": curve["n_envs"].tolist(),
                             "ranges": {r: list(next(iter(c.values()))) if c else None
                                        for r, c in ranges.items()},
                             "vs_last": {_range_name(a, b): paired_difference(part, last, a, b,
                                                                              metric)
                                         for a, b in RANGES}})
        o = open_eval(run, ds, have[steps[-1]], device, threads, cfg.seed)
        payload = {**header("checkpoints", o, cfg.seed, asdict(cfg), command), "metric": metric,
                   "steps": steps, "results_files": [str(f) for f in files], "rows": rows}
        paths.append(write_result(result_path(out, "checkpoints", o.name, payload["dataset"],
                                              o.step, cfg.seed), payload))
    return paths


def _arguments(p) -> None:
    p.add_argument("--steps", nargs="+", type=int, metavar="STEP",
                   help="checkpoint steps (default: every snapshot of keep_every + the final)")
    p.add_argument("--contexts", nargs="+", type=int, metavar="T",
                   help=f"context lengths T (default {shown(CheckpointsConfig, 'contexts')})")
    p.add_argument("--horizons", nargs="+", type=int, metavar="K",
                   help=f"horizons k (default {shown(CheckpointsConfig, 'horizons')})")


def _run(a, command: str) -> list[Path]:
    cfg = config_of(CheckpointsConfig, a)
    return diagnose_checkpoints(a.run, a.dataset, a.out, cfg, device=a.device,
                                threads=a.threads, command=command)


def plot_checkpoints(results, path) -> None:
    chosen = [(r, split) for r in results for split in SPLIT_NAMES
              if any(row["split"] == split for row in r["rows"])]
    fig, axes = panels(len(chosen))
    for ax, (r, split) in zip(axes, chosen):
        for row in (row for row in r["rows"] if row["split"] == split):
            band(ax, row["T"], row["mean"], row["ci"], label=f"step {row['step']}")
        log_y = not metric_info(r["metric"]).higher_is_better
        ax.set(xscale="log", xlabel="context length T", ylabel=r["metric"],
               yscale="log" if log_y else "linear",
               title=f"{r['run']} on {r['dataset']} ({split})")
        if log_y:
            log_limits(ax, [m for row in r["rows"] if row["split"] == split
                            for m in row["mean"]])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, title="checkpoint")
    fig.suptitle("Checkpoints side by side (mean, 95% CI over envs)")
    save(fig, path)


def table_checkpoints(results) -> list[str]:
    names = list(results[0]["rows"][0]["ranges"]) if results[0]["rows"] else []
    late = names[-1] if names else ""
    rows = [[r["run"], r["dataset"], x["split"], x["step"]] + [
        cell(*x["ranges"][n][:2]) if x["ranges"][n] else "" for n in names] + [
        cell(*x["vs_last"][late][:2]) if x.get("vs_last", {}).get(late) else ""]
        for r in results for x in r["rows"]]
    heads = [f"T{'' if n[0] == '>' else '='}{n}" for n in names]
    return md_table(["run", "dataset", "split", "step", *heads,
                     f"{heads[-1] if heads else ''} minus last step (paired per env)"], rows)


register_diagnostic(Diagnostic(
    name="checkpoints", rank=30, title="checkpoints of one run (transiency)",
    help="several checkpoints of one run side by side, seen and unseen",
    about="Several saved checkpoints (runtime.keep_every snapshots and the final one) of one "
          "run on seen and unseen environments. Paper: the early checkpoint of the 4-envs run "
          "generalises better to unseen envs than the over-trained one.",
    add_arguments=_arguments, run=_run, plot=plot_checkpoints, table=table_checkpoints,
    checkpoint=False))
