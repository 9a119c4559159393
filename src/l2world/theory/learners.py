"""The ideal ER and EL learners of Theorem 1, as functions of the context counts n(s, a, s').

Both modes see the context only through its counts (a sufficient statistic under the theorem's
i.i.d. uniform queries), so every learner here maps counts [R, S, A, S'] (R Monte-Carlo
contexts) to predictions p_hat(s' | s, a, C_T) [R, S, A, S'].

ER (paper Eq. 3): the environment-specific models p_hat_e are given ([E, S, A, S'], the
training envs' true tensors, or ``imperfect_models`` of them) and the context is only used to
recognise e. ``er_argmax`` is the recogniser the proof assumes (e_hat = argmax_e p_e(C_T));
``er_bayes`` is the posterior-weighted mixture of Eq. 3 with a uniform prior over E.

EL (paper Eq. 5): p_hat(s' | s, a) = (n(s, a, s') + beta) / (n(s, a) + beta |S|), the
in-context count estimate. beta = 0 (the default) is the plain estimate the proof bounds; where
n(s, a) = 0 it is undefined and we predict uniform 1/|S| (the beta -> infinity limit).

EL-bayes (``el_family``): the posterior mean of p_e0 under the family's own prior, the best
in-context learner for a *fresh* env of the family: (1 - w) P_base + w (n + c) / (n(s, a) + c |S|)
with c the Dirichlet concentration of D_e. Exact when w = 1 (then it is add-c smoothing; with
c = 1, Laplace's rule); for w < 1 it is the conjugate approximation that treats the counts as
draws of D_e.
"""

from __future__ import annotations

import numpy as np


def log_likelihoods(counts: np.ndarray, models: np.ndarray) -> np.ndarray:
    """log p_e(C_T) = sum n(s, a, s') log p_e(s' | s, a): counts [R, S, A, S'], models
    [E, S, A, S'] -> [R, E]."""
    return counts.reshape(len(counts), -1) @ np.log(models).reshape(len(models), -1).T


def recognise(counts: np.ndarray, models: np.ndarray) -> np.ndarray:
    """e_hat = argmax_e p_e(C_T) -> [R] (ties, e.g. at T = 0, go to the lowest index)."""
    return log_likelihoods(counts, models).argmax(-1)


def posterior(counts: np.ndarray, models: np.ndarray) -> np.ndarray:
    """p(e | C_T) under a uniform prior over E -> [R, E]."""
    ll = log_likelihoods(counts, models)
    w = np.exp(ll - ll.max(-1, keepdims=True))
    return w / w.sum(-1, keepdims=True)


def er_argmax(counts: np.ndarray, models: np.ndarray) -> np.ndarray:
    """p_hat_{e_hat} with e_hat = argmax_e p_e(C_T) -> [R, S, A, S']."""
    return models[recognise(counts, models)]


def er_bayes(counts: np.ndarray, models: np.ndarray) -> np.ndarray:
    """sum_e p(e | C_T) p_hat_e -> [R, S, A, S']."""
    w = posterior(counts, models)
    return (w @ models.reshape(len(models), -1)).reshape(len(counts), *models.shape[1:])


def el_counts(counts: np.ndarray, beta: float = 0.0) -> np.ndarray:
    """(n(s, a, s') + beta) / (n(s, a) + beta |S|), uniform where that is 0/0 -> [R, S, A, S']."""
    if beta < 0:
        raise ValueError(f"beta: must be >= 0, got {beta!r}")
    S = counts.shape[-1]
    num = counts + beta
    den = num.sum(-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1), 1.0 / S)


def el_family(counts: np.ndarray, base: np.ndarray, diversity: float,
              concentration: float) -> np.ndarray:
    """(1 - w) P_base + w (n + c) / (n(s, a) + c |S|): counts [R, S, A, S'], base [S, A, S']
    -> [R, S, A, S'] (see the module docstring)."""
    if not 0.0 <= diversity <= 1.0 or not concentration > 0:
        raise ValueError(f"need 0 <= diversity <= 1 and concentration > 0, got "
                         f"{diversity!r}, {concentration!r}")
    return (1 - diversity) * base + diversity * el_counts(counts, concentration)


def imperfect_models(train: np.ndarray, eps: float, seed: int = 0) -> np.ndarray:
    """p_hat_e = (1 - eps) p_e + eps * U_e, U_e ~ Dirichlet(1): an in-weights learner that has
    not converged (insight 3). train [E, S, A, S'] -> [E, S, A, S']; eps = 0 returns train."""
    if not 0.0 <= eps <= 1.0:
        raise ValueError(f"eps: must be in [0, 1], got {eps!r}")
    if eps == 0:
        return train
    E, S, A, S1 = train.shape
    noise = np.random.default_rng([seed, 3]).dirichlet(np.ones(S1), size=(E, S, A))
    return (1 - eps) * train + eps * noise
