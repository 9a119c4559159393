"""N cart-poles with per-env physics stepped at once, for fast data generation."""

from __future__ import annotations

import numpy as np

from l2world.envs.cartpole.env import cartpole_step, cartpole_terminated, check_params
from l2world.envs.errors import EnvError


class VectorCartPole:
    """N independent cart-poles, env i with its own params row, stepped by one numpy call.

    Row i evolves exactly (bit for bit) as `RandomCartPoleEnv(*params[i])` given the same
    initial state and actions, since both call `cartpole_step`. There is no auto-reset and no
    time limit: a terminated env keeps integrating until the caller resets it with a mask.

    Attributes:
        params: float64 `[N, 4]` (gravity, masscart, masspole, length), read-only.
        state: float64 `[N, 4]` (x, x_dot, theta, theta_dot); valid after `reset` or `set_state`.
    """

    def __init__(self, params: np.ndarray):
        params = np.array(params, dtype=np.float64)  # own copy: callers may reuse their buffer
        check_params(params)
        params.setflags(write=False)
        self.params = params
        self.num_envs = len(params)
        self.state = np.zeros((self.num_envs, 4), dtype=np.float64)
        self._started = False

    def reset(self, rng: np.random.Generator, mask: np.ndarray | None = None) -> np.ndarray:
        """Draw fresh initial states for the envs in `mask` (all envs when None).

        The k masked envs get `rng.uniform(-0.05, 0.05, (k, 4))`, rows in env order; the others
        keep their state. With one env, `reset(np.random.default_rng(s))` gives the same state
        as `RandomCartPoleEnv.reset(seed=s)`.

        Returns:
            obs float32 `[N, 4]` of all envs.
        """
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"mask must have shape [{self.num_envs}], got {mask.shape}")
        if not self._started and not mask.all():
            raise RuntimeError("the first reset must cover every env (mask=None)")
        self.state[mask] = rng.uniform(-0.05, 0.05, (int(mask.sum()), 4))
        self._started = True
        return self.state.astype(np.float32)

    def set_state(self, state: np.ndarray) -> None:
        """Set every env's state from float64 `state [N, 4]` (copied)."""
        state = np.asarray(state, dtype=np.float64)
        if state.shape != self.state.shape:
            raise ValueError(f"state must have shape {self.state.shape}, got {state.shape}")
        self.state = state.copy()
        self._started = True

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance every env one step of 0.02 s.

        Args:
            action: int `[N]` in {0, 1} (0 pushes left, 1 pushes right).

        Returns:
            obs float32 `[N, 4]`, reward float32 `[N]` (1.0 everywhere, as CartPole-v1 before
            and at termination), terminated bool `[N]` (of the new state).
        """
        if not self._started:
            raise RuntimeError("call reset or set_state before step")
        action = np.asarray(action)
        if action.shape != (self.num_envs,) or not ((action == 0) | (action == 1)).all():
            raise EnvError(f"action must be [{self.num_envs}] with values in {{0, 1}}")
        self.state = cartpole_step(self.state, action, self.params)
        reward = np.ones(self.num_envs, dtype=np.float32)
        return self.state.astype(np.float32), reward, cartpole_terminated(self.state)
