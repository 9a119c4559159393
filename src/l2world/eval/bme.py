"""Best-matching error (paper Sec. 4.1): for each evaluation environment, the smallest one-step
error that the ground-truth simulator of any training environment achieves on that env's
trajectories (prediction from the true state and action), in the same normalised units as the
model's error (docs/metrics.md)."""

from __future__ import annotations

import numpy as np

from l2world.envs.cartpole import cartpole_step
from l2world.data.spec import CARTPOLE_OBS_SCALE as OBS_SCALE


def transitions(obs, action, terminated, max_n: int | None = None):
    """Valid (s_t, a_t, s_{t+1}) of trajectories obs [N, T, 4], flattened; the first max_n."""
    valid = ~terminated[:, :-1]
    s, a, s1 = obs[:, :-1][valid], action[:, :-1][valid], obs[:, 1:][valid]
    if max_n is not None:
        s, a, s1 = s[:max_n], a[:max_n], s1[:max_n]
    return s.astype(np.float64), a.astype(np.int64), s1.astype(np.float64)


def simulator_errors(s, a, s1, params: np.ndarray, chunk: int = 512) -> np.ndarray:
    """Normalised one-step MSE of each candidate simulator params [E, 4] on transitions
    s, a, s1 ([n, 4], [n], [n, 4]) -> [E]."""
    scale = np.asarray(OBS_SCALE)
    n, out = len(s), np.empty(len(params))
    for c in range(0, len(params), chunk):
        p = params[c:c + chunk]
        e = len(p)
        pred = cartpole_step(np.tile(s, (e, 1)), np.tile(a, e), np.repeat(p, n, axis=0))
        err = (((pred - np.tile(s1, (e, 1))) / scale) ** 2).mean(-1)
        out[c:c + e] = err.reshape(e, n).mean(-1)
    return out


def best_matching_error(obs, action, terminated, env_index, train_params,
                        max_transitions: int = 256, screen_transitions: int = 32,
                        candidates: int = 256) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per evaluation env (unique values of env_index [N]): (env values, BME, best training env).

    With many training envs, each is first scored on ``screen_transitions`` transitions and
    only the best ``candidates`` are scored on all ``max_transitions``; with at most
    ``candidates`` training envs (1-env, 4-envs, 16-envs) the search is exhaustive.
    """
    envs = np.unique(env_index)
    bme, best = np.empty(len(envs)), np.empty(len(envs), dtype=np.int64)
    for i, e in enumerate(envs):
        rows = env_index == e
        s, a, s1 = transitions(obs[rows], action[rows], terminated[rows], max_transitions)
        pool = np.arange(len(train_params))
        if len(pool) > candidates:
            n = screen_transitions
            screen = simulator_errors(s[:n], a[:n], s1[:n], train_params)
            pool = np.argsort(screen)[:candidates]
        err = simulator_errors(s, a, s1, train_params[pool])
        best[i] = pool[int(np.argmin(err))]
        bme[i] = err.min()
    return envs, bme, best
