"""Exact expected errors of ER-argmax with two training envs and one query, and the
counter-examples to Theorem 1's ER bound (docs/theory.md, "The ER bound on unseen e0").

One query (|S||A| = 1) with K outcomes: an env is a distribution p [K]. A context C_T is T
i.i.d. outcomes of p_e0, so its counts n [K] are Multinomial(T, p_e0). With two envs (a, b),
argmax likelihood picks b iff sum_k n_k log(p_b,k / p_a,k) > 0 (ties go to a, the lower
index, as in ``learners.recognise``), and the ER error in expectation over contexts is

    E_C TV = P(pick b) TV(p_b, p_e0) + (1 - P(pick b)) TV(p_a, p_e0).

For K = 2 the condition is a threshold on n_0 (a binomial tail); for K = 3 it is a threshold on
n_0 given n_2 (n_0 | n_2 ~ Bin(T - n_2, p_0 / (p_0 + p_1))), a sum of T + 1 binomial tails.
Both are exact (no Monte Carlo) and cost O(T). The theorem's bound for the same envs comes
from ``theory.bounds`` (one query: alpha = 1).
"""

from __future__ import annotations

import numpy as np

from l2world.theory import bounds as B

# The one-parameter (Bernoulli) counter-example: unseen e0, TV-closest e1, forward-KL-closest e2.
BERNOULLI = {"e0": 0.1, "e1": 0.02, "e2": 0.25}
# e2 just past the forward-KL tie with e1 (0.26439...): e* = e1 = the TV-closest env.
BERNOULLI_NEAR_TIE = 0.2674


def bernoulli(theta: float) -> np.ndarray:
    """The outcome distribution [1 - theta, theta] [2]."""
    return np.array([1.0 - theta, theta])


def three_outcome(c: float = 0.04, delta: float = 1e-9) -> tuple[np.ndarray, ...]:
    """(p_e0, p_e1, p_e2) [3] each, with TV(p_e1, p_e0) = c - delta (the BME) and
    TV(p_e2, p_e0) = 0.4, while e2 is the forward-KL-closest env as long as c log(c / delta)
    is large enough (e1 almost never emits outcome 2, which e0 emits with probability c).
    The limit ratio of error to bound is 0.4 / (c - delta): no constant bounds it."""
    h = (1 - c) / 2
    p0 = np.array([h, h, c])
    p1 = np.array([0.5, 0.5 - delta, delta])
    p2 = np.array([h - 0.4, h + 0.4, c])
    return p0, p1, p2


def tv(p: np.ndarray, q: np.ndarray) -> float:
    return float(0.5 * np.abs(np.asarray(p) - np.asarray(q)).sum())


def kl(p: np.ndarray, q: np.ndarray) -> float:
    """KL(p || q) of two distributions [K]."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    m = p > 0
    return float((p[m] * np.log(p[m] / q[m])).sum())


def chernoff_exponent(p0: np.ndarray, p1: np.ndarray) -> float:
    """-min_{s in [0, 1]} log sum_k p0^(1-s) p1^s: the large-deviation rate of
    P(p1(C_T) > p0(C_T)) for C_T ~ p0^T (Chernoff), the rate the proof's exp(-T Delta) should
    have been (Delta, a KL, is larger, so exp(-T Delta) is far too small)."""
    from scipy.optimize import minimize_scalar

    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    f = lambda s: float(np.log((p0 ** (1 - s) * p1 ** s).sum()))     # noqa: E731
    return -float(minimize_scalar(f, bounds=(0.0, 1.0), method="bounded").fun)


def pick_probability(p0, pa, pb, T: int) -> float:
    """P(p_b(C_T) > p_a(C_T)) exactly, C_T ~ p0^T, distributions [K] with K in {2, 3}."""
    from scipy import stats

    p0, pa, pb = (np.asarray(x, float) for x in (p0, pa, pb))
    if not p0.shape == pa.shape == pb.shape or len(p0) not in (2, 3):
        raise ValueError(f"need three distributions of 2 or 3 outcomes, got shapes "
                         f"{p0.shape}, {pa.shape}, {pb.shape}")
    llr = np.log(pb) - np.log(pa)
    if len(p0) == 2:
        m, p_m, l_m = np.array([0]), np.array([1.0]), 0.0
    else:
        m = np.arange(T + 1)
        p_m, l_m = stats.binom.pmf(m, T, p0[2]), llr[2]
    n = T - m                                      # outcomes 0 and 1 given n_2 = m
    r = p0[0] / (p0[0] + p0[1])
    d = llr[0] - llr[1]
    rest = n * llr[1] + m * l_m                    # LLR = n_0 d + rest
    # a tie (LLR = 0 in exact arithmetic, e.g. symmetric envs) must not count as b: rounding
    # of the threshold -rest / d can move it by one, so the candidates are checked directly
    tol = 1e-9 * (1 + T * np.abs(llr).max())
    picks = lambda k: k * d + rest > tol           # noqa: E731
    if d == 0:
        q = picks(0).astype(float)
    elif d > 0:                                    # b iff n_0 >= k, k smallest such
        k = np.floor(-rest / d) + 1
        k = np.where(picks(k - 1), k - 1, np.where(picks(k), k, k + 1))
        q = stats.binom.sf(k - 1, n, r)
    else:                                          # b iff n_0 <= k, k largest such
        k = np.ceil(-rest / d) - 1
        k = np.where(picks(k + 1), k + 1, np.where(picks(k), k, k - 1))
        q = stats.binom.cdf(k, n, r)
    return float(np.clip((p_m * q).sum(), 0.0, 1.0))


def er_error(p0, pa, pb, T: int) -> float:
    """ER-argmax's TV to p0 in expectation over contexts of length T (see the docstring)."""
    p = pick_probability(p0, pa, pb, T)
    return p * tv(pb, p0) + (1 - p) * tv(pa, p0)


