"""The paper's random cart-pole datasets (appendix, Fig. "cartpole_variants"), by name.

Every set holds 200-step trajectories collected with the noisy expert (``envs.expert``):
per trajectory a noise level eps ~ U[0.3, 0.7]; at each step the expert action is replaced by a
uniformly random one with probability eps. An episode that terminates inside a trajectory is
reset and the trajectory goes on, so one context spans several episodes; ``reset[t]`` marks
the first observation of each episode.

Trajectory ``i`` of a set belongs to environment ``i % n_envs`` (round robin), so any prefix of
the set covers all its environments.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass

import numpy as np

from l2world.data.format import DatasetError
from l2world.envs.cartpole import CartPoleParams
from l2world.envs.cartpole.expert import expert_action, lqr_gains
from l2world.envs.cartpole.scopes import sample_params
from l2world.envs.cartpole.vector import VectorCartPole

TRAJ_LEN = 200
NOISE_RANGE = (0.3, 0.7)


@dataclass(frozen=True)
class CartPoleSetSpec:
    name: str
    scope: str  # where the environments are drawn from (envs.scopes)
    n_envs: int
    traj_per_env: int  # at scale 1
    split: str  # "train" or "eval"
    env_set: str = ""  # whose environments these are; "" means its own (drawn fresh)
    unseen: bool = False  # an eval set whose envs must be disjoint from every training set

    @property
    def env_source(self) -> str:
        return self.env_set or self.name

    def n_traj_per_env(self, scale: float) -> int:
        return max(1, int(round(self.traj_per_env * scale)))


SETS: dict[str, CartPoleSetSpec] = {s.name: s for s in [
    CartPoleSetSpec("1-env", "original", 1, 128_000, "train"),
    CartPoleSetSpec("4-envs", "scope12", 4, 32_000, "train"),
    CartPoleSetSpec("16-envs", "scope12", 16, 8_000, "train"),
    CartPoleSetSpec("8k-envs-scope1", "scope1", 8_000, 16, "train"),
    CartPoleSetSpec("8k-envs-scope12", "scope12", 8_000, 16, "train"),
    CartPoleSetSpec("eval-seen-4envs", "scope12", 4, 256, "eval", env_set="4-envs"),
    CartPoleSetSpec("eval-scope1", "scope1", 256, 4, "eval", unseen=True),
    CartPoleSetSpec("eval-scope2", "scope2", 256, 4, "eval", unseen=True),
]}


def get_spec(name: str) -> CartPoleSetSpec:
    if name not in SETS:
        raise DatasetError(f"unknown cart-pole dataset {name!r}; valid: {', '.join(SETS)}")
    return SETS[name]


def _name_key(name: str) -> int:
    return int.from_bytes(hashlib.blake2b(name.encode(), digest_size=4).digest(), "little")


def env_table(spec: CartPoleSetSpec, seed: int) -> np.ndarray:
    """The set's environment parameters [E, 4] (g, m_c, m_p, l), a function of (seed, env set)."""
    source = get_spec(spec.env_source)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0, _name_key(source.name))))
    return sample_params(source.scope, source.n_envs, rng)


def env_ids(params: np.ndarray) -> np.ndarray:
    return np.array([CartPoleParams.from_array(p).env_id for p in params], dtype=np.int64)


def overlap_with_training_sets(ids: np.ndarray, seed: int) -> dict[str, int]:
    """How many of ``ids`` each training set (same seed) also contains: the proof of 'unseen'."""
    ids = set(ids.tolist())
    return {s.name: len(ids & set(env_ids(env_table(s, seed)).tolist()))
            for s in SETS.values() if s.split == "train"}


