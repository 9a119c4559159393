"""The paper's maze datasets (many vs few environments, long vs short trajectories), by name.

Behaviour: per trajectory a noise level eps ~ U[0.05, 0.95]; each step the noise-free oracle's
action (`envs.maze.oracle`) is replaced by a uniform one with probability eps
(`behaviour_action`). Each trajectory starts at a random free, object-free cell with a random
heading and follows a random tour of the maze's objects; a finished tour is followed at once
by a fresh one from where the agent stands (no teleport), so a trajectory never ends early.
Trajectory `i` belongs to env `i % n_envs`; all its randomness comes from its own generator
(seed, set, i), so shards and worker counts never change the bytes.
On-disk format: `data.format`; layout and schema: docs/maze-datasets.md.
"""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import re
import time
from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np
from tqdm import tqdm

from l2world import __version__
from l2world.data.format import (
    FORMAT,
    SCHEMA_VERSION,
    DatasetError,
    begin_dataset,
    finished_shard,
    write_json_atomic,
    write_shard,
)
from l2world.envs.maze.oracle import OracleAgent, behaviour_action
from l2world.envs.maze.task import MazeTask, free_cells, sample_task
from l2world.envs.maze.vector import MazeBatch

NOISE_RANGE = (0.05, 0.95)
SHARD_FRAMES = 8192  # frames per shard (at least one trajectory): 25 MB at 32x32


@dataclass(frozen=True)
class MazeSetSpec:
    name: str
    n_envs: int
    traj_len: int  # T at scale 1
    traj_per_env: int  # at scale 1
    split: str  # "train" or "eval"
    resolution: int  # image side
    family: str  # "paper" or "cpu": whose training sets an unseen set is checked against
    env_set: str = ""  # whose envs these are ("" = its own); eval-seen sets use the first n_envs
    unseen: bool = False  # eval set whose envs must share no task id with any training set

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


# A set of one's own design (`generate maze --envs E --traj-len L --frames F`) is named by its
# sizes, so that the name alone describes it (workers and resumed runs rebuild it from the name).
_CUSTOM = re.compile(r"^custom-e(\d+)-l(\d+)-f(\d+)$")


def custom_name(n_envs: int, traj_len: int, frames: int) -> str:
    for key, v, lo in (("envs", n_envs, 1), ("traj_len", traj_len, 2), ("frames", frames, 1)):
        if v < lo:
            raise ValueError(f"--{key.replace('_', '-')} must be >= {lo}, got {v}")
    return f"custom-e{n_envs}-l{traj_len}-f{frames}"


