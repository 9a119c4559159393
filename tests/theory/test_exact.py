"""theory.exact: exact ER errors for two envs and one query, and the counter-examples to
Theorem 1's ER bound stated in docs/theory.md."""

import itertools

import numpy as np
import pytest
from scipy import stats

from l2world.theory import exact as X
from l2world.theory.bounds import best_match, family_constants, mean_tv_matrix
from l2world.theory.learners import er_argmax
from l2world.theory.mdp import FamilySpec, make_family, sample_counts, tv_per_query

b = X.bernoulli
E0, E1, E2 = (X.BERNOULLI[k] for k in ("e0", "e1", "e2"))


def _brute_pick(p0, pa, pb, T):
    """P(sum n log(pb / pa) > 0) by enumerating every count vector (a tie, zero up to
    rounding, is not b)."""
    total = 0.0
    for n in itertools.product(range(T + 1), repeat=len(p0)):
        if sum(n) == T and np.dot(n, np.log(pb) - np.log(pa)) > 1e-9:
            total += stats.multinomial.pmf(n, T, p0)
    return total


@pytest.mark.parametrize("T", [1, 6, 13])
@pytest.mark.parametrize("case", [
    (b(0.3), b(0.2), b(0.45)),
    (b(0.5), b(0.4), b(0.6)),                   # LLR = (n_1 - n_0) log 1.5: ties at even T
    (b(0.5), b(0.6), b(0.4)),
    X.three_outcome(),
    (np.array([0.2, 0.5, 0.3]), np.array([0.1, 0.6, 0.3]), np.array([0.4, 0.4, 0.2])),
    (np.array([0.2, 0.5, 0.3]), np.array([0.3, 0.3, 0.4]), np.array([0.1, 0.1, 0.8]))])
def test_pick_probability_matches_enumeration(case, T):
    assert X.pick_probability(*case, T) == pytest.approx(_brute_pick(*case, T), abs=1e-12)


def test_exact_error_is_what_the_lab_learner_measures():
    """The same envs as a lab MDP (|S| = 2, |A| = 1, both rows equal, so the likelihood
    depends on the total count only): ER-argmax on sampled contexts agrees with the exact
    expectation within 4 standard errors."""
    models = np.stack([np.stack([b(E1)] * 2)[:, None], np.stack([b(E2)] * 2)[:, None]])
    P0 = np.stack([b(E0)] * 2)[:, None]                         # [S=2, A=1, S'=2]
    T, R = 300, 4000
    counts = sample_counts(P0, R, [T], np.random.default_rng(0))[0]
    err = tv_per_query(er_argmax(counts, models), P0).mean((1, 2))
    exact = X.er_error(b(E0), b(E1), b(E2), T)
    assert abs(err.mean() - exact) < 4 * err.std() / np.sqrt(R), (err.mean(), exact)


def test_misidentification_is_not_exp_minus_t_delta():
    """Seen e0 = 0.5, other env 0.6, T = 1000: the exact probability that likelihood picks the
    wrong env is 6.96e-4, while the proof's exp(-T Delta) is 1.8e-9 (Delta = KL(0.6 || 0.5));
    the Chernoff bound exp(-T C) holds, and C is the exact decay rate."""
    p = X.pick_probability(b(0.5), b(0.5), b(0.6), 1000)
    assert p == pytest.approx(6.9587e-4, rel=1e-3)
    assert stats.binom.sf(550, 1000, 0.5) == pytest.approx(p, rel=1e-9)   # k >= 551
    proof = np.exp(-1000 * X.kl(b(0.6), b(0.5)))
    assert proof == pytest.approx(1.80e-9, rel=1e-2) and p > 1e5 * proof
    C = X.chernoff_exponent(b(0.5), b(0.6))
    assert C == pytest.approx(0.0050768, rel=1e-4) and C < X.kl(b(0.6), b(0.5)) / 3
    assert p <= np.exp(-1000 * C)
    rate = -np.log(X.pick_probability(b(0.5), b(0.5), b(0.6), 100_000)) / 100_000
    assert rate == pytest.approx(C, rel=0.03)


def test_bernoulli_counter_example():
    """e0 = 0.1 unseen, e1 = 0.02, e2 = 0.25: e1 is TV-closest and the paper's e0_hat, e2 the
    forward-KL-closest; the error / bound ratio grows with T, passes 1.4 by T = 1000 and
    tends to TV(e2, e0) / BME = 0.15 / 0.08 = 1.875."""
    t = np.unique(np.round(10 ** np.arange(2, 6.01, 0.25)).astype(int))
    c = X.curve(b(E0), b(E1), b(E2), t)
    assert (c["tv"], c["reverse_kl"], c["forward_kl"]) == (0, 0, 1)
    assert c["alpha"] == 1.0 and c["bme"] == pytest.approx(0.08)
    ratio = c["error"] / c["bound"]
    assert (np.diff(ratio) > 0).all() and (ratio > 1).all()
    assert ratio[t == 1000][0] == pytest.approx(1.408, abs=1e-3)
    assert ratio[t < 1000].max() < 1.4 < ratio[t == 1000][0]
    assert c["limit"] / c["bme"] == pytest.approx(1.875)
    assert X.er_error(b(E0), b(E1), b(E2), 10 ** 6) == pytest.approx(0.15, abs=1e-9)
    assert ratio[-1] == pytest.approx(0.15 / (0.08 + 1 / 3000), rel=1e-6)


