"""``l2world diagnose shuffle`` (paper Sec. 4, "EL is more sensitive to context perturbations
than ER"): permute a fraction of the observations inside the context, actions kept in place,
and measure how much the one-step prediction of o_{T+1} loses against the intact context.

For context length T, each trajectory is scored at ``positions`` targets o_{p+1}, p spread
evenly over [T - 1, L - 2] (p = T - 1: the prefix o_1..o_T), each predicted from a fresh state
fed the T steps o_{p-T+1..p}, once intact and once shuffled: for fraction f, m = round(f (T - 1))
of the window's first T - 1 observations are drawn and rotated among them (each drawn position
gets the observation of another drawn one, so all m move; m < 2 moves nothing). o_p, the input
of the prediction, stays in place: shuffling it would measure a corrupted input, not the use of
the context. paper: "randomly shuffle 20% or 50% of the observations within contexts"; here:
also which ones are excluded (o_p) and how they are permuted (a rotation), which the paper leaves
open; and many windows per trajectory, not one, so that the interval can resolve the EL-vs-ER
contrast (one position of 16 trajectories could not: docs/results.md).

The loss per window is intact - shuffled for PSNR (changed - intact for MSE; positive = worse);
per env averaged first (its trajectories and positions), then the mean and 95 % CI over envs,
seen and unseen apart. Cost: (1 + len(fractions)) x T steps per window.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from l2world.eval.diagnose.cli import config_of, shown
from l2world.eval.diagnose.common import (DiagnoseError, env_summary, header, loss, open_eval,
                                          pick_metric, result_path, write_result)
from l2world.eval.diagnose.figures import SPLIT_NAMES, cell, label, loss_panels, md_table
from l2world.eval.diagnose.registry import Diagnostic, per_dataset, register_diagnostic
from l2world.eval.rollout import at
from l2world.models.base import WorldModel


@dataclass(frozen=True, kw_only=True)
class ShuffleConfig:
    fractions: tuple[float, ...] = (0.2, 0.5)  # f: fraction of the context's observations moved
    contexts: tuple[int, ...] = (10, 100, 1000)  # T (those < L)
    metric: str | None = None  # None: psnr, else mse, else latent_mse
    batch_size: int = 64  # trajectories per batch
    max_trajectories: int = 0  # 0: all of the set
    seed: int = 0  # eval seed: the permutations, and part of the results key
    positions: int = 8  # scored windows per trajectory and T (1: the prefix only)

    def __post_init__(self):
        object.__setattr__(self, "fractions", tuple(sorted(set(map(float, self.fractions)))))
        object.__setattr__(self, "contexts", tuple(sorted(set(map(int, self.contexts)))))
        if not self.fractions or not all(0 <= f <= 1 for f in self.fractions):
            raise DiagnoseError(f"shuffle fractions must be in [0, 1], got {self.fractions}")
        if not self.contexts or self.contexts[0] < 1:
            raise DiagnoseError(f"shuffle contexts must be >= 1, got {self.contexts}")
        if self.batch_size < 1 or self.max_trajectories < 0 or self.positions < 1:
            raise DiagnoseError("shuffle batch_size and positions must be >= 1 and "
                                "max_trajectories >= 0")


def context_permutation(n: int, T: int, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """[n, T] source index of every position of the shuffled context: m = round(f (T - 1)) of
    positions 0..T-2 (0-based) rotated among themselves per row; the rest, o_T included, map
    to themselves."""
    idx = np.tile(np.arange(T), (n, 1))
    m = int(round(fraction * (T - 1)))
    if m < 2:
        return idx
    for row in idx:
        sel = rng.choice(T - 1, m, replace=False)
        row[sel] = np.roll(sel, 1)
    return idx


def shuffle_context(x: dict, obs_keys, perm: np.ndarray) -> dict:
    """The first T steps of x {key: [B, L, ...]} with the observation keys taken at ``perm``
    [B, T] and every other key (actions, episode marks) in place."""
    rows = torch.arange(perm.shape[0])[:, None]
    p = torch.from_numpy(perm)
    T = perm.shape[1]
    return {k: (v[rows, p] if k in obs_keys else v[:, :T]) for k, v in x.items()}


@torch.no_grad()
def shuffled_errors(model: WorldModel, x: dict, obs_keys, T: int, perm: np.ndarray
                    ) -> dict[str, np.ndarray]:
    """{metric: [B]} of the prediction of o_{T+1} from the context o_1..o_T with observations
    taken at ``perm`` [B, T] (actions in place), from a fresh state."""
    xs = shuffle_context(x, obs_keys, perm)
    state = None
    for t in range(T):
        pred, state = model.step(at(xs, t), state)
    return {k: v.float().cpu().numpy().astype(np.float64)
            for k, v in model.errors(pred, at(x, T - 1), at(x, T)).items()}


def window_ends(T: int, L: int, positions: int) -> np.ndarray:
    """0-based positions p of the scored windows o_{p-T+1..p}: ``positions`` of them spread
    evenly over [T - 1, L - 2] (fewer where they would repeat)."""
    return np.unique(np.linspace(T - 1, L - 2, positions).round().astype(np.int64))


def windows(x: dict, T: int, ends: np.ndarray) -> dict:
    """x {key: [B, L, ...]} -> {key: [B * P, T + 1, ...]}: the steps p-T+1..p+1 of each end p
    (the context and its target), trajectory-major."""
    steps = torch.from_numpy(ends[:, None] - T + 1 + np.arange(T + 1))  # [P, T + 1]
    return {k: v[:, steps].flatten(0, 1) for k, v in x.items()}


def diagnose_shuffle(run, dataset, out, cfg: ShuffleConfig = ShuffleConfig(), checkpoint=None,
                     device: str = "cpu", threads: int = 0, command: str | None = None):
    o = open_eval(run, dataset, checkpoint, device, threads, cfg.seed)
    L = o.length
    contexts = [T for T in cfg.contexts if T < L]
    if not contexts:
        raise DiagnoseError(f"shuffle contexts {list(cfg.contexts)}: none fits {o.dataset}'s "
                            f"trajectories of {L} steps (T < L)")
    n = len(o.ds) if not cfg.max_trajectories else min(cfg.max_trajectories, len(o.ds))
    envs = o.env_ids()[:n]
    rng = np.random.default_rng([cfg.seed, 7])
    intact = {T: [] for T in contexts}
    shuffled = {(f, T): [] for f in cfg.fractions for T in contexts}
    metric = None
    ends = {T: window_ends(T, L, cfg.positions) for T in contexts}
    for a in range(0, n, cfg.batch_size):
        idx = np.arange(a, min(a + cfg.batch_size, n))
        x = o.batch(idx)
        keys = o.observation_keys(x)
        for T in contexts:
            xw = windows(x, T, ends[T])
            same = np.tile(np.arange(T), (len(idx) * len(ends[T]), 1))
            errors = shuffled_errors(o.model, xw, keys, T, same)
            metric = pick_metric(errors, cfg.metric)
            intact[T].append(errors[metric])
            for f in cfg.fractions:
                perm = context_permutation(len(same), T, f, rng)
                shuffled[f, T].append(shuffled_errors(o.model, xw, keys, T, perm)[metric])
    seen = np.isin(envs, list(o.train_ids))
    rows = []
    for f in cfg.fractions:
        for T in contexts:
            a, b = np.concatenate(intact[T]), np.concatenate(shuffled[f, T])
            env, flag = (np.repeat(v, len(ends[T])) for v in (envs, seen))
            m = int(round(f * (T - 1)))
            rows.append({"fraction": f, "T": T, "moved": m if m >= 2 else 0,
                         "positions": ends[T].tolist(),
                         "loss": env_summary(env, flag, loss(metric, a, b)),
                         "intact": env_summary(env, flag, a),
                         "shuffled": env_summary(env, flag, b)})
    payload = {**header("shuffle", o, cfg.seed, asdict(cfg), command), "metric": metric,
               "n_trajectories": int(n), "rows": rows}
    path = result_path(out, "shuffle", o.name, payload["dataset"], o.step, cfg.seed)
    return write_result(path, payload)


def _arguments(p) -> None:
    p.add_argument("--fractions", nargs="+", type=float, metavar="F",
                   help="fraction of the context's observations moved (default "
                   f"{shown(ShuffleConfig, 'fractions')})")
    p.add_argument("--contexts", nargs="+", type=int, metavar="T",
                   help=f"context lengths T (default {shown(ShuffleConfig, 'contexts')})")
    p.add_argument("--max-trajectories", type=int, help="0: all (default "
                   f"{shown(ShuffleConfig, 'max_trajectories')})")
    p.add_argument("--positions", type=int, metavar="P",
                   help="scored windows per trajectory and T (default "
                   f"{shown(ShuffleConfig, 'positions')}; 1: the prefix only)")


def _config(a) -> ShuffleConfig:
    return config_of(ShuffleConfig, a)


def _curves(r):
    for split in SPLIT_NAMES:
        for f in sorted({row["fraction"] for row in r["rows"]}):
            pts = [row for row in r["rows"] if row["fraction"] == f and split in row["loss"]]
            if pts:
                yield (f"{split} f={f:g}", [p["T"] for p in pts],
                       [p["loss"][split]["mean"] for p in pts],
                       [p["loss"][split]["ci"] for p in pts])


def plot_shuffle(results, path) -> None:
    loss_panels(results, path, _curves, "context length T", "lost to shuffling",
                "Context shuffling")


def table_shuffle(results) -> list[str]:
    contexts = sorted({row["T"] for r in results for row in r["rows"]})
    rows = []
    for r in results:
        for split in SPLIT_NAMES:
            for f in sorted({row["fraction"] for row in r["rows"]}):
                cells = {row["T"]: row["loss"][split] for row in r["rows"]
                         if row["fraction"] == f and split in row["loss"]}
                if cells:
                    rows.append([label(r), r["dataset"], split, f"{f:g}"] + [
                        cell(cells[T]["mean"], cells[T]["ci"]) if T in cells else ""
                        for T in contexts])
    return md_table(["run", "dataset", "split", "f"] + [f"T={T}" for T in contexts], rows)


register_diagnostic(Diagnostic(
    name="shuffle", rank=10, title="context shuffling",
    help="context observations shuffled (actions in place): the loss vs T",
    about="A fraction f of the first T-1 observations of a T-step context rotated among "
          "themselves, actions in place; the loss of the one-step prediction that follows "
          "against the intact context (positive = worse), at several windows per trajectory "
          "(the first one the prefix o_1..o_T). Paper: the EL model loses more than the ER "
          "model.",
    add_arguments=_arguments, run=per_dataset(diagnose_shuffle, _config), plot=plot_shuffle,
    table=table_shuffle))
