"""RandomCartPoleEnv and the dynamics core: Gymnasium contract, CartPole-v1 parity, params."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import l2world  # noqa: F401  (registers l2world/RandomCartPole-v0)
from l2world.envs import (
    ENV_ID,
    PARAM_NAMES,
    CartPoleParams,
    RandomCartPoleEnv,
    cartpole_step,
    cartpole_terminated,
    register_envs,
)

# CartPoleParams().env_id, pinned: it must not change between machines, Python runs or versions
DEFAULT_ENV_ID = 1493323336735795728


def _policy(obs, rng, eps):
    """A crude balancer with random actions mixed in, so episodes run from ~10 to 500 steps."""
    if rng.random() < eps:
        return int(rng.integers(2))
    return int(obs[2] + 0.5 * obs[3] + 0.05 * obs[1] > 0)


def _reference_step(state, action, p):
    """CartPoleEnv.step's arithmetic written out on Python floats with np.sin/np.cos on scalars."""
    x, x_dot, theta, theta_dot = (np.float64(v) for v in state)
    g, mc, mp, l = p
    total_mass, pml = mp + mc, mp * l
    force = 10.0 if action == 1 else -10.0
    c, s = np.cos(theta), np.sin(theta)
    temp = (force + pml * np.square(theta_dot) * s) / total_mass
    thetaacc = (g * s - c * temp) / (l * (4.0 / 3.0 - mp * np.square(c) / total_mass))
    xacc = temp - pml * thetaacc * c / total_mass
    return np.array(
        [x + 0.02 * x_dot, x_dot + 0.02 * xacc, theta + 0.02 * theta_dot,
         theta_dot + 0.02 * thetaacc]
    )


@pytest.mark.parametrize("kwargs", [{}, {"gravity": 3.0, "masscart": 1.7, "masspole": 0.06,
                                         "length": 0.9}])
