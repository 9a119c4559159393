"""The horizon control of in-context learning (issue 8, docs/results.md): at the same
(trajectory, t), the one-step metric with the whole context o_1..o_t against the same model
restarted from a fresh state w steps before t (metric ``<metric>@w<w>``, ``l2world evaluate
--restart``). A model that reads only the last frames scores the same either way; one that
learns in context from older frames wins with the full context.

Per environment the paired difference full - restarted is averaged over its trajectories and
positions first; the mean and a 95 % t-interval are then taken over environments, as every other
curve here (``eval.aggregate``). Works on any metric where larger is better (PSNR) or smaller
(MSE): the sign is full - restarted either way, and the reader says which is a win.
"""

from __future__ import annotations

import re

import numpy as np

from l2world.eval.aggregate import groups, mean_ci, per_env_mean
from l2world.eval.results import ResultsError


def restart_windows(res: dict, metric: str = "psnr") -> list[int]:
    """The restart windows w that ``res`` holds for ``metric`` (metric names ``metric@w<w>``)."""
    pat = re.compile(re.escape(metric) + r"@w(\d+)$")
    found = {int(m.group(1)) for name in set(res["metric"].tolist())
             if (m := pat.match(name))}
    return sorted(found)


def _pair_keys(trajectory: np.ndarray, t: np.ndarray, t_max: int) -> np.ndarray:
    return trajectory.astype(np.int64) * (int(t_max) + 1) + t.astype(np.int64)


def horizon_control(res: dict, metric: str = "psnr", windows=None) -> list[dict]:
    """One row per (model, train_set, dataset, w) of long-form results ``res``
    (``eval.results.read_results``): mean and 95 % CI half-width over environments of the
    per-env mean of metric(full context) - metric@w at the same (trajectory, t); ``full`` and
    ``restarted`` are the env-averaged metric itself on those paired positions, ``n_envs`` the
    number of environments and ``n_pairs`` of paired rows, ``per_env`` {env: its mean
    difference} (to pair two models on the same envs). ``windows=None`` uses every w the
    results hold; a w asked for and absent raises ``ResultsError``."""
    have = restart_windows(res, metric)
    if windows is None:
        windows = have
    missing = sorted(set(windows) - set(have))
    if missing:
        raise ResultsError(f"no {metric}@w{missing[0]} rows in the results (windows present: "
                           f"{have or 'none'}; evaluate with --restart {' '.join(map(str, missing))})")
    full_groups = dict(groups(res, metric))
    out = []
    for w in windows:
        for key, rows in groups(res, f"{metric}@w{w}"):
            if key not in full_groups:
                raise ResultsError(f"{metric}@w{w} rows of {key} have no full-context {metric} rows")
            full = full_groups[key]
            t_max = max(res["t"][full].max(), res["t"][rows].max())
            fk = _pair_keys(res["trajectory"][full], res["t"][full], t_max)
            rk = _pair_keys(res["trajectory"][rows], res["t"][rows], t_max)
            order = np.argsort(fk, kind="stable")
            at = np.searchsorted(fk[order], rk)
            ok = at < len(fk)
            ok[ok] = fk[order][at[ok]] == rk[ok]
            if not ok.all():
                bad = np.nonzero(~ok)[0][0]
                raise ResultsError(
                    f"{metric}@w{w} row of {key} at trajectory {res['trajectory'][rows][bad]}, "
                    f"t {res['t'][rows][bad]} has no full-context {metric} row to pair with")
            v_full = res["value"][full][order][at]
            v_rest = res["value"][rows]
            env = res["env_id"][rows]
            envs, d_env = per_env_mean(env, v_full - v_rest)
            _, f_env = per_env_mean(env, v_full)
            _, r_env = per_env_mean(env, v_rest)
            mean, ci = mean_ci(d_env)
            out.append({"model": key[0], "train_set": key[1], "dataset": key[2], "metric": metric,
                        "w": w, "mean": mean, "ci": ci, "n_envs": len(d_env),
                        "n_pairs": int(len(rows)), "full": float(f_env.mean()),
                        "restarted": float(r_env.mean()),
                        "per_env": dict(zip(envs.tolist(), d_env.tolist()))})
    return out
