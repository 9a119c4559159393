"""Cart-pole with randomisable physics: the paper's environment family.

The dynamics are Gymnasium CartPole-v1's, written once as a vectorised numpy core
(`cartpole_step`) that both the single Gymnasium env here and `VectorCartPole` call, so the
two agree bit for bit and, at default params, both reproduce CartPole-v1 exactly.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import logger, spaces
from gymnasium.envs.classic_control import utils

from l2world.envs.errors import EnvError

PARAM_NAMES = ("gravity", "masscart", "masspole", "length")
"""Column order of every params array `[N, 4]` in l2world."""

FORCE_MAG = 10.0
TAU = 0.02  # seconds per step, Euler integration
X_THRESHOLD = 2.4
THETA_THRESHOLD_RADIANS = 12 * 2 * math.pi / 360  # written as in Gymnasium for the same float


def check_params(params: np.ndarray) -> None:
    """EnvError (a ValueError) unless every param in `params [N, 4]` is finite and > 0; a
    wrong shape is a plain ValueError (a bug of the caller, not a bad value)."""
    params = np.asarray(params)
    if params.ndim != 2 or params.shape[1] != len(PARAM_NAMES):
        raise ValueError(f"params must have shape [N, 4] {PARAM_NAMES}, got {params.shape}")
    bad = ~(np.isfinite(params) & (params > 0))
    if bad.any():
        env, col = np.argwhere(bad)[0]
        where = f" (env {env})" if len(params) > 1 else ""
        raise EnvError(
            f"{PARAM_NAMES[col]} must be finite and > 0, got {params[env, col]!r}{where}"
        )


@dataclass(frozen=True)
class CartPoleParams:
    """Physical parameters of one cart-pole task; defaults are CartPole-v1's."""

    gravity: float = 9.8  # g, m/s^2
    masscart: float = 1.0  # m_c, kg
    masspole: float = 0.1  # m_p, kg
    length: float = 0.5  # l, m; HALF the pole's length, as in Gymnasium

    def __post_init__(self) -> None:
        # Coerce so that `gravity=10` and `gravity=10.0` are the same task with the same env_id.
        for name in PARAM_NAMES:
            object.__setattr__(self, name, float(getattr(self, name)))
        check_params(self.as_array()[None])

    def as_array(self) -> np.ndarray:
        """float64 `[4]` in `PARAM_NAMES` order."""
        return np.array([getattr(self, name) for name in PARAM_NAMES], dtype=np.float64)

    @classmethod
    def from_array(cls, a: np.ndarray) -> CartPoleParams:
        """Inverse of `as_array`; `a` is `[4]` in `PARAM_NAMES` order."""
        a = np.asarray(a, dtype=np.float64)
        if a.shape != (len(PARAM_NAMES),):
            raise ValueError(f"expected shape [4] {PARAM_NAMES}, got {a.shape}")
        return cls(*(float(v) for v in a))

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @property
    def env_id(self) -> int:
        """Stable id in [0, 2**63) from the exact float64 bytes of the params.

        Little-endian bytes and blake2b make it identical across machines and Python runs
        (unlike `hash`), so it can name a task in files written on one machine and read on another.
        """
        return params_env_id(self.as_array()[None])[0].item()


def params_env_id(params: np.ndarray) -> np.ndarray:
    """`CartPoleParams.env_id` for each row of `params [N, 4]`; int64 `[N]`."""
    rows = np.ascontiguousarray(params, dtype="<f8")
    ids = [
        int.from_bytes(hashlib.blake2b(row.tobytes(), digest_size=8).digest(), "little") >> 1
        for row in rows
    ]
    return np.array(ids, dtype=np.int64)


def cartpole_step(state: np.ndarray, action: np.ndarray, params: np.ndarray) -> np.ndarray:
    """One Euler step of CartPole-v1's dynamics for N cart-poles at once.

    Args:
        state: float64 `[N, 4]` (x, x_dot, theta, theta_dot).
        action: `[N]` in {0, 1}; 1 pushes right with +FORCE_MAG newtons, 0 pushes left.
        params: float64 `[N, 4]` in `PARAM_NAMES` order.

    Returns:
        next state, float64 `[N, 4]`.

    Every operation is in Gymnasium's order, so each row equals CartPoleEnv.step to the bit:
    IEEE +,-,*,/ are exact whatever the vector width, and numpy's float64 sin/cos give the
    same result for a row of a [N] array as for a scalar (tests/envs/test_cartpole.py checks).
    """
    x, x_dot, theta, theta_dot = np.asarray(state, dtype=np.float64).T
    gravity, masscart, masspole, length = np.asarray(params, dtype=np.float64).T
    total_mass = masspole + masscart
    polemass_length = masspole * length
    force = np.where(np.asarray(action) == 1, FORCE_MAG, -FORCE_MAG)
    costheta = np.cos(theta)
    sintheta = np.sin(theta)

    temp = (force + polemass_length * np.square(theta_dot) * sintheta) / total_mass
    thetaacc = (gravity * sintheta - costheta * temp) / (
        length * (4.0 / 3.0 - masspole * np.square(costheta) / total_mass)
    )
    xacc = temp - polemass_length * thetaacc * costheta / total_mass

    return np.stack(
        [
            x + TAU * x_dot,
            x_dot + TAU * xacc,
            theta + TAU * theta_dot,
            theta_dot + TAU * thetaacc,
        ],
        axis=-1,
    )