def test_check_env(kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # inf bounds of the velocity entries, as in CartPole-v1
        check_env(RandomCartPoleEnv(**kwargs), skip_render_check=True)


def test_numpy_sin_cos_do_not_depend_on_array_length():
    """The bit-equality claims rest on this: a value's sin/cos is the same as a numpy scalar,
    as element i of a [1] array and of a long array (whatever SIMD path numpy dispatches)."""
    x = np.random.default_rng(0).uniform(-1.0, 1.0, 4099)
    for f in (np.sin, np.cos):
        long = f(x)
        assert np.array_equal(long, np.array([f(v) for v in x]))
        assert np.array_equal(long[:37], np.concatenate([f(x[i : i + 1]) for i in range(37)]))
        for n in (1, 2, 3, 7, 8, 9, 16, 31, 33):
            assert np.array_equal(f(x[:n]), long[:n])


@pytest.mark.parametrize("seed", [0, 1, 7, 123, 2024])
def test_reproduces_cartpole_v1_exactly(seed):
    ref, ours = gym.make("CartPole-v1"), gym.make(ENV_ID)
    rng = np.random.default_rng(seed)
    obs_r, _ = ref.reset(seed=seed)
    obs_o, _ = ours.reset(seed=seed)
    steps = 0
    for episode in range(4):  # later episodes reset without a seed: the np_random streams continue
        if episode:
            obs_r, _ = ref.reset()
            obs_o, _ = ours.reset()
        assert np.array_equal(obs_r, obs_o) and obs_o.dtype == np.float32
        eps = (0.9, 0.3, 0.1, 0.0)[episode]
        while True:
            action = _policy(obs_o, rng, eps)
            obs_r, rew_r, term_r, trunc_r, _ = ref.step(action)
            obs_o, rew_o, term_o, trunc_o, _ = ours.step(action)
            steps += 1
            assert np.array_equal(ours.unwrapped.state, ref.unwrapped.state)
            assert np.array_equal(obs_r, obs_o)
            assert (rew_r, term_r, trunc_r) == (rew_o, term_o, trunc_o)
            if term_o or trunc_o:
                break
    assert steps > 300


def test_steps_after_termination_match_cartpole_v1():
    ref, ours = gym.make("CartPole-v1").unwrapped, RandomCartPoleEnv()
    ref.reset(seed=3)
    ours.reset(seed=3)
    terminated_at = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for t in range(60):
            out_r, out_o = ref.step(1), ours.step(1)
            assert np.array_equal(out_r[0], out_o[0]) and out_r[1:4] == out_o[1:4]
            if out_o[2] and terminated_at is None:
                terminated_at = t
    assert terminated_at is not None and terminated_at < 50
    assert out_o[1] == 0.0


def test_core_matches_scalar_reference_for_random_params():
    rng = np.random.default_rng(1)
    n = 64
    params = rng.uniform([2.0, 0.5, 0.05, 0.2], [16.0, 2.0, 0.2, 1.0], (n, 4))
    state = rng.uniform(-0.3, 0.3, (n, 4))
    for _ in range(50):
        action = rng.integers(0, 2, n)
        nxt = cartpole_step(state, action, params)
        expected = np.stack([_reference_step(state[i], action[i], params[i]) for i in range(n)])
        assert np.array_equal(nxt, expected)
        state = nxt


def test_terminated_thresholds():
    theta_max = 12 * 2 * math.pi / 360
    states = np.zeros((6, 4))
    states[:, 0] = [2.4, -2.4, np.nextafter(2.4, 3), 0, 0, 0]
    states[:, 2] = [0, 0, 0, theta_max, -np.nextafter(theta_max, 1), 0.1]
    assert cartpole_terminated(states).tolist() == [False, False, True, False, True, False]


def test_make_with_params_and_time_limit():
    register_envs()  # idempotent: l2world's import already registered it
    env = gym.make(ENV_ID, gravity=12.0, masscart=0.7, masspole=0.15, length=0.3)
    assert env.spec.max_episode_steps == 500
    obs, info = env.reset(seed=0)
    expected = CartPoleParams(12.0, 0.7, 0.15, 0.3)
    assert info["params"] == expected and info["env_id"] == expected.env_id
    assert env.unwrapped.params == expected and env.unwrapped.gravity == 12.0

    default = gym.make(ENV_ID)
    default.reset(seed=0)
    assert not np.array_equal(env.step(1)[0], default.step(1)[0])  # the params act


def test_reset_seed_reproducible():
    env = RandomCartPoleEnv(length=0.8)

    def rollout(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for t in range(20):
            out.append(env.step(t % 2)[0])
        return np.stack(out)

    assert np.array_equal(rollout(5), rollout(5))
    assert not np.array_equal(rollout(5), rollout(6))
    first, _ = env.reset(seed=5)
    assert np.all(np.abs(first) < 0.05)


@pytest.mark.parametrize("name", PARAM_NAMES)
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_params_rejected(name, value):
    with pytest.raises(ValueError, match=name):
        CartPoleParams(**{name: value})
    with pytest.raises(ValueError, match=name):
        RandomCartPoleEnv(**{name: value})
    with pytest.raises(ValueError, match=name):
        gym.make(ENV_ID, **{name: value})


def test_params_round_trip_and_stable_env_id():
    p = CartPoleParams(gravity=11.5, masscart=0.9, masspole=0.11, length=0.45)
    assert CartPoleParams.from_array(p.as_array()) == p
    assert CartPoleParams(**p.to_dict()) == p
    assert p.as_array().dtype == np.float64 and p.as_array().tolist() == [11.5, 0.9, 0.11, 0.45]
    assert CartPoleParams(gravity=10) == CartPoleParams(gravity=10.0)
    assert CartPoleParams(gravity=10).env_id == CartPoleParams(gravity=10.0).env_id
    assert CartPoleParams().env_id == DEFAULT_ENV_ID
    assert 0 <= p.env_id < 2**63
    nudged = CartPoleParams(gravity=np.nextafter(11.5, 12), masscart=0.9, masspole=0.11,
                            length=0.45)
    assert nudged.env_id != p.env_id
    with pytest.raises(ValueError):
        CartPoleParams.from_array(np.ones(3))