def _draws(rng, n: int, traj_len: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every random number of ``n`` trajectories, drawn up front: (initial and reset states
    [N, T + 1, 4], u [N, T], r [N, T]). ``rng``: one Generator for all rows or one per row."""
    def one(g, shape=()):
        return (g.uniform(-0.05, 0.05, (*shape, traj_len + 1, 4)), g.random((*shape, traj_len)),
                g.integers(0, 2, (*shape, traj_len)))
    if isinstance(rng, np.random.Generator):
        return one(rng, (n,))
    if len(rng) != n:
        raise ValueError(f"rng: need one Generator or {n}, got {len(rng)}")
    states, u, r = zip(*(one(g) for g in rng))
    return np.stack(states), np.stack(u), np.stack(r)


def rollout(params: np.ndarray, noise: np.ndarray, rng, traj_len: int = TRAJ_LEN,
            gains: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Collect one 200-step trajectory per row of ``params`` [N, 4] with the noisy expert.

    ``rng`` is one Generator, or one per row: then row i draws only from ``rng[i]``, so a
    trajectory does not depend on which others are collected with it. Each row's randomness
    is drawn up front (``_draws``): the k-th episode starts from state k, and step t takes the
    random action r[t] where u[t] < eps, else the expert's (``behaviour_action``'s rule).

    Returns obs [N, T, 4] f32, action [N, T] u8, reward [N, T] f32, reset [N, T] bool (obs_t
    starts an episode), terminated [N, T] bool (the step from obs_t ended the episode, so
    obs_{t+1} is a fresh reset and not a successor of obs_t).
    """
    n = params.shape[0]
    gains = lqr_gains(params) if gains is None else gains
    states, u, r = _draws(rng, n, traj_len)
    episode = np.zeros(n, np.int64)  # index into states of each row's current episode
    env = VectorCartPole(params)
    env.set_state(states[:, 0])
    obs = env.state.astype(np.float32)
    out = {
        "obs": np.empty((n, traj_len, 4), np.float32),
        "action": np.empty((n, traj_len), np.uint8),
        "reward": np.empty((n, traj_len), np.float32),
        "reset": np.empty((n, traj_len), bool),
        "terminated": np.empty((n, traj_len), bool),
    }
    starts = np.ones(n, bool)
    rows = np.arange(n)
    for t in range(traj_len):
        out["obs"][:, t] = obs
        out["reset"][:, t] = starts
        action = np.where(u[:, t] < noise, r[:, t], expert_action(obs, gains)).astype(np.int64)
        obs, reward, terminated = env.step(action)
        out["action"][:, t] = action
        out["reward"][:, t] = reward
        out["terminated"][:, t] = terminated
        if terminated.any():
            episode += terminated
            state = env.state.copy()
            state[terminated] = states[rows[terminated], episode[terminated]]
            env.set_state(state)
            obs = state.astype(np.float32)
        starts = terminated
    return out


def trajectory_rng(spec: CartPoleSetSpec, seed: int, i: int) -> np.random.Generator:
    """The generator of trajectory ``i`` of the set: all its randomness, whatever the shard."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1, _name_key(spec.name),
                                                                         i)))


def generate_shard(name: str, seed: int, scale: float, start: int,
                   stop: int) -> dict[str, np.ndarray]:
    """Trajectories [start, stop) of set ``name``; trajectory i depends only on (set, seed, i)."""
    spec = get_spec(name)
    table = env_table(spec, seed)
    env_index = np.arange(start, stop) % len(table)
    rngs = [trajectory_rng(spec, seed, i) for i in range(start, stop)]
    params = table[env_index]
    noise = np.array([g.uniform(*NOISE_RANGE) for g in rngs])
    uniq, inverse = np.unique(env_index, return_inverse=True)
    gains = lqr_gains(table[uniq])[inverse]
    data = rollout(params, noise, rngs, gains=gains)
    data.update(
        env_index=env_index.astype(np.int32),
        env_id=env_ids(table)[env_index],
        params=params.astype(np.float64),
        noise=noise.astype(np.float32),
    )
    return data


def describe(spec: CartPoleSetSpec, seed: int, scale: float) -> dict:
    per_env = spec.n_traj_per_env(scale)
    n_traj = per_env * spec.n_envs
    return {
        "spec": asdict(spec),
        "seed": seed,
        "scale": scale,
        "traj_len": TRAJ_LEN,
        "n_envs": spec.n_envs,
        "traj_per_env": per_env,
        "n_trajectories": n_traj,
        "n_steps": n_traj * TRAJ_LEN,
        "noise_range": list(NOISE_RANGE),
    }