@pytest.mark.parametrize("c_mass,delta,limit", [(0.04, 1e-9, 10.0), (0.004, 1e-70, 100.0)])
def test_three_outcome_ratio_has_no_upper_limit(c_mass, delta, limit):
    """TV(e*, e0) / BME = 0.4 / (c - delta): 10 at c = 0.04, 100 at c = 0.004; exactly, at
    c = 0.04, the ratio is 9.18 at T = 10^4 and 9.74 at T = 10^5."""
    p0, p1, p2 = X.three_outcome(c_mass, delta)
    near = X.closest(p0, np.stack([p1, p2]))
    assert (near["tv"], near["reverse_kl"], near["forward_kl"]) == (0, 0, 1)
    assert near["tv_forward_kl"] / near["bme"] == pytest.approx(limit, rel=1e-6)
    if c_mass == 0.04:
        c = X.curve(p0, p1, p2, [1000, 10 ** 4, 10 ** 5])
        ratio = c["error"] / c["bound"]
        np.testing.assert_allclose(ratio, [6.336, 9.178, 9.743], atol=2e-3)


def test_corrected_statement_fails_at_finite_t():
    """e2 = 0.2674, just past the forward-KL tie (0.26439): e* = e1, so the "corrected"
    bound (BME replaced by TV(p_e*, p_e0)) equals the paper's, and the error exceeds it
    between T ~ 100 and 10^5 (1.34x at T = 1000); it holds again as T -> infinity."""
    tie = X.forward_kl_tie(E0, E1, 0.11, 0.5)
    assert tie == pytest.approx(0.264392, abs=1e-6) and tie < X.BERNOULLI_NEAR_TIE
    t = np.array([10, 100, 1000, 10 ** 4, 10 ** 5, 10 ** 6])
    c = X.curve(b(E0), b(E1), b(X.BERNOULLI_NEAR_TIE), t)
    assert c["forward_kl"] == 0 and (c["corrected"] == c["bound"]).all()
    over = c["error"] > c["corrected"]
    assert over.tolist() == [False, True, True, True, True, False]
    assert (c["error"] / c["corrected"])[t == 1000][0] == pytest.approx(1.3406, abs=1e-3)
    assert X.er_error(b(E0), b(E1), b(X.BERNOULLI_NEAR_TIE), 10 ** 7) == pytest.approx(
        c["limit"], abs=1e-6)


def test_what_holds_error_below_d_plus_bme_and_its_limit():
    """Every ER prediction (any env, so any recogniser or posterior mixture) has TV <= D + BME
    (the proof's diversity branch): on the examples at every T, and for every training env
    against every unseen e0 of random lab families. The error's T -> infinity limit is
    TV(p_e*, p_e0)."""
    t = [1, 10, 100, 10 ** 3, 10 ** 4, 10 ** 5]
    for p0, pa, pb in [(b(E0), b(E1), b(E2)), (b(E0), b(E1), b(X.BERNOULLI_NEAR_TIE)),
                       X.three_outcome()]:
        c = X.curve(p0, pa, pb, t)
        assert (c["error"] <= c["d_plus_bme"] + 1e-15).all()
        t_lim = 10 ** 7 if len(p0) == 2 else 10 ** 5        # three outcomes cost O(T)
        assert abs(X.er_error(p0, pa, pb, t_lim) - c["limit"]) < 1e-6
    for w, S in ((0.5, 2), (1.0, 4)):
        fam = make_family(FamilySpec(n_states=S, n_envs=12, n_unseen=16, diversity=w))
        D = family_constants(fam.train).max_tv
        tv = mean_tv_matrix(fam.train, fam.unseen)                # [U, E]
        assert (tv.max(1) <= D + tv.min(1) + 1e-12).all()


def test_best_match_names_the_three_closest_envs():
    fam = make_family(FamilySpec(n_states=3, n_envs=9, n_unseen=12))
    m = best_match(fam.train, fam.unseen)
    for u, P0 in enumerate(fam.unseen):
        tv = [tv_per_query(P, P0).mean() for P in fam.train]
        fwd = [(P0 * np.log(P0 / P)).sum(-1).mean() for P in fam.train]
        rev = [(P * np.log(P / P0)).sum(-1).mean() for P in fam.train]
        assert (m["bme_env"][u], m["kl_env"][u], m["rkl_env"][u]) == (
            np.argmin(tv), np.argmin(fwd), np.argmin(rev))


def test_bad_input():
    with pytest.raises(ValueError, match="2 or 3 outcomes"):
        X.pick_probability(np.ones(4) / 4, np.ones(4) / 4, np.ones(4) / 4, 5)
