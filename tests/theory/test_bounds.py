import numpy as np
import pytest

from l2world.theory.bounds import (best_match, crossing, el_bound, el_min_t, er_bound,
                                   er_fail_t, family_constants, pairwise_constants,
                                   violations)
from l2world.theory.mdp import FamilySpec, make_family, tv_per_query


def _naive_constants(P):
    E, K = len(P), P.shape[1] * P.shape[2]
    alpha2, max_tv = 1.0, 0.0
    for i in range(E):
        for j in range(E):
            if i == j:
                continue
            kl = (P[i] * (np.log(P[i]) - np.log(P[j]))).sum(-1).ravel()
            alpha2 = max(alpha2, kl.max() / kl.mean())
            max_tv = max(max_tv, tv_per_query(P[i], P[j]).sum() / K)
    return np.sqrt(alpha2), max_tv


@pytest.mark.parametrize("w", [0.05, 0.5, 1.0])
def test_pairwise_constants_match_naive_loops(w):
    fam = make_family(FamilySpec(n_states=3, n_actions=2, n_envs=7, diversity=w))
    alpha, max_tv, _ = pairwise_constants(fam.train)
    a_ref, d_ref = _naive_constants(fam.train)
    assert alpha == pytest.approx(a_ref, rel=1e-9)
    assert max_tv == pytest.approx(d_ref, rel=1e-12)
    # kappa <= |S||A| Delta, so 1 <= alpha <= sqrt(|S||A|); D <= w by construction
    assert 1 <= alpha <= np.sqrt(6) and max_tv <= w


def test_constants_degenerate_families():
    one = family_constants(make_family(FamilySpec(n_envs=1)).train)
    assert (one.alpha, one.max_tv, one.n_envs) == (1.0, 0.0, 1)
    same = family_constants(make_family(FamilySpec(n_envs=5, diversity=0.0)).train)
    assert same.alpha == 1.0 and same.max_tv < 1e-12 and same.min_delta == 0.0
    with pytest.raises(ValueError, match="delta"):
        family_constants(make_family(FamilySpec(n_envs=2)).train, delta=1.0)


def test_el_bound_numbers():
    # |S| = |O| = 4, |A| = 2, delta = 0.05: sqrt(2*4*4*2 log(320)), 4*64 log(640)
    assert el_bound(1, 4, 2, 0.05) == pytest.approx(np.sqrt(64 * np.log(320)))
    assert el_bound(100, 4, 2, 0.05) == pytest.approx(np.sqrt(64 * np.log(320)) / 10)
    assert el_min_t(4, 2, 0.05) == pytest.approx(256 * np.log(640))


def test_er_bound_shape():
    t = np.array([1, 10 ** 4, 10 ** 6])
    b = er_bound(t, n_envs=11, alpha=3.0, max_tv=0.4, bme=0.1)
    np.testing.assert_allclose(b, [0.5, 0.2, 0.11])     # min(10/sqrt(T), 0.4) + 0.1
    assert (er_bound(t, 1, 3.0, 0.4, 0.25) == 0.25).all()
    assert er_bound(t, 5, 2.0, 0.3, np.array([[0.0], [0.1]])).shape == (2, 3)


def test_violations_reports_exactly_where_and_by_how_much():
    t = np.array([1, 10, 100, 1000])
    bound = np.array([0.5, 0.4, 0.3, 0.2])
    measured = np.array([0.1, 0.45, 0.3 + 1e-14, 0.25])      # the third is rounding
    ci = np.array([0.0, 0.01, 0.0, 0.1])
    v = violations(t, measured, bound, ci)
    assert [x["t"] for x in v] == [10, 1000]
    assert v[0]["excess"] == pytest.approx(0.05) and v[0]["ratio"] == pytest.approx(1.125)
    assert v[0]["significant"] and not v[1]["significant"]
    assert violations(t, measured, bound, ci, valid=t < 100)[0]["t"] == 10
    assert violations(t, bound, bound) == []


def test_crossing():
    t = np.array([1.0, 10, 100, 1000, 10000])
    upper = np.full(5, 0.1)
    x = crossing(t, upper, 1 / np.sqrt(t))
    assert x["kind"] == "cross" and x["t"] == pytest.approx(100.0)
    x = crossing(t, upper, 0.05 + 0.9 / t)             # 0.05 + 0.9/T = 0.1 at T = 18
    assert x["kind"] == "cross" and 10 < x["t"] < 100
    assert crossing(t, upper, upper / 2) == {"t": 1.0, "kind": "always"}
    assert crossing(t, upper, upper * 2) == {"t": None, "kind": "never"}
    assert crossing(t, upper, np.array([0.05, 0.2, 0.05, 0.05, 0.2]))["kind"] == "never"


def test_best_match_and_fail_t():
    fam = make_family(FamilySpec(n_envs=6, n_unseen=3))
    seen = best_match(fam.train, fam.train[:3])
    np.testing.assert_array_equal(seen["bme_env"], [0, 1, 2])
    np.testing.assert_array_equal(seen["kl_env"], [0, 1, 2])
    assert (seen["bme"] == 0).all()
    unseen = best_match(fam.train, fam.unseen)
    tv = tv_per_query(fam.train[None], fam.unseen[:, None]).mean((-2, -1))
    np.testing.assert_allclose(unseen["bme"], tv.min(1))
    assert (unseen["tv_kl_env"] >= unseen["bme"] - 1e-15).all()
    assert er_fail_t(16, 2.0, 0.1, 0.1) is None and er_fail_t(1, 2.0, 0.1, 0.2) is None
    t_fail = er_fail_t(16, 2.0, 0.1, 0.11)
    assert er_bound(t_fail * 1.01, 16, 2.0, 1.0, 0.1) < 0.11 < er_bound(t_fail * 0.99, 16,
                                                                       2.0, 1.0, 0.1)
