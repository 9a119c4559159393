"""Random discrete MDP families for Theorem 1 (paper Sec. 3.3, appendix A), fully observed
(o = s, so |O| = |S|), and contexts drawn as the theorem assumes.

Family construction (one base, a diversity dial w in [0, 1]):

    P_base[s, a, :] ~ Dirichlet(base_concentration * 1_S)          shared by the family
    D_e[s, a, :]    ~ Dirichlet(env_concentration * 1_S)           one per environment
    P_e             = (1 - w) * P_base + w * D_e                   then floored, see below

so TV(p_e1(.|s,a), p_e2(.|s,a)) = w * TV(D_e1, D_e2) <= w for every (s, a): w bounds the
diversity term of Theorem 1 and w = 0 makes every environment the base. Entries are floored at
``P_FLOOR`` and renormalised so that log-likelihoods and KL divergences stay finite (a
Dirichlet draw with a small concentration can underflow to exactly 0).

Every tensor comes from its own seed stream ``(seed, S, A, split, index)``, so environment i is
the same whatever ``n_envs`` is (the |E| = 16 family is a prefix of the |E| = 1024 one) and
the unseen environments (split 1) are fresh draws of the same family, never training ones.

Shapes: S = n_states, A = n_actions; a transition tensor is P [S, A, S'] (or [E, S, A, S']),
contexts are [n, T] int arrays, counts n(s, a, s') are [n, S, A, S'].
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass

import numpy as np

from l2world.config import ConfigError

P_FLOOR = 1e-12
_TRAIN, _UNSEEN, _BASE = 0, 1, 2


@dataclass(frozen=True)
class FamilySpec:
    """One family of random discrete MDPs and its training set E (serialisable)."""

    n_states: int = 4            # |S| = |O| (fully observed)
    n_actions: int = 2           # |A|
    n_envs: int = 16             # |E|, training environments
    diversity: float = 0.5       # w: mixing weight of the per-env Dirichlet draw
    base_concentration: float = 1.0   # Dirichlet concentration of P_base
    env_concentration: float = 1.0    # Dirichlet concentration of each D_e
    n_unseen: int = 4            # fresh environments of the same family (held out)
    seed: int = 0

    def __post_init__(self):
        checks = (("n_states", 2), ("n_actions", 1), ("n_envs", 1), ("n_unseen", 0), ("seed", 0))
        for name, lo in checks:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ConfigError(f"FamilySpec.{name}: must be an integer >= {lo}, got {v!r}")
        if not 0.0 <= self.diversity <= 1.0:
            raise ConfigError(f"FamilySpec.diversity: must be in [0, 1], got {self.diversity!r}")
        for name in ("base_concentration", "env_concentration"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"FamilySpec.{name}: must be > 0, got {getattr(self, name)!r}")

    @property
    def label(self) -> str:
        """The family's train_set label in results files, e.g. ``E=16;S=4;A=2;w=0.5`` (no
        commas: the results CSV is unquoted)."""
        return f"E={self.n_envs};S={self.n_states};A={self.n_actions};w={self.diversity:g}"

    def tensor_key(self) -> str:
        """What the tensors depend on (not n_envs, n_unseen): the hash input of env ids."""
        d = self.to_dict()
        del d["n_envs"], d["n_unseen"]
        return json.dumps(d, sort_keys=True)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "FamilySpec":
        valid = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - valid)
        if unknown:
            raise ConfigError(f"unknown FamilySpec key(s) {', '.join(unknown)}; "
                              f"valid: {', '.join(sorted(valid))}")
        return cls(**d)

    @classmethod
    def from_json(cls, text: str) -> "FamilySpec":
        return cls.from_dict(json.loads(text))


@dataclass(frozen=True)
class Family:
    """The tensors of a family: training envs E and unseen envs, with their ids."""

    spec: FamilySpec
    train: np.ndarray        # [E, S, A, S'] float64
    unseen: np.ndarray       # [U, S, A, S'] float64
    train_ids: tuple[str, ...]
    unseen_ids: tuple[str, ...]


def _stream(spec: FamilySpec, split: int, index: int) -> np.random.Generator:
    return np.random.default_rng([spec.seed, spec.n_states, spec.n_actions, split, index])


def _floor(p: np.ndarray) -> np.ndarray:
    p = np.maximum(p, P_FLOOR)
    return p / p.sum(-1, keepdims=True)


def base_tensor(spec: FamilySpec) -> np.ndarray:
    """P_base [S, A, S']."""
    rng = _stream(spec, _BASE, 0)
    shape = (spec.n_states, spec.n_actions)
    return rng.dirichlet(np.full(spec.n_states, spec.base_concentration), size=shape)


def env_tensors(spec: FamilySpec, split: str, indices) -> np.ndarray:
    """P_e [len(indices), S, A, S'] of the given split ("train" or "unseen")."""
    code = {"train": _TRAIN, "unseen": _UNSEEN}[split]
    base, w = base_tensor(spec), spec.diversity
    alpha = np.full(spec.n_states, spec.env_concentration)
    shape = (spec.n_states, spec.n_actions)
    out = np.empty((len(indices), *shape, spec.n_states))
    for j, i in enumerate(indices):
        out[j] = _floor((1 - w) * base + w * _stream(spec, code, int(i)).dirichlet(alpha, shape))
    return out


def env_id(spec: FamilySpec, split: str, index: int) -> str:
    """Stable id of environment ``index`` of ``split``: a hash of what its tensor depends on."""
    h = hashlib.sha1(f"{spec.tensor_key()}|{split}|{index}".encode()).hexdigest()
    return f"mdp-{h[:12]}"


def make_family(spec: FamilySpec) -> Family:
    return Family(spec, env_tensors(spec, "train", range(spec.n_envs)),
                  env_tensors(spec, "unseen", range(spec.n_unseen)),
                  tuple(env_id(spec, "train", i) for i in range(spec.n_envs)),
                  tuple(env_id(spec, "unseen", i) for i in range(spec.n_unseen)))


def tv_per_query(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """TV(p(.|s,a), q(.|s,a)) = 1/2 sum_s' |p - q| for tensors [..., S, A, S'] -> [..., S, A]."""
    return 0.5 * np.abs(p - q).sum(-1)


def _categorical(cdf: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One draw per row of cdf [..., S] -> [...] (inverse CDF; clipped against rounding)."""
    u = rng.random(cdf.shape[:-1])
    return np.minimum((u[..., None] > cdf).sum(-1), cdf.shape[-1] - 1)


def sample_context(P: np.ndarray, n: int, T: int, rng: np.random.Generator):
    """The theorem's context C_T, n times: (s, a) uniform i.i.d., s' ~ P(.|s, a).

    P [S, A, S'] -> (s [n, T], a [n, T], s_next [n, T]) int64.
    """
    S, A, _ = P.shape
    s = rng.integers(0, S, size=(n, T))
    a = rng.integers(0, A, size=(n, T))
    return s, a, _categorical(P.cumsum(-1)[s, a], rng)


def context_counts(s, a, s_next, n_states: int, n_actions: int) -> np.ndarray:
    """n(s, a, s') of contexts [n, T] -> [n, S, A, S'] int64, the learners' sufficient
    statistic."""
    n = s.shape[0]
    k = n_states * n_actions * n_states
    flat = (s * n_actions + a) * n_states + s_next + k * np.arange(n)[:, None]
    return np.bincount(flat.ravel(), minlength=n * k).reshape(n, n_states, n_actions, n_states)


def sample_counts(P: np.ndarray, n: int, t_grid, rng: np.random.Generator) -> np.ndarray:
    """Counts n(s, a, s') of n nested contexts C_T at every T of the increasing t_grid.

    Fast path of ``context_counts(*sample_context(...))``: under the theorem's i.i.d. uniform
    queries the counts of C_T are Multinomial(T, p(s, a, s') = P[s, a, s'] / (|S||A|)), and
    C_T2 extends C_T1, so each step adds a Multinomial(T2 - T1) draw. P [S, A, S'] ->
    [len(t_grid), n, S, A, S'] int64.
    """
    t_grid = np.asarray(t_grid, dtype=np.int64)
    if t_grid.ndim != 1 or (np.diff(t_grid) <= 0).any() or t_grid[0] < 0:
        raise ValueError(f"t_grid: must be strictly increasing and >= 0, got {t_grid.tolist()}")
    pvals = np.repeat((P / (P.shape[0] * P.shape[1])).reshape(1, -1), n, axis=0)
    out = np.empty((len(t_grid), n, P.size), dtype=np.int64)
    counts, t_prev = np.zeros((n, P.size), dtype=np.int64), 0
    for i, t in enumerate(t_grid):
        if t > t_prev:
            counts = counts + rng.multinomial(t - t_prev, pvals)
        out[i], t_prev = counts, t
    return out.reshape(len(t_grid), n, *P.shape)


def sample_trajectories(P: np.ndarray, n: int, T: int, rng: np.random.Generator):
    """n trajectories of T steps: s_0 uniform, a_t uniform, s_{t+1} ~ P(.|s_t, a_t).

    P [S, A, S'] -> (states [n, T + 1], actions [n, T]) int64, for training sequence models.
    """
    S, A, _ = P.shape
    cdf = P.cumsum(-1)
    states = np.empty((n, T + 1), dtype=np.int64)
    actions = rng.integers(0, A, size=(n, T))
    states[:, 0] = rng.integers(0, S, size=n)
    for t in range(T):
        states[:, t + 1] = _categorical(cdf[states[:, t], actions[:, t]], rng)
    return states, actions
