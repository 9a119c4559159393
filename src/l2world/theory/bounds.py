"""The right-hand sides of Theorem 1 and the family constants they use (paper appendix A).

Error measured (the theorem's left-hand side): for a prediction p_hat [S, A, S'],

    TV(p_hat, p_e0) = E_{(s,a) ~ mu} TV(p_hat(.|s,a), p_e0(.|s,a)),   mu uniform on S x A,

the average over queries q = (s, a) under the proof's query distribution mu (the proof bounds
E_q TV by Pinsker on Delta = E_q KL). ER's bound is on its expectation over contexts C_T; EL's
holds with probability 1 - delta, so we also check the (1 - delta) quantile over contexts.

Constants, over ordered pairs e1 != e2 of the environment-specific models p_hat_e:

    Delta(e1, e2) = E_q KL(p_hat_e1(.|q) || p_hat_e2(.|q)),  kappa(e1, e2) = max_q KL(...)
    alpha = max_{e1 != e2} sqrt(kappa / Delta)   (>= 1; 1 where |E| = 1 or all Delta = 0;
                                                 pairs with Delta <= 1e-12 count as equal)
    D     = max_{e1, e2} TV(p_hat_e1, p_hat_e2)   (the "diversity" term)
    BME   = min_e TV(p_hat_e, p_e0)               (best-matching error, per e0)

    ER bound = min(alpha / 3 * (|E| - 1) * T^-1/2, D) + BME
    EL bound = sqrt(2 |O| |S| |A| log(4 |O| / delta)) * T^-1/2,  stated for
               T > 4 |S|^2 |A|^2 log(4 |S| |A| / delta);  here |O| = |S|.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from l2world.theory.mdp import tv_per_query

# Block size of the pairwise passes, in float64 elements (~32 MB per temporary).
_BLOCK_ELEMENTS = 4_000_000
_SAME = 1e-12


@dataclass(frozen=True)
class Constants:
    """Family constants of Theorem 1 for one set of environment-specific models."""

    n_envs: int          # |E|
    alpha: float         # max_{e1 != e2} sqrt(kappa / Delta)
    max_tv: float        # D = max_{e1, e2} TV(p_e1, p_e2)
    min_delta: float     # min_{e1 != e2} Delta (how hard the closest pair is to tell apart)
    el_c: float          # sqrt(2 |O||S||A| log(4 |O| / delta)): EL bound = el_c / sqrt(T)
    el_t_min: float      # 4 |S|^2 |A|^2 log(4 |S||A| / delta): EL bound stated for T above
    delta: float

    def to_dict(self) -> dict:
        return asdict(self)


def _kl_blocks(models: np.ndarray):
    """Yield (rows, Delta [B, E], kappa [B, E]) of KL(models[i] || models[j]) over queries."""
    E = len(models)
    flat = models.reshape(E, -1, models.shape[-1])            # [E, K, S']
    logp = np.log(flat)
    neg_h = (flat * logp).sum(-1)                             # [E, K]
    K = flat.shape[1]
    step = max(1, _BLOCK_ELEMENTS // E)
    for b0 in range(0, E, step):
        rows = slice(b0, min(E, b0 + step))
        total = np.zeros((rows.stop - b0, E))
        kappa = np.zeros_like(total)
        for k in range(K):
            kl = neg_h[rows, k, None] - flat[rows, k] @ logp[:, k].T
            # clipped: the difference of two sums can round below 0 for near-identical envs
            np.maximum(kl, 0.0, out=kl)
            total += kl
            np.maximum(kappa, kl, out=kappa)
        yield rows, total / K, kappa


def pairwise_constants(models: np.ndarray) -> tuple[float, float, float]:
    """(alpha, D, min Delta) of models [E, S, A, S'] over all pairs, in blocks."""
    E = len(models)
    alpha2, min_delta = 1.0, np.inf
    for rows, delta, kappa in _kl_blocks(models):
        i = np.arange(rows.stop - rows.start)
        delta[i, i + rows.start] = np.inf       # e1 = e2 is not a pair
        min_delta = min(min_delta, float(np.where(delta > _SAME, delta, 0.0).min()))
        # Delta <= _SAME counts as identical envs: KL is a difference of two sums, so equal
        # tensors give rounding-level Deltas whose kappa / Delta would be noise
        ratio = np.divide(kappa, delta, out=np.zeros_like(kappa), where=delta > _SAME)
        alpha2 = max(alpha2, float(ratio.max()))
    flat = models.reshape(E, -1)
    max_tv = 0.0
    step = max(1, _BLOCK_ELEMENTS // max(1, flat.size))
    for b0 in range(0, E, step):
        # TV is symmetric: compare each block only with itself and later envs
        diff = np.abs(flat[b0:b0 + step, None, :] - flat[None, b0:, :]).sum(-1)
        max_tv = max(max_tv, float(diff.max()))
    n_queries = models.shape[1] * models.shape[2]
    return float(np.sqrt(alpha2)), 0.5 * max_tv / n_queries, float(min_delta)


def el_constant(n_states: int, n_actions: int, delta: float) -> float:
    n_obs = n_states
    return float(np.sqrt(2 * n_obs * n_states * n_actions * np.log(4 * n_obs / delta)))


def el_min_t(n_states: int, n_actions: int, delta: float) -> float:
    sa = n_states * n_actions
    return float(4 * sa ** 2 * np.log(4 * sa / delta))


def family_constants(models: np.ndarray, delta: float = 0.05) -> Constants:
    """Constants of models [E, S, A, S'] (the ER learner's p_hat_e) at confidence delta."""
    if not 0 < delta < 1:
        raise ValueError(f"delta: must be in (0, 1), got {delta!r}")
    E, S, A, _ = models.shape
    alpha, max_tv, min_delta = pairwise_constants(models)
    return Constants(E, alpha, max_tv, min_delta if np.isfinite(min_delta) else 0.0,
                     el_constant(S, A, delta), el_min_t(S, A, delta), delta)


def mean_tv_matrix(models: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """TV(models[e], targets[u]) averaged over queries: [E, ...], [U, ...] -> [U, E]."""
    out = np.empty((len(targets), len(models)))
    for u, p in enumerate(targets):
        out[u] = tv_per_query(models, p).mean((-2, -1))
    return out


def best_match(models: np.ndarray, targets: np.ndarray) -> dict[str, np.ndarray]:
    """Per target e0 [U, S, A, S'], the three "closest" training envs of the proof [U] each:
    ``bme_env`` = argmin_e TV(p_hat_e, p_e0) (its TV is the BME); ``rkl_env`` = the paper's
    e0_hat = argmin_e Delta(e, e0), Delta = E_q KL(p_hat_e || p_e0) (a reverse KL); and
    ``kl_env`` = e* = argmin_e E_q KL(p_e0 || p_hat_e) (a forward KL), the env argmax
    likelihood converges to as T grows, with its TV to p_e0 (``tv_kl_env``)."""
    tv = mean_tv_matrix(models, targets)
    logm = np.log(models).reshape(len(models), -1)
    flat = targets.reshape(len(targets), -1)
    mflat = models.reshape(len(models), -1)
    kl = (flat * np.log(flat)).sum(-1)[:, None] - flat @ logm.T     # [U, E], times |S||A|
    rkl = (mflat * logm).sum(-1)[None, :] - np.log(flat) @ mflat.T  # [U, E], times |S||A|
    kl_env = kl.argmin(-1)
    rows = np.arange(len(targets))
    return {"bme": tv.min(-1), "bme_env": tv.argmin(-1), "kl_env": kl_env,
            "rkl_env": rkl.argmin(-1), "tv_kl_env": tv[rows, kl_env]}


def er_bound(t, n_envs: int, alpha: float, max_tv: float, bme) -> np.ndarray:
    """min(alpha / 3 (|E| - 1) T^-1/2, D) + BME; t [nT], bme scalar or [U, 1] -> broadcast."""
    t = np.asarray(t, dtype=float)
    return np.minimum(alpha / 3 * (n_envs - 1) / np.sqrt(t), max_tv) + np.asarray(bme)


def el_bound(t, n_states: int, n_actions: int, delta: float) -> np.ndarray:
    """sqrt(2 |O||S||A| log(4 |O| / delta) / T) with |O| = |S| -> [nT]."""
    return el_constant(n_states, n_actions, delta) / np.sqrt(np.asarray(t, dtype=float))


def er_fail_t(n_envs: int, alpha: float, bme: float, er_limit: float) -> float | None:
    """The T beyond which the ER bound lies below ``er_limit``, the argmax recogniser's error
    as T -> infinity (TV of the KL-closest env), or None where it never does. The proof
    takes the KL-closest env to be the TV-closest one (its Eq. for TV(p_e0_hat, p_e0)); where
    they differ, er_limit > BME and the bound min(alpha/3 (|E|-1) T^-1/2, D) + BME, which
    tends to BME, fails for T > (alpha (|E| - 1) / (3 (er_limit - BME)))^2."""
    gap = er_limit - bme
    if gap <= 1e-12 or n_envs < 2:
        return None
    return float((alpha * (n_envs - 1) / (3 * gap)) ** 2)


def violations(t, measured, bound, ci=None, valid=None, tol: float = 1e-12) -> list[dict]:
    """The points where measured > bound + tol (1-D arrays over T), each with by how much;
    with ci (half-widths) a violation is `significant` when measured - ci > bound too. tol
    absorbs float rounding where the two are equal by construction (|E| = 1 on unseen e0)."""
    t, measured, bound = (np.asarray(x, dtype=float) for x in (t, measured, bound))
    ci = np.zeros_like(measured) if ci is None else np.asarray(ci, dtype=float)
    valid = np.ones(len(t), bool) if valid is None else np.asarray(valid, bool)
    out = []
    for i in np.nonzero(valid & (measured > bound + tol))[0]:
        excess = measured[i] - bound[i]
        out.append({"t": float(t[i]), "measured": float(measured[i]), "bound": float(bound[i]),
                    "excess": float(excess),
                    "ratio": float(measured[i] / bound[i]) if bound[i] > 0 else float("inf"),
                    "significant": bool(excess > ci[i])})
    return out


def crossing(t, upper, lower) -> dict:
    """The T from which ``lower`` stays below ``upper`` to the end of the grid, interpolated
    linearly in log T: {"t": T, "kind": "cross"}, {"t": t[0], "kind": "always"} (below from
    the first point) or {"t": None, "kind": "never"} (not below at the last point)."""
    t = np.asarray(t, dtype=float)
    d = np.asarray(lower, dtype=float) - np.asarray(upper, dtype=float)
    if not d[-1] < 0:
        return {"t": None, "kind": "never"}
    above = np.nonzero(d >= 0)[0]
    if not len(above):
        return {"t": float(t[0]), "kind": "always"}
    i = above[-1]
    f = d[i] / (d[i] - d[i + 1])
    lt = np.log(t[i]) + f * (np.log(t[i + 1]) - np.log(t[i]))
    return {"t": float(np.exp(lt)), "kind": "cross"}
