"""``l2world diagnose horizon`` (beyond the paper): how far back the model really reads.

It runs the horizon control of ``l2world evaluate --restart W --restart-from T --restart-stride
N`` (``eval.evaluate.restart_errors``): at the same positions t, the one-step prediction with the
whole context o_1..o_t against the model restarted w steps before t (context o_{t-w+1..t}),
for every w of ``windows`` shorter than the trajectories, and summarises ``eval.control``'s
paired differences as the metric lost against the full context (positive = the restarted
model is worse), mean and 95 % CI over environments, seen and unseen apart. All w are scored
at the same positions t >= ``t_min`` (default: the largest w), so that the rows compare. A
model that learns in context loses more as w shrinks; one that reads only its last few frames
loses nothing once w covers them.

The evaluation's results go to ``OUT/horizon-results/`` (a results file of ``l2world
evaluate``, read by ``l2world report`` too).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from l2world.eval.control import horizon_control
from l2world.eval.diagnose.cli import config_of, shown
from l2world.eval.diagnose.common import (SPLITS, DiagnoseError, header, open_eval,
                                          pick_metric, result_path, write_result)
from l2world.eval.diagnose.figures import SPLIT_NAMES, cell, label, loss_panels, md_table
from l2world.eval.diagnose.registry import Diagnostic, per_dataset, register_diagnostic
from l2world.eval.evaluate import evaluate
from l2world.eval.metrics import metric_info
from l2world.eval.results import read_results


@dataclass(frozen=True, kw_only=True)
class HorizonConfig:
    windows: tuple[int, ...] = (1, 10, 100, 1000)  # w: steps of context the restart keeps
    t_min: int = 0  # first scored position t (0: the largest w that fits)
    stride: int = 10  # every stride-th position
    metric: str | None = None  # None: psnr, else mse, else latent_mse
    batch_size: int = 512
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "windows", tuple(sorted(set(map(int, self.windows)))))
        if not self.windows or self.windows[0] < 1:
            raise DiagnoseError(f"horizon windows must be >= 1, got {self.windows}")
        if self.t_min < 0 or self.stride < 1 or self.batch_size < 1:
            raise DiagnoseError("horizon t_min must be >= 0, stride and batch_size >= 1")


def _subset(res: dict, mask: np.ndarray) -> dict:
    return {k: v[mask] for k, v in res.items()}


def diagnose_horizon(run, dataset, out, cfg: HorizonConfig = HorizonConfig(), checkpoint=None,
                     device: str = "cpu", threads: int = 0, command: str | None = None):
    o = open_eval(run, dataset, checkpoint, device, threads, cfg.seed)
    L = o.length
    windows = [w for w in cfg.windows if w < L - 1]
    if not windows:
        raise DiagnoseError(f"horizon windows {list(cfg.windows)}: none fits {o.dataset}'s "
                            f"trajectories of {L} steps (w < L - 1)")
    t_min = cfg.t_min or max(windows)
    path = evaluate(run, dataset, Path(out) / "horizon-results", batch_size=cfg.batch_size,
                    checkpoint=checkpoint, device=device, progress=False, restarts=windows,
                    restart_t_min=t_min, restart_stride=cfg.stride, threads=threads,
                    contexts=(1,), horizons=(1,), seed=cfg.seed)
    res = read_results([path])
    metric = pick_metric([m for m in dict.fromkeys(res["metric"].tolist()) if "@" not in m],
                         cfg.metric)
    sign = metric_info(metric).sign  # full - restarted is a loss for PSNR
    rows = []
    for flag, split in SPLITS:
        sub = _subset(res, res["seen"].astype(bool) == flag)
        if not (sub["metric"] == metric).any():
            continue
        for r in horizon_control(sub, metric, windows):
            rows.append({"split": split, "w": r["w"], "loss": sign * r["mean"], "ci": r["ci"],
                         "full": r["full"], "restarted": r["restarted"], "n_envs": r["n_envs"],
                         "n_pairs": r["n_pairs"]})
    payload = {**header("horizon", o, cfg.seed, {**asdict(cfg), "t_min": t_min}, command),
               "metric": metric, "windows": windows,
               "skipped_windows": [w for w in cfg.windows if w not in windows],
               "results_file": str(path), "rows": rows}
    out_path = result_path(out, "horizon", o.name, payload["dataset"], o.step, cfg.seed)
    return write_result(out_path, payload)


def _arguments(p) -> None:
    p.add_argument("--windows", nargs="+", type=int, metavar="W",
                   help="restart windows w: steps of context kept (default "
                   f"{shown(HorizonConfig, 'windows')})")
    p.add_argument("--restart-from", type=int, metavar="T",
                   help="first scored position (default: the largest w that fits)")
    p.add_argument("--restart-stride", type=int, metavar="N",
                   help=f"every N-th position (default {shown(HorizonConfig, 'stride')})")


def _config(a) -> HorizonConfig:
    return config_of(HorizonConfig, a, {"t_min": "restart_from", "stride": "restart_stride"})


def _curves(r):
    for split in SPLIT_NAMES:
        pts = [row for row in r["rows"] if row["split"] == split]
        if pts:
            yield (split, [p["w"] for p in pts], [p["loss"] for p in pts],
                   [p["ci"] for p in pts])


def plot_horizon(results, path) -> None:
    loss_panels(results, path, _curves, "restart window w (steps of context kept)",
                "lost against full context", "Horizon control")


def table_horizon(results) -> list[str]:
    rows = [[label(r), r["dataset"], x["split"], x["w"], cell(x["loss"], x["ci"]),
             f"{x['full']:.4g}", f"{x['restarted']:.4g}", x["n_envs"]]
            for r in results for x in r["rows"]]
    return md_table(["run", "dataset", "split", "w", f"{results[0]['metric']} lost",
                     "full context", "restarted", "envs"], rows)


register_diagnostic(Diagnostic(
    name="horizon", rank=20, title="how far back the model reads",
    help="the model restarted w steps back: the metric lost against full context",
    about="The model restarted w steps before each scored position t (context o_(t-w+1..t) "
          "only) against the full context o_1..o_t, at the same positions: the metric lost "
          "(positive = worse). A model that learns in context loses more as w shrinks; one "
          "that reads only its last frames loses nothing once w covers them.",
    add_arguments=_arguments, run=per_dataset(diagnose_horizon, _config), plot=plot_horizon,
    table=table_horizon))
