"""``l2world diagnose shuffle`` (paper Sec. 4, "EL is more sensitive to context perturbations
than ER"): permute a fraction of the observations inside the context, actions kept in place,
and measure how much the one-step prediction of o_{T+1} loses against the intact context.

For context length T and fraction f, m = round(f (T - 1)) of the positions 1..T-1 of each
trajectory are drawn and their observations rotated among them (each drawn position gets the
observation of another drawn one, so all m move; m < 2 moves nothing). o_T, the input of the
prediction, stays in place: shuffling it would measure a corrupted input, not the use of the
context. paper: "randomly shuffle 20% or 50% of the observations within contexts"; here: also
which ones are excluded (o_T) and how they are permuted (a rotation), which the paper leaves open.

The loss per trajectory is intact - shuffled for PSNR (changed - intact for MSE; positive =
worse); per env averaged first, then the mean and 95 % CI over envs, seen and unseen apart.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from l2world.eval.diagnose.common import (DiagnoseError, env_summary, header, loss, open_eval,
                                          pick_metric, result_path, write_result)
from l2world.eval.rollout import at, stream_rollouts
from l2world.models.base import WorldModel


@dataclass(frozen=True)
class ShuffleConfig:
    fractions: tuple[float, ...] = (0.2, 0.5)  # f: fraction of the context's observations moved
    contexts: tuple[int, ...] = (10, 100, 1000)  # T (those < L)
    metric: str | None = None  # None: psnr, else mse, else latent_mse
    batch_size: int = 64  # trajectories per batch
    max_trajectories: int = 0  # 0: all of the set
    seed: int = 0  # eval seed: the permutations, and part of the results key

    def __post_init__(self):
        object.__setattr__(self, "fractions", tuple(sorted(set(map(float, self.fractions)))))
        object.__setattr__(self, "contexts", tuple(sorted(set(map(int, self.contexts)))))
        if not self.fractions or not all(0 <= f <= 1 for f in self.fractions):
            raise DiagnoseError(f"shuffle fractions must be in [0, 1], got {self.fractions}")
        if not self.contexts or self.contexts[0] < 1:
            raise DiagnoseError(f"shuffle contexts must be >= 1, got {self.contexts}")
        if self.batch_size < 1 or self.max_trajectories < 0:
            raise DiagnoseError("shuffle batch_size must be >= 1 and max_trajectories >= 0")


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
    for a in range(0, n, cfg.batch_size):
        idx = np.arange(a, min(a + cfg.batch_size, n))
        x = o.batch(idx, contexts[-1] + 1)
        stream, _ = stream_rollouts(o.model, x)
        metric = pick_metric(stream, cfg.metric)
        for T in contexts:
            intact[T].append(stream[metric][:, T - 1])
        keys = o.observation_keys(x)
        for f in cfg.fractions:
            for T in contexts:
                perm = context_permutation(len(idx), T, f, rng)
                shuffled[f, T].append(shuffled_errors(o.model, x, keys, T, perm)[metric])
    seen = np.isin(envs, list(o.train_ids))
    rows = []
    for f in cfg.fractions:
        for T in contexts:
            a, b = np.concatenate(intact[T]), np.concatenate(shuffled[f, T])
            m = int(round(f * (T - 1)))
            rows.append({"fraction": f, "T": T, "moved": m if m >= 2 else 0,
                         "loss": env_summary(envs, seen, loss(metric, a, b)),
                         "intact": env_summary(envs, seen, a),
                         "shuffled": env_summary(envs, seen, b)})
    payload = {**header("shuffle", o, cfg.seed, asdict(cfg), command), "metric": metric,
               "n_trajectories": int(n), "rows": rows}
    path = result_path(out, "shuffle", o.name, payload["dataset"], o.step, cfg.seed)
    return write_result(path, payload)
