import numpy as np
import pytest

from l2world.theory.bounds import best_match
from l2world.theory.learners import (el_counts, el_family, er_argmax, er_bayes, imperfect_models,
                                     log_likelihoods, posterior, recognise)
from l2world.theory.mdp import (FamilySpec, context_counts, make_family, sample_context,
                                sample_counts, tv_per_query)


def test_log_likelihood_matches_naive_sum_over_context():
    fam = make_family(FamilySpec(n_states=3, n_actions=2, n_envs=4))
    s, a, s1 = sample_context(fam.train[1], 6, 25, np.random.default_rng(0))
    ll = log_likelihoods(context_counts(s, a, s1, 3, 2), fam.train)
    naive = np.log(fam.train[:, s, a, s1]).sum(-1).T                  # [R, E]
    np.testing.assert_allclose(ll, naive, rtol=1e-12)


def test_el_counts_unbiased_where_pair_seen():
    """E[n(s,a,s') / n(s,a) | n(s,a) > 0] = P(s'|s,a): given n(s,a) = m the counts are
    Multinomial(m, P(.|s,a)), so the plain estimate is unbiased for every m >= 1."""
    P = make_family(FamilySpec(n_states=3, n_actions=2, n_envs=1)).train[0]
    R = 20000
    counts = sample_counts(P, R, [12], np.random.default_rng(0))[0]
    p_hat = el_counts(counts)
    seen = counts.sum(-1) > 0                                           # [R, S, A]
    assert (~seen).any()                  # the uniform fallback is exercised
    np.testing.assert_allclose(p_hat[~seen], 1 / 3)
    for s in range(3):
        for a in range(2):
            x = p_hat[seen[:, s, a], s, a]                              # [m, S']
            se = x.std(0, ddof=1) / np.sqrt(len(x))
            assert (np.abs(x.mean(0) - P[s, a]) < 4.5 * se + 1e-12).all()


def test_el_beta_smoothing():
    c = np.zeros((1, 2, 1, 3))
    c[0, 0, 0] = [2, 0, 0]
    p = el_counts(c, beta=1.0)
    np.testing.assert_allclose(p[0, 0, 0], [3 / 5, 1 / 5, 1 / 5])
    np.testing.assert_allclose(p[0, 1, 0], [1 / 3] * 3)
    with pytest.raises(ValueError, match="beta"):
        el_counts(c, beta=-1)


def test_el_family_is_the_bayes_posterior_mean_at_full_diversity():
    """w = 1: P_e(.|s,a) ~ Dirichlet(c); the posterior mean given counts, by importance
    sampling over prior draws, equals (n + c) / (n(s,a) + c|S|)."""
    rng = np.random.default_rng(0)
    c, n = 0.7, np.array([3.0, 0.0, 1.0])
    draws = rng.dirichlet(np.full(3, c), size=400_000)                 # prior samples
    w = np.exp((n * np.log(draws)).sum(-1))
    mc = (w[:, None] * draws).sum(0) / w.sum()
    p = el_family(n[None, None, None], np.full((1, 1, 3), 1 / 3), 1.0, c)[0, 0, 0]
    np.testing.assert_allclose(p, mc, atol=5e-3)
    # w < 1 shrinks towards the base; w = 0 is the base whatever the counts
    base = np.array([0.5, 0.3, 0.2])[None, None]
    np.testing.assert_allclose(el_family(n[None, None, None], base, 0.0, c)[0], base)
    with pytest.raises(ValueError, match="concentration"):
        el_family(n[None, None, None], base, 0.5, 0.0)


def test_bayes_posterior_concentrates_on_seen_env():
    fam = make_family(FamilySpec(n_envs=16, diversity=0.3))
    e0 = 5
    t = [1, 10, 100, 1000, 5000]
    counts = sample_counts(fam.train[e0], 200, t, np.random.default_rng(0))
    mass = [posterior(c, fam.train)[:, e0].mean() for c in counts]
    assert mass[0] < 0.5 and mass[-1] > 0.999
    assert np.all(np.diff(mass) > -0.02)
    assert (recognise(counts[-1], fam.train) == e0).all()
    assert tv_per_query(er_bayes(counts[-1], fam.train), fam.train[e0]).max() < 1e-3


def test_er_bayes_is_the_posterior_mixture():
    fam = make_family(FamilySpec(n_states=3, n_envs=5))
    counts = sample_counts(fam.train[0], 4, [7], np.random.default_rng(3))[0]
    w = posterior(counts, fam.train)
    naive = np.einsum("re,esak->rsak", w, fam.train)
    np.testing.assert_allclose(er_bayes(counts, fam.train), naive, rtol=1e-12)
    np.testing.assert_array_equal(er_argmax(counts, fam.train), fam.train[w.argmax(-1)])


def test_er_argmax_on_unseen_converges_to_bme():
    """As T grows argmax-likelihood recognises argmin_e E_q KL(p_e0 || p_e); its error is the
    BME where that env is also the TV-closest one, else the (larger) TV of the KL-closest."""
    fam = make_family(FamilySpec(n_envs=16, n_unseen=8))
    match = best_match(fam.train, fam.unseen)
    same = match["kl_env"] == match["bme_env"]
    assert same.any() and (~same).any()
    for u, P0 in enumerate(fam.unseen):
        counts = sample_counts(P0, 20, [10, 10 ** 7], np.random.default_rng(u))
        err = tv_per_query(er_argmax(counts[-1], fam.train), P0).mean((-2, -1))
        np.testing.assert_allclose(err, match["tv_kl_env"][u], rtol=1e-12)
        if same[u]:
            np.testing.assert_allclose(err, match["bme"][u], rtol=1e-12)
        else:
            assert (err > match["bme"][u]).all()
        early = tv_per_query(er_argmax(counts[0], fam.train), P0).mean((-2, -1))
        assert early.mean() > match["bme"][u]


def test_imperfect_models():
    fam = make_family(FamilySpec(n_envs=3))
    assert imperfect_models(fam.train, 0.0) is fam.train
    m = imperfect_models(fam.train, 0.2, seed=1)
    np.testing.assert_allclose(m.sum(-1), 1)
    tv = tv_per_query(m, fam.train)
    assert tv.max() <= 0.2 + 1e-12 and tv.mean() > 0.02
    np.testing.assert_array_equal(m, imperfect_models(fam.train, 0.2, seed=1))
    with pytest.raises(ValueError, match="eps"):
        imperfect_models(fam.train, 1.5)
