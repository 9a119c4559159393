"""Aggregation of long-form results: error vs context length T in log-spaced bins, mean and
95 % confidence interval over environments (each env's errors are averaged first; the
statistics themselves are ``eval.stats``)."""

from __future__ import annotations

import numpy as np

from l2world.eval.stats import env_mean_ci, log_bins, mean_ci, per_env_mean

__all__ = ["bme_pairs", "env_mean_ci", "env_of", "error_in_range", "error_vs_context", "groups",
           "log_bins", "mean_ci", "per_env_mean", "select"]


def select(res: dict, metric: str, k: int = 1) -> np.ndarray:
    """Row mask of ``metric`` at horizon k (per-env rows, k = -1, always; files without a k
    column hold one-step rows only)."""
    m = res["metric"] == metric
    if "k" in res:
        m &= (res["k"] == k) | (res["k"] < 0)
    elif k != 1:
        m &= False
    return m


def env_of(res: dict, rows) -> np.ndarray:
    """The env of each row, as ints where ``read_results`` gave them (sorting ints is far
    faster than sorting names), else the ids themselves."""
    return res["env_code" if "env_code" in res else "env_id"][rows]


def groups(res: dict, metric: str = "mse", k: int = 1):
    """Yield ((model, train_set, dataset), row indices) of the rows of ``metric`` at horizon k,
    in the order the groups first appear."""
    idx = np.nonzero(select(res, metric, k))[0]
    if not len(idx):
        return
    if "group" in res:
        code = res["group"][idx]
    else:
        keys = np.array([f"{a}\t{b}\t{c}" for a, b, c in
                         zip(res["model"][idx], res["train_set"][idx], res["dataset"][idx])],
                        dtype=object)
        code = np.unique(keys, return_inverse=True)[1].ravel()
    uniq, first = np.unique(code, return_index=True)
    order = np.argsort(code, kind="stable")
    bounds = np.searchsorted(code[order], uniq)
    bounds = np.append(bounds, len(code))
    for j in np.argsort(first):
        rows = np.sort(idx[order[bounds[j]:bounds[j + 1]]])
        r = rows[0]
        yield (res["model"][r], res["train_set"][r], res["dataset"][r]), rows


def error_vs_context(res: dict, per_octave: int = 2, metric: str = "mse", k: int = 1
                     ) -> list[dict]:
    """One curve per (model, dataset) at horizon k: T bin centres, mean error and CI
    half-width over envs (k > 1 rows exist only at the evaluated T, so its bins hold those).
    Rows at T = 0 (no context, as in the theory lab's results) get their own bin, centred at
    0.5 so that log axes keep it."""
    curves = []
    for (model, train_set, dataset), rows in groups(res, metric, k):
        t, v, env = res["t"][rows], res["value"][rows], env_of(res, rows)
        edges = log_bins(int(t.max()), per_octave)
        if t.min() == 0:
            edges = np.concatenate([[0], edges])
        which = np.digitize(t, edges) - 1
        centre, mean, half, n_env = [], [], [], []
        for b in range(len(edges) - 1):
            sel = which == b
            if not sel.any():
                continue
            _, env_means = per_env_mean(env[sel], v[sel])
            mu, h = mean_ci(env_means)
            centre.append(float(np.sqrt(edges[b] * (edges[b + 1] - 1))) if edges[b] else 0.5)
            mean.append(mu), half.append(h), n_env.append(len(env_means))
        curves.append({"model": model, "train_set": train_set, "dataset": dataset,
                       "T": np.array(centre), "mean": np.array(mean), "ci": np.array(half),
                       "n_envs": np.array(n_env), "seen_fraction": float(res["seen"][rows].mean())})
    return curves


def error_in_range(res: dict, t_lo: int, t_hi: int, metric: str = "mse", k: int = 1) -> dict:
    """{(model, train_set, dataset): (mean, ci, n_envs)} of the metric for T in [t_lo, t_hi]."""
    out = {}
    for key, rows in groups(res, metric, k):
        t = res["t"][rows]
        sel = rows[(t >= t_lo) & (t <= t_hi)]
        if len(sel):
            out[key] = env_mean_ci(env_of(res, sel), res["value"][sel])
    return out


def bme_pairs(res: dict, t_min: int = 101) -> list[dict]:
    """Per (model, dataset): per env, BME and the model's mean error at T >= t_min."""
    pairs = []
    for key, rows in groups(res):
        late = rows[res["t"][rows] >= t_min]
        envs, err = per_env_mean(res["env_id"][late], res["value"][late])
        b = (res["metric"] == "bme") & (res["model"] == key[0]) & (res["dataset"] == key[2])
        bme = dict(zip(res["env_id"][b].tolist(), res["value"][b].tolist()))
        seen = dict(zip(res["env_id"][b].tolist(), res["seen"][b].tolist()))
        keep = np.array([e in bme for e in envs.tolist()], dtype=bool)
        pairs.append({"model": key[0], "train_set": key[1], "dataset": key[2],
                      "env_id": envs[keep], "error": err[keep],
                      "bme": np.array([bme[e] for e in envs[keep].tolist()]),
                      "seen": np.array([seen[e] for e in envs[keep].tolist()], dtype=bool)})
    return pairs
