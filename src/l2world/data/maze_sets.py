"""The maze sets by name: the paper's and CPU presets, sets of one's own design, their eval sets.

A set's environments come from an *env stream*: env ``e`` of stream ``source`` is
``sample_task(seed=task_seed(seed, source, e))`` on grids of ``maze_size`` cells. A preset's
stream is its own name (``eval-seen-<set>`` reuses ``<set>``'s). Custom sets of one maze size
share one stream, ``custom-n<N>``: a custom set of E envs holds its first E envs, whatever its
trajectory length or frame count, so its ``eval-seen`` set can always be made, and custom sets
of one maze size are nested (4 envs are the first 4 of 100). Unseen sets are checked, by task
id, against every training preset of their family and the first
``max(CUSTOM_ENVS_CHECKED, E)`` envs of the custom stream of their maze size.
Names (grammar in docs/maze-datasets.md)::

    custom-e<E>-n<N>-l<L>-f<F>           training: E envs, N x N grids, L-step trajectories, F frames
    eval-seen-custom-e<E>-n<N>-l<L>      16 trajectories over the first min(E, 16) of its envs
    eval-unseen-custom-e<E>-n<N>-l<L>    16 new N x N envs, one L-step trajectory each
    eval-homogeneous-custom-e<E>-n<N>-l<L>
                                         4 new homogeneous N x N envs (everything but the
                                         topology fixed), 3 L-step trajectories each: the
                                         memory map's set (paper appendix C)

Homogeneous envs come from streams named ``homog-...``: `make_task` samples them with
``MazeSamplerConfig(homogeneous=True)`` (range midpoints, wall texture 0, ground 1, ceiling 2).
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from l2world.data.format import DatasetError
from l2world.envs.maze.task import MazeSamplerConfig, MazeTask, sample_task

MAZE_SIZE = MazeSamplerConfig().n  # the paper sampler's grid side (15)
CUSTOM_ENVS_CHECKED = 1024  # custom-stream envs every unseen set is checked against, at least
CUSTOM_EVAL = 16  # trajectories of a custom set's eval sets (as the cpu presets')
HOMOGENEOUS = (4, 3)  # envs, trajectories per env of an eval-homogeneous set (the paper's 4 x 3)
HOMOGENEOUS_STREAM = "homog-"  # env streams sampled homogeneous


@dataclass(frozen=True)
class MazeSetSpec:
    name: str
    n_envs: int
    traj_len: int  # T at scale 1
    traj_per_env: int  # at scale 1
    split: str  # "train" or "eval"
    resolution: int  # image side
    family: str  # "paper", "cpu" or "custom": whose training presets an eval set is checked against
    env_set: str = ""  # env stream ("" = its own name); eval-seen sets use its first n_envs
    unseen: bool = False  # eval set whose envs must share no task id with any training set
    maze_size: int = MAZE_SIZE  # grid side N of every env (odd, >= 5)
    custom_envs: int = 0  # eval sets of a custom set: its E (custom envs checked, at least)

    @property
    def env_source(self) -> str:
        return self.env_set or self.name

    def sizes(self, scale: float) -> tuple[int, int]:
        """(trajectories per env, T) at `scale`; below one trajectory per env, T shrinks."""
        per_env = self.traj_per_env * scale
        if per_env >= 1:
            return round(per_env), self.traj_len
        return 1, max(2, round(self.traj_len * per_env))


def _presets() -> dict[str, MazeSetSpec]:
    # paper: 32K or 128 envs x (10K-step or 100-step trajectories), 320M frames each.
    # here (cpu): 100 or 4 envs x (1000- or 100-step trajectories), 100K frames each, 32x32.
    train = [
        MazeSetSpec("maze-32k-l", 32_000, 10_000, 1, "train", 128, "paper"),
        MazeSetSpec("maze-32k-s", 32_000, 100, 100, "train", 128, "paper"),
        MazeSetSpec("maze-128-l", 128, 10_000, 250, "train", 128, "paper"),
        MazeSetSpec("maze-128-s", 128, 100, 25_000, "train", 128, "paper"),
        MazeSetSpec("cpu-many-l", 100, 1000, 1, "train", 32, "cpu"),
        MazeSetSpec("cpu-many-s", 100, 100, 10, "train", 32, "cpu"),
        MazeSetSpec("cpu-few-l", 4, 1000, 25, "train", 32, "cpu"),
        MazeSetSpec("cpu-few-s", 4, 100, 250, "train", 32, "cpu"),
    ]
    evals = []
    for s in train:
        n_eval = 256 if s.family == "paper" else 16  # trajectories
        n = min(s.n_envs, n_eval)
        evals.append(replace(s, name=f"eval-seen-{s.name}", n_envs=n, traj_per_env=n_eval // n,
                             split="eval", env_set=s.name))
    evals += [MazeSetSpec("eval-unseen", 256, 10_000, 1, "eval", 128, "paper", unseen=True),
              MazeSetSpec("cpu-eval-unseen", 16, 1000, 1, "eval", 32, "cpu", unseen=True)]
    return {s.name: s for s in train + evals}


SETS: dict[str, MazeSetSpec] = _presets()

_CUSTOM = re.compile(r"^custom-e(\d+)-n(\d+)-l(\d+)-f(\d+)$")
_CUSTOM_EVAL = re.compile(r"^eval-(seen|unseen|homogeneous)-custom-e(\d+)-n(\d+)-l(\d+)$")


def _check_sizes(n_envs: int, maze_size: int, traj_len: int, frames: int = 1) -> None:
    for key, v, lo in (("envs", n_envs, 1), ("maze-size", maze_size, 5), ("traj-len", traj_len, 2),
                       ("frames", frames, 1)):
        if v < lo:
            raise DatasetError(f"--{key} must be >= {lo}, got {v}")
    if maze_size % 2 == 0 or maze_size > 101:
        raise DatasetError(f"--maze-size must be odd and in [5, 101], got {maze_size}")


def custom_name(n_envs: int, traj_len: int, frames: int, maze_size: int = MAZE_SIZE) -> str:
    """The name of a set of one's own design: its sizes, so the name alone rebuilds it."""
    _check_sizes(n_envs, maze_size, traj_len, frames)
    return f"custom-e{n_envs}-n{maze_size}-l{traj_len}-f{frames}"


