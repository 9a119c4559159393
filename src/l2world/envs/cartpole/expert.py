"""Per-task expert: LQR on the cart-pole linearised about upright, applied as bang-bang.

The paper's behaviour policy is an expert per environment mixed with random actions (eps);
here the expert is the discrete-time LQR of each task's own Euler-discretised linear model.
"""

from __future__ import annotations

import numpy as np

from l2world.envs.cartpole.env import TAU, check_params

# Only the sign of u = -K s is used and K is invariant to scaling Q and R together, so what
# matters is their ratio. Among the diagonal Q and R we tried, all balance every scope12 task
# for 500 steps; this one was among those whose episodes last longest under random-action
# noise (eps = 0.3 to 0.7), within about 1 % of the best.
LQR_Q = np.diag([1.0, 1.0, 10.0, 1.0])
"""State cost on (x, x_dot, theta, theta_dot); the x terms keep the cart inside +-2.4."""
LQR_R = np.array([[1.0]])
"""Cost on the force F in newtons."""
_DARE_MAX_STEPS = 64


def linearised_dynamics(params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time ds/dt = A s + B F about s = 0 for each task.

    Linearising `cartpole_step`'s equations at theta = theta_dot = 0 (sin ~ theta, cos ~ 1):
    with M = m_c + m_p and D = l (4/3 - m_p / M),
        theta_acc = (g / D) theta - F / (M D)
        x_acc     = -(m_p l g / (M D)) theta + (1 + m_p l / (M D)) F / M.

    Args:
        params: float64 `[N, 4]` (gravity, masscart, masspole, length).

    Returns:
        A float64 `[N, 4, 4]`, B float64 `[N, 4, 1]`, states ordered (x, x_dot, theta, theta_dot).
    """
    params = np.asarray(params, dtype=np.float64)
    check_params(params)
    g, mc, mp, l = params.T
    total_mass = mc + mp
    d = l * (4.0 / 3.0 - mp / total_mass)
    n = len(params)
    a = np.zeros((n, 4, 4))
    a[:, 0, 1] = 1.0
    a[:, 1, 2] = -mp * l * g / (total_mass * d)
    a[:, 2, 3] = 1.0
    a[:, 3, 2] = g / d
    b = np.zeros((n, 4, 1))
    b[:, 1, 0] = (1.0 + mp * l / (total_mass * d)) / total_mass
    b[:, 3, 0] = -1.0 / (total_mass * d)
    return a, b


def solve_dare(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Stabilising solution P of the discrete ARE for a batch, by structure-preserving doubling.

    P = A'PA - A'PB (R + B'PB)^-1 B'PA + Q. Doubling converges quadratically (about 11 steps
    for scope12 tasks), so a batch of N systems costs a few batched 4x4 solves rather than N
    calls to `scipy.linalg.solve_discrete_are`, which the tests use as the reference.

    Args:
        a: `[N, n, n]`; b: `[N, n, m]`; q: `[n, n]`; r: `[m, m]`.

    Returns:
        P float64 `[N, n, n]`.
    """
    eye = np.eye(a.shape[-1])
    a_k = np.array(a, dtype=np.float64)
    g_k = b @ np.linalg.solve(r, np.swapaxes(b, -1, -2))
    h_k = np.broadcast_to(q, a_k.shape).astype(np.float64)
    for _ in range(_DARE_MAX_STEPS):
        w = eye + g_k @ h_k
        w_a, w_g = np.linalg.solve(w, a_k), np.linalg.solve(w, g_k)
        h_next = h_k + np.swapaxes(a_k, -1, -2) @ h_k @ w_a
        g_k = g_k + a_k @ w_g @ np.swapaxes(a_k, -1, -2)
        a_k = a_k @ w_a
        change = np.abs(h_next - h_k).max(axis=(-2, -1)) / np.abs(h_next).max(axis=(-2, -1))
        h_k = h_next
        if (change < 1e-14).all():
            return h_k
    raise RuntimeError(f"DARE doubling did not converge in {_DARE_MAX_STEPS} steps")


def lqr_gains(params: np.ndarray) -> np.ndarray:
    """Discrete LQR gains K `[N, 4]` (float64) for each task in `params [N, 4]`.

    The model is the Euler discretisation s' = (I + tau A) s + tau B F, which is exactly what
    the simulator integrates to first order; the optimal force is u = -K s with
    K = (R + B'PB)^-1 B'PA.
    """
    a, b = linearised_dynamics(params)
    ad, bd = np.eye(4) + TAU * a, TAU * b
    p = solve_dare(ad, bd, LQR_Q, LQR_R)
    bd_t = np.swapaxes(bd, -1, -2)
    return np.linalg.solve(LQR_R + bd_t @ p @ bd, bd_t @ p @ ad)[:, 0, :]


def expert_action(state: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """Bang-bang LQR action, int64 `[N]`: 1 (push right, +10 N) where u = -K s > 0, else 0.

    Args:
        state: float64 `[N, 4]`.
        gains: float64 `[N, 4]` from `lqr_gains`.
    """
    u = -np.einsum("nd,nd->n", gains, np.asarray(state, dtype=np.float64))
    return (u > 0).astype(np.int64)


def behaviour_action(
    state: np.ndarray, gains: np.ndarray, eps: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Expert action replaced, with probability eps[i], by a uniformly random one; int64 `[N]`.

    Draw order, fixed so that data generation is reproducible: every call draws
    `u = rng.random(N)` then `r = rng.integers(0, 2, N)`, whatever eps is, and env i takes
    r[i] where u[i] < eps[i], else the expert action. eps = 0 is the expert, eps = 1 is random.

    Args:
        state: float64 `[N, 4]`; gains: `[N, 4]`; eps: `[N]` (or a scalar) in [0, 1].
    """
    expert = expert_action(state, gains)
    n = len(expert)
    eps = np.broadcast_to(np.asarray(eps, dtype=np.float64), (n,))
    u = rng.random(n)
    r = rng.integers(0, 2, n)
    return np.where(u < eps, r, expert).astype(np.int64)
