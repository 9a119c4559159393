"""VectorCartPole: bit-for-bit equal to N RandomCartPoleEnv singles; reset and input contracts."""

import warnings

import numpy as np
import pytest

from l2world.envs import (
    RandomCartPoleEnv,
    VectorCartPole,
    behaviour_action,
    cartpole_terminated,
    lqr_gains,
    sample_params,
)


def test_vector_equals_singles_bit_for_bit():
    n, steps = 24, 400
    rng = np.random.default_rng(0)
    params = sample_params("scope12", n, rng)
    singles = [RandomCartPoleEnv(*p) for p in params]
    # Noisy experts, from nearly balanced to fully random, so that episodes last from a few
    # steps to the whole run and the comparison sees large angles and velocities too.
    gains, eps = lqr_gains(params), np.linspace(0.1, 1.0, n)
    vec = VectorCartPole(params)
    for i, env in enumerate(singles):
        env.reset(seed=100 + i)
    vec.set_state(np.stack([env.state for env in singles]))
    resets, longest, age = 0, 0, np.zeros(n, dtype=int)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(steps):
            action = behaviour_action(vec.state, gains, eps, rng)
            obs, reward, terminated = vec.step(action)
            outs = [env.step(int(a)) for env, a in zip(singles, action)]
            assert np.array_equal(vec.state, np.stack([env.state for env in singles]))
            assert np.array_equal(obs, np.stack([o[0] for o in outs]))
            assert np.array_equal(terminated, [o[2] for o in outs])
            assert obs.dtype == np.float32 and reward.dtype == np.float32
            age += 1
            longest = max(longest, age.max())
            age[terminated] = 0
            # The vector never resets itself: reset the singles and copy their fresh states in.
            for i in np.flatnonzero(terminated):
                singles[i].reset()
                resets += 1
            if terminated.any():
                vec.set_state(np.stack([env.state for env in singles]))
    assert resets > 50  # many episodes, so the comparison covers many initial states
    assert longest >= 300  # and at least one episode long enough to drift far from the start


def test_reset_draws_in_env_order():
    vec = VectorCartPole(sample_params("scope1", 5, np.random.default_rng(0)))
    obs = vec.reset(np.random.default_rng(3))
    expected = np.random.default_rng(3).uniform(-0.05, 0.05, (5, 4))
    assert np.array_equal(vec.state, expected) and np.array_equal(obs, expected.astype(np.float32))

    mask = np.array([False, True, False, True, True])
    before = vec.state.copy()
    vec.reset(np.random.default_rng(4), mask)
    fresh = np.random.default_rng(4).uniform(-0.05, 0.05, (3, 4))
    assert np.array_equal(vec.state[mask], fresh)
    assert np.array_equal(vec.state[~mask], before[~mask])


def test_one_env_reset_matches_gymnasium_seeding():
    for seed in (0, 11, 99):
        vec = VectorCartPole(np.array([[9.8, 1.0, 0.1, 0.5]]))
        vec.reset(np.random.default_rng(seed))
        env = RandomCartPoleEnv()
        env.reset(seed=seed)
        assert np.array_equal(vec.state[0], env.state)


def test_step_keeps_integrating_without_reset():
    vec = VectorCartPole(np.array([[9.8, 1.0, 0.1, 0.5]] * 2))
    vec.set_state(np.array([[0.0, 0.0, 0.3, 0.0], [0.0, 0.0, 0.0, 0.0]]))
    _, reward, terminated = vec.step(np.array([1, 1]))
    assert terminated.tolist() == [True, False]
    assert reward.tolist() == [1.0, 1.0]
    theta = vec.state[0, 2]
    vec.step(np.array([1, 1]))
    assert vec.state[0, 2] != theta
    assert np.array_equal(cartpole_terminated(vec.state), [True, False])


def test_bad_input_rejected():
    with pytest.raises(ValueError, match="masspole"):
        VectorCartPole(np.array([[9.8, 1.0, 0.1, 0.5], [9.8, 1.0, -0.1, 0.5]]))
    with pytest.raises(ValueError, match="shape"):
        VectorCartPole(np.ones((3, 3)))
    vec = VectorCartPole(np.ones((2, 4)))
    with pytest.raises(RuntimeError):
        vec.step(np.array([0, 1]))
    with pytest.raises(RuntimeError):
        vec.reset(np.random.default_rng(0), np.array([True, False]))
    vec.reset(np.random.default_rng(0))
    with pytest.raises(ValueError):
        vec.step(np.array([0, 2]))
    with pytest.raises(ValueError):
        vec.step(np.array([0]))
    with pytest.raises(ValueError):
        vec.set_state(np.zeros((3, 4)))
    with pytest.raises(ValueError):
        vec.params[0, 0] = 5.0  # read-only, so a task cannot change under a running episode
