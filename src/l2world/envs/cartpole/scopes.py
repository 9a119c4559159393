"""Parameter scopes of the paper's appendix: boxes of (g, m_c, m_p, l) to draw tasks from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from l2world.envs.cartpole.env import PARAM_NAMES
from l2world.envs.errors import EnvError

# Rejection sampling draws blocks of this many candidates at least; it keeps the number of
# rng calls small for scopes that reject little (scope2 rejects about 0.5 % of its box).
_MIN_BLOCK = 64


@dataclass(frozen=True)
class Scope:
    """A box of params, optionally minus another scope's box.

    `low`/`high` are (gravity, masscart, masspole, length), closed bounds; `length` is the
    HALF pole length as in Gymnasium.
    """

    name: str
    low: tuple[float, float, float, float]
    high: tuple[float, float, float, float]
    exclude: str | None = None  # name of a scope whose (closed) box is cut out
    description: str = ""


_SCOPE1 = Scope("scope1", (8.0, 0.8, 0.08, 0.4), (12.0, 1.2, 0.12, 0.6),
                description="narrow box around CartPole-v1")
_SCOPE12 = Scope("scope12", (2.0, 0.5, 0.05, 0.2), (16.0, 2.0, 0.20, 1.0),
                 description="wide box containing scope1")

SCOPES: dict[str, Scope] = {
    s.name: s
    for s in (
        Scope("original", (9.8, 1.0, 0.1, 0.5), (9.8, 1.0, 0.1, 0.5),
              description="CartPole-v1's single task"),
        _SCOPE1,
        _SCOPE12,
        Scope("scope2", _SCOPE12.low, _SCOPE12.high, exclude="scope1",
              description="scope12 minus scope1 (a task with all four params in scope1 is out)"),
    )
}
"""Registry of scopes by name, from the paper's appendix."""


def get_scope(name: str) -> Scope:
    """The `Scope` called `name`; EnvError listing valid names otherwise."""
    try:
        return SCOPES[name]
    except KeyError:
        raise EnvError(f"unknown scope {name!r}; valid scopes: {sorted(SCOPES)}") from None


def _in_box(params: np.ndarray, scope: Scope) -> np.ndarray:
    return ((params >= scope.low) & (params <= scope.high)).all(axis=-1)


def in_scope(params: np.ndarray, scope: str) -> np.ndarray:
    """bool `[N]`: whether each row of `params [N, 4]` lies in `scope`."""
    s = get_scope(scope)
    params = np.asarray(params, dtype=np.float64)
    inside = _in_box(params, s)
    if s.exclude is not None:
        inside &= ~in_scope(params, s.exclude)
    return inside


def sample_params(scope: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """Draw `n` tasks uniformly from `scope`; float64 `[n, 4]` in `PARAM_NAMES` order.

    Deterministic in the state of `rng`: candidates are drawn in blocks with
    `rng.uniform(low, high, (max(2 * remaining, 64), 4))` and the accepted ones kept in order
    until `n` are collected (a single block unless the scope has an excluded part).
    """
    s = get_scope(scope)
    if n < 0:
        raise EnvError(f"n must be >= 0, got {n}")
    if s.exclude is None:
        return rng.uniform(s.low, s.high, (n, len(PARAM_NAMES)))
    chosen: list[np.ndarray] = []
    remaining = n
    while remaining > 0:
        block = rng.uniform(s.low, s.high, (max(2 * remaining, _MIN_BLOCK), len(PARAM_NAMES)))
        block = block[in_scope(block, scope)][:remaining]
        chosen.append(block)
        remaining -= len(block)
    return np.concatenate(chosen, axis=0) if chosen else np.empty((0, len(PARAM_NAMES)))
