"""The package's one set of statistics over results (docs/metrics.md, "Aggregation").

Every reported number is a mean over **environments**: each environment's rows (trajectories,
positions) are averaged first, so an env with more trajectories weighs no more, and the
interval is the 95 % Student-t interval of the env means (t_{0.975, n-1} s / sqrt(n); exact for
few envs, where 1.96 s.e. would be too narrow: 4 envs give 3.18 s.e.). Context lengths are
binned with ``log_bins``. The theory lab (``l2world.theory``) uses the same intervals
(``mean_ci_along`` over seeds or envs) and bins.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

LEVEL = 0.95


def log_bins(t_max: int, per_octave: int = 2, start: int = 1) -> np.ndarray:
    """Bin edges [1, ..., t_max + 1) spaced evenly in log T (at least one integer per bin);
    ``start=0`` puts a bin [0, 1) first, for positions counted from 0 (the theory lab's t = 0,
    no context yet): ``log_bins(T - 1, 1, start=0)`` is 0, 1, 2, 4, ..., T."""
    edges = np.unique(np.round(2 ** np.arange(0, np.log2(t_max + 1) + 1e-9, 1 / per_octave)))
    edges = edges.astype(int)
    edges = np.unique(np.append(edges[edges <= t_max], t_max + 1))
    return np.concatenate([[0], edges]) if start == 0 else edges


def mean_ci(x: np.ndarray, level: float = LEVEL) -> tuple[float, float]:
    """Mean of the finite values of x [n] and the half-width of its t-interval (0 for one
    value, NaN mean for none)."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if len(x) < 2:
        return (float(x.mean()) if len(x) else np.nan), 0.0
    half = stats.t.ppf(0.5 + level / 2, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))
    return float(x.mean()), float(half)


def mean_ci_along(x: np.ndarray, axis: int = 0, level: float = LEVEL
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Mean of x along ``axis`` and the half-width of its t-interval (0 where there is one
    value): ``mean_ci`` for many curves at once, e.g. [n_envs, n_bins] -> [n_bins] each."""
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[axis]
    if n < 2:
        return x.mean(axis), np.zeros_like(x.mean(axis))
    half = stats.t.ppf(0.5 + level / 2, n - 1) * x.std(axis, ddof=1) / np.sqrt(n)
    return x.mean(axis), half


def per_env_mean(env: np.ndarray, value: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(envs [E] sorted, the mean of each env's values [E]) of rows env [n], value [n]."""
    envs, inv = np.unique(env, return_inverse=True)
    sums = np.bincount(inv, weights=value, minlength=len(envs))
    counts = np.bincount(inv, minlength=len(envs))
    return envs, sums / counts


def env_mean_ci(env: np.ndarray, value: np.ndarray, level: float = LEVEL
                ) -> tuple[float, float, int]:
    """(mean, CI half-width, number of envs) over environments of the per-env means."""
    _, means = per_env_mean(env, value)
    return (*mean_ci(means, level), len(means))
