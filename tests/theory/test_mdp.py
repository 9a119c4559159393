import numpy as np
import pytest

from l2world.config import ConfigError
from l2world.theory.mdp import (P_FLOOR, FamilySpec, base_tensor, context_counts, make_family,
                                sample_context, sample_counts, sample_trajectories,
                                tv_per_query)


@pytest.mark.parametrize("field,value", [("n_states", 1), ("n_actions", 0), ("n_envs", 0),
                                         ("diversity", 1.5), ("diversity", -0.1),
                                         ("base_concentration", 0.0), ("n_unseen", -1),
                                         ("seed", -3), ("n_states", 2.5)])
def test_bad_spec_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"FamilySpec.{field}"):
        FamilySpec(**{field: value})


def test_unknown_key_lists_valid_ones():
    with pytest.raises(ConfigError, match="n_sates.*valid: base_concentration"):
        FamilySpec.from_dict({"n_sates": 3})


def test_serialisation_round_trip():
    spec = FamilySpec(n_states=5, n_actions=3, n_envs=7, diversity=0.25, seed=11)
    assert FamilySpec.from_json(spec.to_json()) == spec
    assert FamilySpec.from_dict(spec.to_dict()) == spec
    assert "," not in spec.label    # the results CSV is unquoted


def test_family_deterministic_and_seeded():
    spec = FamilySpec(n_envs=3, n_unseen=2, seed=4)
    a, b = make_family(spec), make_family(spec)
    np.testing.assert_array_equal(a.train, b.train)
    np.testing.assert_array_equal(a.unseen, b.unseen)
    assert a.train_ids == b.train_ids
    other = make_family(FamilySpec(n_envs=3, n_unseen=2, seed=5))
    assert not np.allclose(a.train, other.train)
    assert set(a.train_ids).isdisjoint(other.train_ids)


def test_env_i_does_not_depend_on_n_envs():
    small, large = make_family(FamilySpec(n_envs=4)), make_family(FamilySpec(n_envs=9))
    np.testing.assert_array_equal(small.train, large.train[:4])
    np.testing.assert_array_equal(small.unseen, large.unseen)
    assert small.train_ids == large.train_ids[:4]


def test_unseen_are_fresh_envs_with_disjoint_ids():
    fam = make_family(FamilySpec(n_envs=20, n_unseen=10))
    ids = fam.train_ids + fam.unseen_ids
    assert len(set(ids)) == len(ids)
    tv = tv_per_query(fam.unseen[:, None], fam.train[None]).mean((-2, -1))
    assert tv.min() > 1e-3


@pytest.mark.parametrize("w", [0.0, 0.1, 0.7, 1.0])
def test_diversity_bounds_tv_between_envs(w):
    fam = make_family(FamilySpec(n_envs=12, diversity=w))
    assert np.allclose(fam.train.sum(-1), 1) and fam.train.min() >= P_FLOOR * 0.999
    tv = tv_per_query(fam.train[:, None], fam.train[None])            # [E, E, S, A]
    assert tv.max() <= w + 1e-9
    if w == 0:
        np.testing.assert_allclose(fam.train, np.broadcast_to(
            base_tensor(fam.spec), fam.train.shape), atol=1e-11)
    else:
        assert tv.max() > 0.3 * w           # the dial is not vacuous


def test_context_shapes_and_counts():
    P = make_family(FamilySpec(n_states=3, n_actions=2, n_envs=1)).train[0]
    s, a, s1 = sample_context(P, 5, 40, np.random.default_rng(0))
    assert s.shape == a.shape == s1.shape == (5, 40)
    assert s.max() < 3 and a.max() < 2 and s1.max() < 3 and min(s.min(), s1.min()) >= 0
    c = context_counts(s, a, s1, 3, 2)
    assert c.shape == (5, 3, 2, 3) and (c.sum((1, 2, 3)) == 40).all()
    assert c[1, s[1, 0], a[1, 0], s1[1, 0]] >= 1


def test_sample_counts_matches_explicit_contexts():
    """Fast path (nested multinomials) vs the naive reference (explicit contexts): same mean
    and variance of every count, within Monte-Carlo error."""
    P = make_family(FamilySpec(n_states=3, n_actions=2, n_envs=1)).train[0]
    n, T = 3000, 30
    fast = sample_counts(P, n, [T], np.random.default_rng(1))[0].reshape(n, -1)
    naive = context_counts(*sample_context(P, n, T, np.random.default_rng(2)), 3, 2)
    naive = naive.reshape(n, -1)
    expect = T * P.ravel() / 6
    for x in (fast, naive):
        se = np.sqrt(expect * (1 - P.ravel() / 6) / n)
        assert (np.abs(x.mean(0) - expect) < 5 * se + 1e-9).all()
    np.testing.assert_allclose(fast.var(0), naive.var(0), rtol=0.25, atol=0.05)


def test_sample_counts_nested_and_validated():
    P = make_family(FamilySpec(n_envs=1)).train[0]
    t = [0, 1, 10, 1000]
    c = sample_counts(P, 4, t, np.random.default_rng(0))
    assert c.shape == (4, 4, *P.shape)
    assert (c.sum((2, 3, 4)) == np.array(t)[:, None]).all()
    assert (np.diff(c, axis=0) >= 0).all()
    with pytest.raises(ValueError, match="t_grid"):
        sample_counts(P, 4, [10, 5], np.random.default_rng(0))


def test_trajectories_follow_P_and_are_seeded():
    P = make_family(FamilySpec(n_states=3, n_actions=2, n_envs=1)).train[0]
    s, a = sample_trajectories(P, 200, 300, np.random.default_rng(0))
    assert s.shape == (200, 301) and a.shape == (200, 300) and s.dtype == np.int64
    s2, a2 = sample_trajectories(P, 200, 300, np.random.default_rng(0))
    assert (s == s2).all() and (a == a2).all()
    counts = context_counts(s[:, :-1].reshape(1, -1), a.reshape(1, -1),
                            s[:, 1:].reshape(1, -1), 3, 2)[0]
    n = counts.sum(-1, keepdims=True)
    se = np.sqrt(P * (1 - P) / n)
    assert (np.abs(counts / n - P) < 5 * se).all()