def cartpole_terminated(state: np.ndarray) -> np.ndarray:
    """bool `[N]`: cart beyond +-2.4 m or pole beyond +-12 degrees, for float64 `state [N, 4]`."""
    state = np.asarray(state)
    return (np.abs(state[:, 0]) > X_THRESHOLD) | (np.abs(state[:, 2]) > THETA_THRESHOLD_RADIANS)


class RandomCartPoleEnv(gym.Env[np.ndarray, int]):
    """
    ## Description

    Gymnasium's CartPole-v1 with the four physical parameters exposed, so that every task of
    the paper's environment family is one instance. At default params it reproduces
    `gymnasium.make("CartPole-v1")` step for step (same seed and actions give identical
    observations, rewards and terminations).

    ## Action Space

    `Discrete(2)`:

    - 0: push the cart to the left with 10 N
    - 1: push the cart to the right with 10 N

    ## Observation Space

    float32 `[4]`:

    | Num | Observation           | Min                 | Max               |
    |-----|-----------------------|---------------------|-------------------|
    | 0   | Cart Position         | -4.8                | 4.8               |
    | 1   | Cart Velocity         | -Inf                | Inf               |
    | 2   | Pole Angle            | ~ -0.418 rad (-24°) | ~ 0.418 rad (24°) |
    | 3   | Pole Angular Velocity | -Inf                | Inf               |

    The internal state `self.state` is float64; observations are its float32 cast.

    ## Rewards

    +1 for every step, including the terminating one; 0 for steps taken after termination
    (as in CartPole-v1, which also warns).

    ## Starting State

    Every state variable uniform in (-0.05, 0.05), drawn with `self.np_random` as CartPole-v1;
    `reset(options={"low": ..., "high": ...})` changes the bounds, also as CartPole-v1.

    ## Episode End

    1. Termination: pole angle beyond +-12°.
    2. Termination: cart position beyond +-2.4.
    3. Truncation: 500 steps, by the TimeLimit wrapper of `gymnasium.make("l2world/RandomCartPole-v0")`.

    ## Arguments

    | Parameter     | Type  | Default | Description                         |
    |---------------|-------|---------|-------------------------------------|
    | `gravity`     | float | 9.8     | g, m/s^2                            |
    | `masscart`    | float | 1.0     | cart mass m_c, kg                   |
    | `masspole`    | float | 0.1     | pole mass m_p, kg                   |
    | `length`      | float | 0.5     | HALF the pole's length l, m         |
    | `render_mode` | None  | None    | rendering is not supported          |

    All four params must be finite and > 0 (EnvError otherwise). `info` of `reset` and `step`
    holds `params` (the `CartPoleParams`) and `env_id` (its stable integer id).

    ```python
    >>> import gymnasium as gym, l2world
    >>> env = gym.make("l2world/RandomCartPole-v0", gravity=12.0, length=0.3)
    >>> obs, info = env.reset(seed=0)
    ```
    """

    metadata = {"render_modes": [], "render_fps": 50}

    def __init__(
        self,
        gravity: float = 9.8,
        masscart: float = 1.0,
        masspole: float = 0.1,
        length: float = 0.5,
        render_mode: str | None = None,
    ):
        if render_mode is not None:
            raise EnvError(f"render_mode {render_mode!r} is not supported; use None")
        self.render_mode = render_mode
        self.params = CartPoleParams(gravity, masscart, masspole, length)
        self.gravity, self.masscart, self.masspole, self.length = self.params.as_array().tolist()
        self.force_mag = FORCE_MAG
        self.tau = TAU
        self.x_threshold = X_THRESHOLD
        self.theta_threshold_radians = THETA_THRESHOLD_RADIANS
        self._params_row = self.params.as_array()[None]  # [1, 4] for the shared vectorised core
        self._info = {"params": self.params, "env_id": self.params.env_id}

        high = np.array(
            [X_THRESHOLD * 2, np.inf, THETA_THRESHOLD_RADIANS * 2, np.inf], dtype=np.float32
        )
        self.action_space = spaces.Discrete(2)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.state: np.ndarray | None = None  # float64 [4]
        self.steps_beyond_terminated: int | None = None

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        assert self.action_space.contains(action), f"{action!r} ({type(action)}) invalid"
        assert self.state is not None, "Call reset before using step method."
        # One row through the same core as VectorCartPole, so singles and vector agree exactly.
        self.state = cartpole_step(self.state[None], np.array([action]), self._params_row)[0]
        terminated = bool(cartpole_terminated(self.state[None])[0])

        if not terminated:
            reward = 1.0
        elif self.steps_beyond_terminated is None:
            self.steps_beyond_terminated = 0
            reward = 1.0
        else:
            if self.steps_beyond_terminated == 0:
                logger.warn(
                    "You are calling 'step()' even though this environment has already returned "
                    "terminated = True. You should always call 'reset()' once you receive "
                    "'terminated = True' -- any further steps are undefined behavior."
                )
            self.steps_beyond_terminated += 1
            reward = 0.0
        return self.state.astype(np.float32), reward, terminated, False, dict(self._info)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        low, high = utils.maybe_parse_reset_bounds(options, -0.05, 0.05)
        self.state = self.np_random.uniform(low=low, high=high, size=(4,))
        self.steps_beyond_terminated = None
        return self.state.astype(np.float32), dict(self._info)