def get_spec(name: str) -> MazeSetSpec:
    if name in SETS:
        return SETS[name]
    m = _CUSTOM.match(name)
    if m:
        n_envs, traj_len, frames = map(int, m.groups())
        per_env = max(1, frames // (n_envs * traj_len))  # at least one trajectory per env
        return MazeSetSpec(name, n_envs, traj_len, per_env, "train", 32, "custom")
    raise ValueError(f"unknown maze dataset {name!r}; valid: {', '.join(SETS)}, or "
                     "--envs/--traj-len/--frames for a custom set")


def _name_key(name: str) -> int:
    return int.from_bytes(hashlib.blake2b(name.encode(), digest_size=4).digest(), "little")


def task_seed(seed: int, source: str, env: int) -> int:
    """The `sample_task` seed of env `env` of env set `source`."""
    ss = np.random.SeedSequence(seed, spawn_key=(0, _name_key(source), env))
    return int(ss.generate_state(1)[0])


def make_task(seed: int, source: str, env: int) -> MazeTask:
    return sample_task(seed=task_seed(seed, source, env))


@lru_cache(maxsize=16)
def task_ids(seed: int, source: str) -> frozenset[str]:
    """Task ids of every env of env set `source` (a training or unseen set)."""
    return frozenset(make_task(seed, source, e).task_id for e in range(get_spec(source).n_envs))


def overlap_with_training_sets(spec: MazeSetSpec, seed: int, ids: list[str]) -> dict[str, int]:
    """How many of `ids` each training set of the same family (same seed) also holds."""
    return {s.name: len(set(ids) & task_ids(seed, s.name)) for s in SETS.values()
            if s.split == "train" and s.family == spec.family}


def _start_pose(task: MazeTask, rng: np.random.Generator) -> tuple[float, float, float]:
    objects = {o[:2] for o in task.objects}
    cells = [c for c in free_cells(task.grid_array()) if c not in objects]
    x, y = task.cell_centre(*cells[int(rng.integers(len(cells)))])
    return x, y, float(rng.uniform(-np.pi, np.pi))


def rollout(tasks: list[MazeTask], rngs: list[np.random.Generator], traj_len: int,
            resolution: int) -> dict[str, np.ndarray]:
    """One trajectory per task with the noisy oracle; arrays [N, T, ...] (schema in the docs)."""
    n = len(tasks)
    noise = np.array([r.uniform(*NOISE_RANGE) for r in rngs])
    starts = np.array([_start_pose(t, r) for t, r in zip(tasks, rngs)])
    batch = MazeBatch(tasks, resolution=resolution)
    frames, info = batch.reset(rng=rngs, poses=starts)
    oracles = [OracleAgent(t, batch.dynamics) for t in tasks]
    out = {
        "frames": np.empty((n, traj_len, resolution, resolution, 3), np.uint8),
        "action": np.empty((n, traj_len), np.uint8),
        "reward": np.empty((n, traj_len), np.float32),
        "pose": np.empty((n, traj_len, 3), np.float32),
        "target": np.empty((n, traj_len), np.int16),
        "collided": np.empty((n, traj_len), bool),
    }
    for t in range(traj_len):
        out["frames"][:, t] = frames
        out["pose"][:, t] = batch.poses
        out["target"][:, t] = batch.current_targets()
        action = np.array([behaviour_action(o.act(p, c), e, r) for o, p, c, e, r in
                           zip(oracles, batch.poses, batch.target_cells(), noise, rngs)])
        frames, reward, terminated, info = batch.step(action)
        out["action"][:, t] = action
        out["reward"][:, t] = reward
        out["collided"][:, t] = info["collided"]
        if terminated.any():
            batch.new_tour(terminated, rngs)
    out["noise"] = noise.astype(np.float32)
    return out


def generate_shard(spec: MazeSetSpec, seed: int, scale: float, resolution: int,
                   start: int, stop: int) -> dict[str, np.ndarray]:
    """Trajectories [start, stop) of the set; trajectory i depends only on (spec, seed, scale, i)."""
    _, traj_len = spec.sizes(scale)
    env_index = np.arange(start, stop) % spec.n_envs
    tasks = [make_task(seed, spec.env_source, int(e)) for e in env_index]
    rngs = [np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1, _name_key(spec.name),
                                                                          i)))
            for i in range(start, stop)]
    data = rollout(tasks, rngs, traj_len, resolution)
    data["env_index"] = env_index.astype(np.int32)
    data["task_id"] = np.array([t.task_id for t in tasks], dtype="<U16")
    return data


def describe(spec: MazeSetSpec, seed: int, scale: float, resolution: int) -> dict:
    per_env, traj_len = spec.sizes(scale)
    n_traj = per_env * spec.n_envs
    return {"spec": asdict(spec), "seed": seed, "scale": scale, "resolution": resolution,
            "traj_len": traj_len, "n_envs": spec.n_envs, "traj_per_env": per_env,
            "n_trajectories": n_traj, "n_frames": n_traj * traj_len,
            "noise_range": list(NOISE_RANGE)}


def _work(args) -> tuple[int, dict]:
    root, name, seed, scale, resolution, shard, start, stop = args
    arrays = generate_shard(get_spec(name), seed, scale, resolution, start, stop)
    return shard, write_shard(Path(root), shard, arrays)


