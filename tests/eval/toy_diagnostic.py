"""A diagnostic in one file, as a contributor would add one (docs/metrics.md): the model's
one-step metric at the first ``--steps`` positions, per environment. Importing this module
registers it; ``l2world diagnose toy`` and the report then show it with no other edit."""

from dataclasses import asdict, dataclass

import numpy as np

from l2world.eval.diagnose.common import (env_summary, header, open_eval, pick_metric,
                                          result_path, write_result)
from l2world.eval.diagnose.figures import cell, label, md_table, panels, save
from l2world.eval.diagnose.registry import Diagnostic, per_dataset, register_diagnostic
from l2world.eval.rollout import stream_rollouts

HELP = "toy: the one-step metric over the first steps"


@dataclass(frozen=True)
class ToyConfig:
    steps: int = 4  # positions t = 1 .. steps
    metric: str | None = None
    seed: int = 0


def diagnose_toy(run, dataset, out, cfg: ToyConfig, checkpoint=None, device="cpu", threads=0,
                 command=None):
    o = open_eval(run, dataset, checkpoint, device, threads, cfg.seed)
    idx = np.arange(len(o.ds))
    errors = stream_rollouts(o.model, o.batch(idx, cfg.steps + 1))[0]  # {metric: [N, steps]}
    metric = pick_metric(errors, cfg.metric)
    envs = o.env_ids()
    seen = np.isin(envs, list(o.train_ids))
    payload = {**header("toy", o, cfg.seed, asdict(cfg), command), "metric": metric,
               "summary": env_summary(envs, seen, errors[metric].mean(1))}
    return write_result(result_path(out, "toy", o.name, payload["dataset"], o.step, cfg.seed),
                        payload)


def _arguments(p):
    p.add_argument("--steps", type=int, default=4, help="positions t = 1 .. STEPS")


def plot_toy(results, path):
    fig, (ax,) = panels(1)
    for i, r in enumerate(results):
        for j, (split, s) in enumerate(r["summary"].items()):
            ax.bar(2 * i + j, s["mean"], yerr=s["ci"], label=f"{label(r)} {split}")
    ax.legend(fontsize=7)
    save(fig, path)


def table_toy(results):
    return md_table(["run", "dataset", "split", "toy metric"],
                    [[label(r), r["dataset"], split, cell(s["mean"], s["ci"])]
                     for r in results for split, s in r["summary"].items()])


register_diagnostic(Diagnostic(
    name="toy", help=HELP, title="toy", about="The one-step metric at the first steps.",
    add_arguments=_arguments, plot=plot_toy, table=table_toy,
    run=per_dataset(diagnose_toy, lambda a: ToyConfig(a.steps, a.metric, a.seed))))
