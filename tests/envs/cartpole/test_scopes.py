"""Parameter scopes: draws lie in their box, scope2 avoids scope1, sampling is deterministic."""

import numpy as np
import pytest

from l2world.envs import SCOPES, in_scope, sample_params

BOXES = {  # the paper's appendix, (g, m_c, m_p, l) as [low, high]
    "scope1": ([8, 0.8, 0.08, 0.4], [12, 1.2, 0.12, 0.6]),
    "scope12": ([2, 0.5, 0.05, 0.2], [16, 2.0, 0.20, 1.0]),
}


@pytest.mark.parametrize("name", ["scope1", "scope12", "scope2"])
def test_draws_lie_in_scope(name):
    p = sample_params(name, 5000, np.random.default_rng(0))
    assert p.shape == (5000, 4) and p.dtype == np.float64
    low, high = BOXES["scope1" if name == "scope1" else "scope12"]
    assert (p >= low).all() and (p <= high).all()
    assert in_scope(p, name).all()
    # uniform: every param spreads over most of its range
    span = (p.max(0) - p.min(0)) / (np.array(high) - low)
    assert (span > 0.99).all()


def test_scope2_never_in_scope1():
    p = sample_params("scope2", 20000, np.random.default_rng(1))
    assert not in_scope(p, "scope1").any()
    # rejection keeps draws that share some (not all) params with scope1
    assert (((p >= BOXES["scope1"][0]) & (p <= BOXES["scope1"][1])).sum(1) == 3).any()


def test_scope2_rejects_exactly_the_scope1_box():
    inside = np.array([[10.0, 1.0, 0.1, 0.5], [8.0, 0.8, 0.08, 0.4], [12.0, 1.2, 0.12, 0.6]])
    outside = np.array([[10.0, 1.0, 0.1, 0.61], [7.9, 1.0, 0.1, 0.5]])
    assert in_scope(inside, "scope1").all() and not in_scope(inside, "scope2").any()
    assert in_scope(outside, "scope2").all() and not in_scope(outside, "scope1").any()
    assert in_scope(inside, "scope12").all()


def test_original_is_cartpole_v1():
    p = sample_params("original", 3, np.random.default_rng(0))
    assert np.array_equal(p, np.tile([9.8, 1.0, 0.1, 0.5], (3, 1)))
    assert in_scope(p, "original").all()
    assert not in_scope(np.array([[9.8, 1.0, 0.1, 0.51]]), "original").any()


@pytest.mark.parametrize("name", sorted(SCOPES))
def test_sampling_is_deterministic(name):
    a = sample_params(name, 300, np.random.default_rng(42))
    b = sample_params(name, 300, np.random.default_rng(42))
    assert np.array_equal(a, b)
    if name != "original":
        assert not np.array_equal(a, sample_params(name, 300, np.random.default_rng(43)))
    assert sample_params(name, 0, np.random.default_rng(0)).shape == (0, 4)


def test_unknown_scope_lists_valid_names():
    with pytest.raises(ValueError, match="scope12"):
        sample_params("scope3", 1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="original"):
        in_scope(np.ones((1, 4)), "nope")