def _tensor(p) -> np.ndarray:
    """[..., K] -> [..., 1, 1, K]: one state, one action (the lab's [S, A, S'] layout)."""
    p = np.asarray(p, float)
    return p.reshape(*p.shape[:-1], 1, 1, p.shape[-1])


def closest(p0, models) -> dict:
    """The three "closest" training envs of ``bounds.best_match`` for models [E, K]."""
    m = B.best_match(_tensor(models), _tensor(p0)[None])
    return {"tv": int(m["bme_env"][0]), "reverse_kl": int(m["rkl_env"][0]),
            "forward_kl": int(m["kl_env"][0]), "bme": float(m["bme"][0]),
            "tv_forward_kl": float(m["tv_kl_env"][0])}


def curve(p0, pa, pb, t) -> dict:
    """Exact error, the paper's ER bound and the withdrawn "corrected" bound (BME replaced
    by TV(p_e*, p_e0), e* the forward-KL-closest env) on the T grid t, plus the closest envs
    and the limit of the error (T -> infinity: TV(p_e*, p_e0))."""
    models = np.stack([pa, pb])
    c = B.family_constants(_tensor(models))
    near = closest(p0, models)
    t = np.asarray(t)
    err = np.array([er_error(p0, pa, pb, int(T)) for T in t])
    recog = B.er_bound(t, 2, c.alpha, c.max_tv, 0.0)
    return {"t": t, "error": err, "bound": recog + near["bme"],
            "corrected": recog + near["tv_forward_kl"], "d_plus_bme": c.max_tv + near["bme"],
            "limit": near["tv_forward_kl"], "alpha": c.alpha, **near}


def forward_kl_tie(e0: float, e1: float, lo: float, hi: float) -> float:
    """The Bernoulli e2 in (lo, hi) with KL(e0 || e2) = KL(e0 || e1)."""
    from scipy.optimize import brentq

    target = kl(bernoulli(e0), bernoulli(e1))
    return float(brentq(lambda x: kl(bernoulli(e0), bernoulli(x)) - target, lo, hi))


def examples() -> dict:
    """The three counter-examples of docs/theory.md: name -> (p_e0, p_e1, p_e2)."""
    return {f"Bernoulli e0={E}, e1={a}, e2={c}": (bernoulli(E), bernoulli(a), bernoulli(c))
            for E, a, c in ((BERNOULLI["e0"], BERNOULLI["e1"], BERNOULLI["e2"]),
                            (BERNOULLI["e0"], BERNOULLI["e1"], BERNOULLI_NEAR_TIE))} | {
        "three outcomes (c=0.04, delta=1e-9)": three_outcome()}


def report(t=(1, 10, 100, 1000, 10 ** 4, 10 ** 5, 10 ** 6), plot: str | None = None) -> str:
    """Markdown tables of the examples on the T grid (and a figure of error / bound)."""
    lines, curves = [], {}
    p = pick_probability(bernoulli(0.5), bernoulli(0.5), bernoulli(0.6), 1000)
    lines += [f"Seen e0 = 0.5, other env 0.6, T = 1000: P(misidentified) = {p:.3g} exactly; "
              f"exp(-T Delta) = {np.exp(-1000 * kl(bernoulli(0.6), bernoulli(0.5))):.3g}; "
              f"Chernoff exp(-T C) = "
              f"{np.exp(-1000 * chernoff_exponent(bernoulli(0.5), bernoulli(0.6))):.3g}", ""]
    for name, (p0, pa, pb) in examples().items():
        c = curves[name] = curve(p0, pa, pb, t)
        lines += [f"{name}: TV-closest e{c['tv'] + 1}, paper's e0_hat e{c['reverse_kl'] + 1}, "
                  f"forward-KL e* e{c['forward_kl'] + 1}; BME {c['bme']:.4g}, "
                  f"TV(e*, e0) {c['limit']:.4g}, D + BME {c['d_plus_bme']:.4g}", "",
                  "| T | error | bound | error / bound | corrected bound | error / corrected |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {T} | {e:.4f} | {bd:.4f} | {e / bd:.3f} | {cb:.4f} | {e / cb:.3f} |"
                  for T, e, bd, cb in zip(c["t"], c["error"], c["bound"], c["corrected"])]
        lines.append("")
    if plot:
        _plot(curves, plot)
    return "\n".join(lines)


def _plot(curves: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4))
    for name, c in curves.items():
        ax.plot(c["t"], c["error"] / c["bound"], marker="o", ms=3, label=name)
        ax.axhline(c["limit"] / c["bme"], color=ax.lines[-1].get_color(), ls=":", lw=0.8)
    ax.axhline(1, color="k", lw=0.8)
    ax.set(xscale="log", yscale="log", xlabel="context length T",
           ylabel="exact E_C TV(ER-argmax) / ER bound",
           title="Theorem 1's ER bound on unseen e0 (dotted: T -> inf limit)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both", lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(prog="python -m l2world.theory.exact",
                                 description="exact tables of the ER-bound counter-examples")
    ap.add_argument("--fine", action="store_true", help="T on 4 points per decade to 10^6")
    ap.add_argument("--plot", metavar="PNG", help="also draw error / bound against T")
    a = ap.parse_args()
    grid = (np.unique(np.round(10 ** np.arange(0, 6.01, 0.25)).astype(int)) if a.fine
            else (1, 10, 100, 1000, 10 ** 4, 10 ** 5, 10 ** 6))
    print(report(grid, a.plot))