def generate_maze(name: str, out: str | Path, scale: float = 1.0, seed: int = 0,
                  workers: int = 1, resolution: int | None = None, progress: bool = True,
                  shard_frames: int = SHARD_FRAMES) -> Path:
    """Generate the named maze set into `out` (resumable, same bytes for any `workers`)."""
    spec = get_spec(name)
    if not (scale > 0 and np.isfinite(scale)):
        raise ValueError(f"--scale must be a positive number, got {scale}")
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    resolution = int(resolution or spec.resolution)
    if not 32 <= resolution <= 512:
        raise ValueError(f"--resolution must lie in [32, 512], got {resolution}")
    root = Path(out)
    info = describe(spec, seed, scale, resolution)
    shard_traj = max(1, shard_frames // info["traj_len"])
    request = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "kind": "maze", "name": name,
               "seed": seed, "scale": scale, "resolution": resolution, "shard_traj": shard_traj}
    if begin_dataset(root, request):
        return root

    tasks = [make_task(seed, spec.env_source, e) for e in range(spec.n_envs)]
    write_json_atomic(root / "tasks.json", {"env_set": spec.env_source, "tasks": [
        {"index": e, **t.to_dict()} for e, t in enumerate(tasks)]})
    overlap = overlap_with_training_sets(spec, seed, [t.task_id for t in tasks])
    if spec.unseen and any(overlap.values()):
        raise DatasetError(f"{name}: environments overlap a training set: {overlap}")

    n = info["n_trajectories"]
    ranges = [(s, min(s + shard_traj, n)) for s in range(0, n, shard_traj)]
    entries = {k: e for k in range(len(ranges)) if (e := finished_shard(root, k)) is not None}
    todo = [(str(root), name, seed, scale, resolution, k, a, b)
            for k, (a, b) in enumerate(ranges) if k not in entries]
    t_len = info["traj_len"]
    t0 = time.perf_counter()
    bar = tqdm(total=info["n_frames"], unit="frame", unit_scale=True, desc=f"generate {name}",
               initial=sum(e["n_trajectories"] for e in entries.values()) * t_len,
               disable=not progress, dynamic_ncols=True)
    with bar:
        if workers == 1 or len(todo) <= 1:
            results = map(_work, todo)
            for k, entry in results:
                entries[k] = entry
                bar.update(entry["n_trajectories"] * t_len)
        else:
            with mp.get_context("spawn").Pool(min(workers, len(todo))) as pool:
                for k, entry in pool.imap_unordered(_work, todo):
                    entries[k] = entry
                    bar.update(entry["n_trajectories"] * t_len)
    write_json_atomic(root / "manifest.json", {
        "format": FORMAT, "schema_version": SCHEMA_VERSION, "kind": "maze", "name": name,
        "split": spec.split, "l2world_version": __version__, "config": info,
        "tasks_file": "tasks.json", "env_overlap_with_training_sets": overlap,
        "shards": [entries[k] for k in range(len(ranges))],
        "generation_seconds": round(time.perf_counter() - t0, 3), "workers": workers,
    })
    return root


def generate_maze_from_args(args) -> Path:
    """`l2world generate maze`: args has dataset, out, scale, seed, workers, resolution,
    no_progress."""
    sizes = (args.envs, args.traj_len, args.frames)
    if any(v is not None for v in sizes):
        if args.dataset or None in sizes:
            raise ValueError("give either --dataset NAME or all of --envs, --traj-len, --frames")
        name = custom_name(*sizes)
    elif args.dataset:
        name = args.dataset
    else:
        raise ValueError("give --dataset NAME or --envs, --traj-len and --frames")
    return generate_maze(name, args.out, scale=args.scale, seed=args.seed,
                         workers=args.workers, resolution=args.resolution,
                         progress=not args.no_progress)
