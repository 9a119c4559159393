"""Revisits in a trajectory: for every step, the most recent earlier step with the same
(observation, action), the key of the content-recall learner (``eval.references``).

A target o_{t+1} is *recallable* when some s < t had o_s == o_t and a_s == a_t: a model that
remembers what followed step s can copy o_{s+1}. The lag t - s says how much memory that needs;
``recall_lag`` is -1 where no earlier step matches ("new"). Observations match when their bytes
are equal, so this is meant for exactly repeating views (top-down cells, raw vectors of a
deterministic renderer), not for noisy frames.
"""

from __future__ import annotations

import numpy as np

OLD_LAG = 100  # a match more than this many steps back is "recallable-old"
TAGS = ("new", "recent", "old")  # no earlier match; match within OLD_LAG steps; older match


def recall_lag(obs: np.ndarray, action: np.ndarray) -> np.ndarray:
    """obs [T, ...], action [T] of one trajectory -> lag [T] int64: t - s for the most recent
    s < t with (obs_s, a_s) == (obs_t, a_t), -1 where there is none."""
    obs, action = np.asarray(obs), np.asarray(action)
    if obs.shape[0] != action.shape[0]:
        raise ValueError(f"obs has {obs.shape[0]} steps, action {action.shape[0]}")
    rows = np.ascontiguousarray(obs.reshape(obs.shape[0], -1))
    last: dict[bytes, int] = {}
    lag = np.full(obs.shape[0], -1, dtype=np.int64)
    for t in range(obs.shape[0]):
        key = rows[t].tobytes() + int(action[t]).to_bytes(4, "little", signed=True)
        s = last.get(key)
        if s is not None:
            lag[t] = t - s
        last[key] = t
    return lag


def recall_tag(lag: np.ndarray, old_lag: int = OLD_LAG) -> np.ndarray:
    """lag [...] (from ``recall_lag``) -> tag index [...] into TAGS."""
    lag = np.asarray(lag)
    return np.where(lag < 0, 0, np.where(lag > old_lag, 2, 1)).astype(np.int64)


def revisit_stats(obs: np.ndarray, action: np.ndarray, t_min: int = 0,
                  old_lag: int = OLD_LAG) -> dict[str, float]:
    """obs [N, T, ...], action [N, T] -> the fraction of targets (positions t >= t_min with a
    successor, t < T - 1) in each tag: {"new", "recent", "old"}."""
    counts = np.zeros(len(TAGS))
    for o, a in zip(obs, action):
        tags = recall_tag(recall_lag(o, a), old_lag)[t_min:o.shape[0] - 1]
        counts += np.bincount(tags, minlength=len(TAGS))
    total = max(counts.sum(), 1)
    return {tag: float(c / total) for tag, c in zip(TAGS, counts)}