def eval_name(of: str, which: str) -> str:
    """The name of the ``which`` ("seen" | "unseen" | "homogeneous") evaluation set of training
    set ``of`` (homogeneous: custom sets only)."""
    spec = get_spec(of)
    if spec.split != "train":
        raise DatasetError(f"{of!r} is not a training set; evaluation sets are made for "
                           "training sets")
    if spec.family == "custom":
        return f"eval-{which}-custom-e{spec.n_envs}-n{spec.maze_size}-l{spec.traj_len}"
    if which == "homogeneous":
        raise DatasetError(f"{of!r}: homogeneous evaluation sets are made for custom sets "
                           "(custom-e<E>-n<N>-l<L>-f<F>)")
    if which == "seen":
        return f"eval-seen-{of}"
    return "eval-unseen" if spec.family == "paper" else "cpu-eval-unseen"


def _custom_spec(name: str) -> MazeSetSpec | None:
    if m := _CUSTOM.match(name):
        n_envs, maze_size, traj_len, frames = map(int, m.groups())
        _check_sizes(n_envs, maze_size, traj_len, frames)
        per_env = max(1, frames // (n_envs * traj_len))  # at least one trajectory per env
        return MazeSetSpec(name, n_envs, traj_len, per_env, "train", 32, "custom",
                           env_set=f"custom-n{maze_size}", maze_size=maze_size)
    if m := _CUSTOM_EVAL.match(name):
        which = m.group(1)
        n_envs, maze_size, traj_len = map(int, m.groups()[1:])
        _check_sizes(n_envs, maze_size, traj_len)
        if which == "seen":
            n = min(n_envs, CUSTOM_EVAL)
            return MazeSetSpec(name, n, traj_len, CUSTOM_EVAL // n, "eval", 32, "custom",
                               env_set=f"custom-n{maze_size}", maze_size=maze_size,
                               custom_envs=n_envs)
        if which == "homogeneous":
            n, per_env = HOMOGENEOUS
            return MazeSetSpec(name, n, traj_len, per_env, "eval", 32, "custom",
                               env_set=f"{HOMOGENEOUS_STREAM}unseen-n{maze_size}", unseen=True,
                               maze_size=maze_size, custom_envs=n_envs)
        return MazeSetSpec(name, CUSTOM_EVAL, traj_len, 1, "eval", 32, "custom",
                           env_set=f"unseen-n{maze_size}", unseen=True, maze_size=maze_size,
                           custom_envs=n_envs)
    return None


def get_spec(name: str) -> MazeSetSpec:
    if name in SETS:
        return SETS[name]
    spec = _custom_spec(name)
    if spec is None:
        raise DatasetError(f"unknown maze dataset {name!r}; valid: {', '.join(SETS)}, "
                           "custom-e<E>-n<N>-l<L>-f<F> (--envs/--maze-size/--traj-len/--frames) "
                           "or eval-seen-/eval-unseen-/eval-homogeneous-custom-e<E>-n<N>-l<L>")
    return spec


def _name_key(name: str) -> int:
    return int.from_bytes(hashlib.blake2b(name.encode(), digest_size=4).digest(), "little")


def task_seed(seed: int, source: str, env: int) -> int:
    """The `sample_task` seed of env `env` of env stream `source`."""
    ss = np.random.SeedSequence(seed, spawn_key=(0, _name_key(source), env))
    return int(ss.generate_state(1)[0])


def sampler(maze_size: int = MAZE_SIZE) -> MazeSamplerConfig:
    """The paper's sampler on ``maze_size`` grids (rooms no larger than the interior)."""
    if maze_size == MAZE_SIZE:
        return MazeSamplerConfig()
    lo, hi = MazeSamplerConfig().room_size
    return MazeSamplerConfig(n=maze_size, room_size=(min(lo, maze_size - 2), min(hi, maze_size - 2)))


def make_task(seed: int, source: str, env: int, maze_size: int = MAZE_SIZE) -> MazeTask:
    cfg = sampler(maze_size)
    if source.startswith(HOMOGENEOUS_STREAM):
        cfg = replace(cfg, homogeneous=True)
    return sample_task(cfg, seed=task_seed(seed, source, env))


@lru_cache(maxsize=32)
def task_ids(seed: int, source: str, n_envs: int, maze_size: int = MAZE_SIZE) -> frozenset[str]:
    """Task ids of the first `n_envs` envs of env stream `source`."""
    return frozenset(make_task(seed, source, e, maze_size).task_id for e in range(n_envs))


def overlap_with_training_sets(spec: MazeSetSpec, seed: int, ids: list[str]) -> dict[str, int]:
    """How many of `ids` each training set it is checked against (same seed) also holds: the
    training presets of its family (custom sets: the cpu presets when N = 15) and, for eval
    sets, the first max(CUSTOM_ENVS_CHECKED, E) envs of the custom stream of its maze size."""
    family = "cpu" if spec.family == "custom" else spec.family
    ids = set(ids)
    out = {s.name: len(ids & task_ids(seed, s.env_source, s.n_envs, s.maze_size))
           for s in SETS.values()
           if s.split == "train" and s.family == family and s.maze_size == spec.maze_size}
    if spec.split == "eval":
        k = max(CUSTOM_ENVS_CHECKED, spec.custom_envs)
        stream = f"custom-n{spec.maze_size}"
        out[f"{stream}[:{k}]"] = len(ids & task_ids(seed, stream, k, spec.maze_size))
    return out
