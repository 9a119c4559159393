"""Aggregation of long-form results: error vs context length T in log-spaced bins, mean and
95 % confidence interval over environments (each env's errors are averaged first)."""

from __future__ import annotations

import numpy as np
from scipy import stats


def log_bins(t_max: int, per_octave: int = 2) -> np.ndarray:
    """Bin edges [1, ..., t_max + 1) spaced evenly in log T (at least one integer per bin)."""
    edges = np.unique(np.round(2 ** np.arange(0, np.log2(t_max + 1) + 1e-9, 1 / per_octave)))
    edges = edges.astype(int)
    return np.unique(np.append(edges[edges <= t_max], t_max + 1))


def mean_ci(x: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """Mean and the half-width of its t-based confidence interval (0 for a single value)."""
    x = x[np.isfinite(x)]
    if len(x) < 2:
        return (float(x.mean()) if len(x) else np.nan), 0.0
    half = stats.t.ppf(0.5 + level / 2, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))
    return float(x.mean()), float(half)


def per_env_mean(env: np.ndarray, value: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    envs, inv = np.unique(env, return_inverse=True)
    sums = np.bincount(inv, weights=value, minlength=len(envs))
    counts = np.bincount(inv, minlength=len(envs))
    return envs, sums / counts


def groups(res: dict, metric: str = "mse"):
    """Yield ((model, train_set, dataset), row mask) for rows of ``metric``."""
    m = res["metric"] == metric
    keys = np.array([f"{a}\t{b}\t{c}" for a, b, c in
                     zip(res["model"][m], res["train_set"][m], res["dataset"][m])], dtype=object)
    idx = np.nonzero(m)[0]
    for key in dict.fromkeys(keys.tolist()):
        yield tuple(key.split("\t")), idx[keys == key]


def error_vs_context(res: dict, per_octave: int = 2, metric: str = "mse") -> list[dict]:
    """One curve per (model, dataset): T bin centres, mean error and CI half-width over envs.
    Rows at T = 0 (no context, as in the theory lab's results) get their own bin, centred at
    0.5 so that log axes keep it."""
    curves = []
    for (model, train_set, dataset), rows in groups(res, metric):
        t, v, env = res["t"][rows], res["value"][rows], res["env_id"][rows]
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


def error_in_range(res: dict, t_lo: int, t_hi: int, metric: str = "mse") -> dict:
    """{(model, train_set, dataset): (mean, ci, n_envs)} of the error for T in [t_lo, t_hi]."""
    out = {}
    for key, rows in groups(res, metric):
        t = res["t"][rows]
        sel = rows[(t >= t_lo) & (t <= t_hi)]
        if len(sel):
            _, env_means = per_env_mean(res["env_id"][sel], res["value"][sel])
            out[key] = (*mean_ci(env_means), len(env_means))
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
