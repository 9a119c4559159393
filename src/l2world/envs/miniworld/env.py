"""MiniWorld's own environments through Gymnasium, one stable id per environment.

An environment is a frozen ``MiniWorldTask``: a *variant* (a registered MiniWorld env id with
its constructor arguments, ``VARIANTS``) and a *layout seed*, the seed of MiniWorld's
``reset``, which draws the floor plan (mazes), the object and start placement and, with domain
randomisation on, the lighting, sky and object colours, the camera height, pitch and field of
view, and the texture variant of every wall, floor and ceiling where MiniWorld ships several
(e.g. ``concrete_1..4``, ``cardboard_1..4``; ``brick_wall`` has one). ``task_id`` is
``<variant>-<layout seed>``.

| | |
|---|---|
| action space | ``Discrete(3)``: 0 turn left, 1 turn right, 2 move forward (MiniWorld's own numbering; every variant here uses these three) |
| observation | uint8 ``[H, W, 3]`` first-person RGB, ``H = W = resolution`` (MiniWorld's ``obs_width/obs_height``) |
| dynamics | forward step 0.15 m, turn step 15 degrees, no drift (MiniWorld's defaults with their per-step randomisation off, so that one action always means one motion) |
| pose | ``(x, z, heading)``: MiniWorld's ``agent.pos[[0, 2]]`` and ``agent.dir`` (radians, counter-clockwise seen from above) |
| episode end | none: the env's own termination (box reached) and step limit are ignored by the data generator, which sets its own goals (``envs.miniworld.oracle``) |
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np

from l2world.envs.errors import EnvError
from l2world.envs.miniworld import load_miniworld

N_ACTIONS = 3  # turn left, turn right, move forward
TURN_LEFT, TURN_RIGHT, FORWARD = 0, 1, 2
FORWARD_STEP = 0.15  # m (MiniWorld's default)
TURN_STEP = 15.0  # degrees (MiniWorld's default)

# variant -> (MiniWorld env id, constructor arguments). Rooms with portals, a goal box, no
# object interaction; Sign (4 actions, text), Sidewalk (open edge), PickupObjects, PutNext and
# CollectHealth (manipulation, respawns) are left out.
VARIANTS: dict[str, tuple[str, dict]] = {
    "maze2x2": ("MiniWorld-MazeS2-v0", {}),
    "maze3x3": ("MiniWorld-MazeS3-v0", {}),
    "maze3x4": ("MiniWorld-Maze-v0", {"num_rows": 3, "num_cols": 4}),
    "maze4x4": ("MiniWorld-Maze-v0", {"num_rows": 4, "num_cols": 4}),
    "threerooms": ("MiniWorld-ThreeRooms-v0", {}),
    "fourrooms": ("MiniWorld-FourRooms-v0", {}),
    "tmaze": ("MiniWorld-TMaze-v0", {}),
    "ymaze": ("MiniWorld-YMaze-v0", {}),
    "hallway": ("MiniWorld-Hallway-v0", {}),
    "oneroom": ("MiniWorld-OneRoom-v0", {}),
}


@dataclass(frozen=True)
class MiniWorldTask:
    """One environment: ``variant`` (a key of ``VARIANTS``) with MiniWorld layout seed
    ``layout_seed`` (``reset(seed=layout_seed)``)."""

    variant: str
    layout_seed: int

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise EnvError(f"miniworld variant {self.variant!r}; valid: {', '.join(VARIANTS)}")
        if not 0 <= self.layout_seed < 2**32:
            raise EnvError(f"layout_seed must lie in [0, 2**32), got {self.layout_seed}")

    @property
    def task_id(self) -> str:
        return f"{self.variant}-{self.layout_seed:010d}"

    @property
    def env_id(self) -> str:
        return VARIANTS[self.variant][0]

    def to_dict(self) -> dict:
        return {**asdict(self), "task_id": self.task_id, "env_id": self.env_id,
                "env_kwargs": VARIANTS[self.variant][1]}


def variant_of_index(e: int) -> str:
    """Env ``e`` of a stream cycles through the variants, so any E >= 10 holds all of them."""
    return list(VARIANTS)[e % len(VARIANTS)]


def layout_seed(seed: int, stream_key: int, e: int) -> int:
    ss = np.random.SeedSequence(seed, spawn_key=(0, stream_key, e))
    return int(ss.generate_state(1)[0])


def name_key(name: str) -> int:
    return int.from_bytes(hashlib.blake2b(name.encode(), digest_size=4).digest(), "little")


def _nav_params():
    """MiniWorld's domain-randomisation ranges with the motion ones pinned to their defaults."""
    from miniworld.params import DEFAULT_PARAMS
    p = DEFAULT_PARAMS.copy()
    p.set("forward_step", FORWARD_STEP, FORWARD_STEP, FORWARD_STEP)
    p.set("forward_drift", 0.0, 0.0, 0.0)
    p.set("turn_step", TURN_STEP, TURN_STEP, TURN_STEP)
    return p


@lru_cache(maxsize=16)
def _make(env_id: str, kwargs: tuple, resolution: int):
    import gymnasium as gym
    load_miniworld()
    return gym.make(env_id, obs_width=resolution, obs_height=resolution,
                    window_width=resolution, window_height=resolution, domain_rand=True,
                    params=_nav_params(), disable_env_checker=True, **dict(kwargs))


def open_task(task: MiniWorldTask, resolution: int):
    """(Gymnasium env, first frame [R, R, 3] uint8) of ``task``, freshly reset to its layout.

    One env object per (variant, resolution) is kept per process and re-reset: MiniWorld's
    ``reset`` rebuilds the world from the seed (same frames whatever was reset before; tested).
    """
    env_id, kwargs = VARIANTS[task.variant]
    env = _make(env_id, tuple(sorted(kwargs.items())), int(resolution))
    obs, _ = env.reset(seed=task.layout_seed)
    env.unwrapped.max_episode_steps = 2**62  # no step limit: goals are the generator's
    return env, obs


def pose(env) -> np.ndarray:
    """float64 [3]: (x, z, heading) of the agent."""
    a = env.unwrapped.agent
    return np.array([a.pos[0], a.pos[2], a.dir], dtype=np.float64)


def place_agent(env, x: float, z: float, heading: float) -> np.ndarray | None:
    """Put the agent at (x, z, heading) if it fits there (inside a room, no wall or object
    overlap); returns the new frame, or None (the agent is not moved) if it does not fit."""
    u = env.unwrapped
    p = np.array([x, 0.0, z])
    if not any(r.point_inside(p) for r in u.rooms) or u.intersect(u.agent, p, u.agent.radius):
        return None
    u.agent.pos, u.agent.dir = p, float(heading)
    return u.render_obs()
