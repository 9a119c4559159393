"""The per-task LQR expert: gains match scipy, it balances scope12 tasks, noise is reproducible."""

import numpy as np
import pytest
import scipy.linalg

from l2world.envs import (
    VectorCartPole,
    behaviour_action,
    cartpole_step,
    expert_action,
    lqr_gains,
    sample_params,
)
from l2world.envs.cartpole.env import TAU
from l2world.envs.cartpole.expert import LQR_Q, LQR_R, linearised_dynamics, solve_dare


def _survival(params, policy, rng, steps=200):
    """Fraction of tasks whose pole stays up (and cart on track) for all `steps`, and mean length."""
    vec = VectorCartPole(params)
    vec.reset(rng)
    alive = np.ones(len(params), dtype=bool)
    length = np.zeros(len(params))
    for _ in range(steps):
        _, _, terminated = vec.step(policy(vec.state))
        length += alive
        alive &= ~terminated
    return alive.mean(), length.mean()


def test_gains_match_scipy_reference():
    params = sample_params("scope12", 20, np.random.default_rng(0))
    a, b = linearised_dynamics(params)
    ad, bd = np.eye(4) + TAU * a, TAU * b
    p = solve_dare(ad, bd, LQR_Q, LQR_R)
    k = lqr_gains(params)
    for i in range(len(params)):
        p_ref = scipy.linalg.solve_discrete_are(ad[i], bd[i], LQR_Q, LQR_R)
        k_ref = np.linalg.solve(LQR_R + bd[i].T @ p_ref @ bd[i], bd[i].T @ p_ref @ ad[i])[0]
        np.testing.assert_allclose(p[i], p_ref, rtol=1e-9)
        np.testing.assert_allclose(k[i], k_ref, rtol=1e-9)


def test_linearisation_matches_simulator():
    """Small perturbations of upright: one simulator step ~ (I + tau A) s + tau B F."""
    params = sample_params("scope12", 50, np.random.default_rng(1))
    a, b = linearised_dynamics(params)
    s = np.random.default_rng(2).uniform(-1e-4, 1e-4, (50, 4))
    for action, force in ((0, -10.0), (1, 10.0)):
        nxt = cartpole_step(s, np.full(50, action), params)
        lin = s + TAU * (np.einsum("nij,nj->ni", a, s) + b[:, :, 0] * force)
        np.testing.assert_allclose(nxt, lin, atol=1e-9)


def test_expert_balances_scope12():
    rng = np.random.default_rng(0)
    params = sample_params("scope12", 1000, rng)
    gains = lqr_gains(params)
    frac, _ = _survival(params, lambda s: expert_action(s, gains), rng)
    assert frac >= 0.95
    # the criterion can fail: random actions, or an expert for the wrong sign, do
    frac_random, _ = _survival(params, lambda s: rng.integers(0, 2, len(s)), rng)
    frac_flipped, _ = _survival(params, lambda s: expert_action(s, -gains), rng)
    assert frac_random < 0.05 and frac_flipped < 0.05


def test_noise_shortens_episodes():
    rng = np.random.default_rng(3)
    params = sample_params("scope12", 300, rng)
    gains = lqr_gains(params)
    lengths = [
        _survival(params, lambda s: behaviour_action(s, gains, np.full(300, eps), rng), rng)[1]
        for eps in (0.0, 0.5, 1.0)
    ]
    assert lengths[0] == 200 and lengths[0] > lengths[1] > lengths[2]


def test_behaviour_action_draw_order():
    params = sample_params("scope1", 100, np.random.default_rng(0))
    gains = lqr_gains(params)
    state = np.random.default_rng(1).uniform(-0.05, 0.05, (100, 4))
    eps = np.linspace(0.0, 1.0, 100)
    got = behaviour_action(state, gains, eps, np.random.default_rng(7))
    rng = np.random.default_rng(7)
    u, r = rng.random(100), rng.integers(0, 2, 100)
    assert np.array_equal(got, np.where(u < eps, r, expert_action(state, gains)))
    assert got.dtype == np.int64

    expert = expert_action(state, gains)
    assert np.array_equal(behaviour_action(state, gains, np.zeros(100), rng), expert)
    everywhere_random = behaviour_action(state, gains, np.ones(100), np.random.default_rng(7))
    assert np.array_equal(everywhere_random, r)


def test_expert_pushes_towards_a_falling_pole():
    gains = lqr_gains(np.array([[9.8, 1.0, 0.1, 0.5]]))
    # pole leaning right: move the cart right (action 1) to get under it
    assert expert_action(np.array([[0.0, 0.0, 0.05, 0.0]]), gains).tolist() == [1]
    assert expert_action(np.array([[0.0, 0.0, -0.05, 0.0]]), gains).tolist() == [0]


def test_bad_params_rejected():
    with pytest.raises(ValueError, match="length"):
        lqr_gains(np.array([[9.8, 1.0, 0.1, 0.0]]))
