"""Maze datasets: the noisy-oracle rollout and the generation of a set (names: `data.maze_sets`).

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

from dataclasses import asdict
from functools import partial
from pathlib import Path

import numpy as np

from l2world.data.format import FORMAT, SCHEMA_VERSION, DatasetError
from l2world.data.maze_sets import (MAZE_SIZE, SETS, MazeSetSpec, _name_key, custom_name,
                                    eval_name, get_spec, make_task, overlap_with_training_sets)
from l2world.data.frame_store import DEFAULT_CHUNK, encode_keys, parse_store, store_name
from l2world.data.parts import parse_part, part_range
from l2world.data.pool import shard_ranges
from l2world.data.spec import TASK_ENV_TABLE, maze_spec
from l2world.data.writer import DatasetWriter
from l2world.envs.maze.oracle import BatchOracle, behaviour_action
from l2world.envs.maze.task import MazeTask, free_cells
from l2world.envs.maze.textures import TEXTURE_FILTERS
from l2world.envs.maze.vector import MazeBatch

__all__ = ["SETS", "MazeSetSpec", "custom_name", "eval_name", "generate_maze", "get_spec",
           "make_task", "rollout"]

NOISE_RANGE = (0.05, 0.95)
SHARD_FRAMES = 8192  # frames per shard (at least one trajectory): 25 MB at 32x32


def _start_pose(task: MazeTask, rng: np.random.Generator) -> tuple[float, float, float]:
    objects = {o[:2] for o in task.objects}
    cells = [c for c in free_cells(task.grid_array()) if c not in objects]
    x, y = task.cell_centre(*cells[int(rng.integers(len(cells)))])
    return x, y, float(rng.uniform(-np.pi, np.pi))


def rollout(tasks: list[MazeTask], rngs: list[np.random.Generator], traj_len: int,
            resolution: int, texture_filter: str = "mip") -> dict[str, np.ndarray]:
    """One trajectory per task with the noisy oracle; arrays [N, T, ...] (schema in the docs)."""
    n = len(tasks)
    noise = np.array([r.uniform(*NOISE_RANGE) for r in rngs])
    starts = np.array([_start_pose(t, r) for t, r in zip(tasks, rngs)])
    # One render thread: the pool's processes are the parallelism, numba's threads on a batch
    # of 8 small frames mostly wait for each other (10-50x slower on a loaded 2-core CPU), and
    # the serial kernel skips loading the threading layer (~0.5 s per process).
    batch = MazeBatch(tasks, resolution=resolution, texture_filter=texture_filter,
                      parallel=False)
    frames, info = batch.reset(rng=rngs, poses=starts)
    oracle = BatchOracle(tasks, batch._arrays["grids"], batch.dynamics)  # = OracleAgent per task
    out = {
        "frames": np.empty((n, traj_len, resolution, resolution, 3), np.uint8),
        "action": np.empty((n, traj_len), np.uint8),
        "reward": np.empty((n, traj_len), np.float32),
        "pose": np.empty((n, traj_len, 3), np.float64),  # exact: frames re-render bit for bit
        "target": np.empty((n, traj_len), np.int16),
        "collided": np.empty((n, traj_len), bool),
    }
    for t in range(traj_len):
        out["frames"][:, t] = frames
        out["pose"][:, t] = batch.poses
        out["target"][:, t] = batch.current_targets()
        expert = oracle.act(batch.poses, batch.target_cells())
        action = np.array([behaviour_action(a, e, r) for a, e, r in zip(expert, noise, rngs)])
        frames, reward, terminated, info = batch.step(action)
        out["action"][:, t] = action
        out["reward"][:, t] = reward
        out["collided"][:, t] = info["collided"]
        if terminated.any():
            batch.new_tour(terminated, rngs)
    out["noise"] = noise.astype(np.float32)
    return out


def trajectory_rng(spec: MazeSetSpec, seed: int, i: int) -> np.random.Generator:
    """The generator of trajectory ``i`` of the set: all its randomness, whatever the shard."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1, _name_key(spec.name),
                                                                         i)))


def generate_shard(name: str, seed: int, scale: float, resolution: int, texture_filter: str,
                   start: int, stop: int, frame_store: str | None = None
                   ) -> dict[str, np.ndarray]:
    """Trajectories [start, stop) of set ``name``; trajectory i depends only on (set, seed,
    scale, resolution, texture_filter, i). ``frame_store``: frames stored raw (None) or
    compressed (``data.frame_store``)."""
    spec = get_spec(name)
    _, traj_len = spec.sizes(scale)
    env_index = np.arange(start, stop) % spec.n_envs
    tasks = [make_task(seed, spec.env_source, int(e), spec.maze_size) for e in env_index]
    rngs = [trajectory_rng(spec, seed, i) for i in range(start, stop)]
    data = rollout(tasks, rngs, traj_len, resolution, texture_filter)
    data["env_index"] = env_index.astype(np.int32)
    data["task_id"] = np.array([t.task_id for t in tasks], dtype="<U16")
    return encode_keys(data, parse_store(frame_store))


def describe(spec: MazeSetSpec, seed: int, scale: float, resolution: int) -> dict:
    per_env, traj_len = spec.sizes(scale)
    n_traj = per_env * spec.n_envs
    return {"spec": asdict(spec), "seed": seed, "scale": scale, "resolution": resolution,
            "traj_len": traj_len, "n_envs": spec.n_envs, "traj_per_env": per_env,
            "n_trajectories": n_traj, "n_frames": n_traj * traj_len,
            "maze_size": spec.maze_size, "noise_range": list(NOISE_RANGE)}


def write_tasks(w: DatasetWriter, spec: MazeSetSpec, seed: int) -> dict:
    """Write the set's tasks.json; returns the manifest's facts: the table's file and the env
    overlap with the training sets (refused for an unseen set that overlaps). Shared by every
    view of the maze sets."""
    tasks = [make_task(seed, spec.env_source, e, spec.maze_size) for e in range(spec.n_envs)]
    w.write_env_table({"env_set": spec.env_source, "tasks": [
        {"index": e, **t.to_dict()} for e, t in enumerate(tasks)]})
    overlap = overlap_with_training_sets(spec, seed, [t.task_id for t in tasks])
    if spec.unseen and any(overlap.values()):
        raise DatasetError(f"{spec.name}: environments overlap a training set: {overlap}")
    return {"tasks_file": w.envs.file, "env_overlap_with_training_sets": overlap}


def shard_count(name: str, scale: float = 1.0, shard_frames: int = SHARD_FRAMES) -> int:
    """How many shards one run of set `name` writes: what `--part I/N` splits."""
    spec = get_spec(name)
    per_env, traj_len = spec.sizes(scale)
    return len(shard_ranges(per_env * spec.n_envs, max(1, shard_frames // traj_len)))


def generate_maze(name: str, out: str | Path, scale: float = 1.0, seed: int = 0,
                  workers: int = 1, resolution: int | None = None, progress: bool = True,
                  shard_frames: int = SHARD_FRAMES, texture_filter: str = "mip",
                  part: tuple[int, int] | None = None, frame_store: str = "raw") -> Path:
    """Generate the named maze set into `out` (resumable, same bytes for any `workers` or
    shard size). `texture_filter`: the renderer's ("mip" or "nearest", recorded in the
    request, so a set is never resumed in the other mode). `part` (I, N): write only part I of
    N, to be joined by `data.parts.join_parts` into the bytes of a single run. `frame_store`:
    "raw" (.npy) or "zstd[-LEVEL]" (compressed chunks along time, `data.frame_store`)."""
    spec = get_spec(name)
    if not (scale > 0 and np.isfinite(scale)):
        raise DatasetError(f"--scale must be a positive number, got {scale}")
    if workers < 1:
        raise DatasetError(f"--workers must be >= 1, got {workers}")
    if texture_filter not in TEXTURE_FILTERS:
        raise DatasetError(f"--texture-filter must be one of {', '.join(TEXTURE_FILTERS)}, "
                           f"got {texture_filter!r}")
    resolution = int(resolution or spec.resolution)
    if not 32 <= resolution <= 512:
        raise DatasetError(f"--resolution must lie in [32, 512], got {resolution}")
    info = describe(spec, seed, scale, resolution)
    info["texture_filter"] = texture_filter
    shard_traj = max(1, shard_frames // info["traj_len"])
    mine = None if part is None else part_range(shard_count(name, scale, shard_frames), part)
    request = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "kind": "maze", "name": name,
               "seed": seed, "scale": scale, "resolution": resolution, "shard_traj": shard_traj,
               "env_set": spec.env_source, "maze_size": spec.maze_size}
    if texture_filter != "nearest":  # absent = nearest: sets from before the option resume
        request["texture_filter"] = texture_filter
    store = parse_store(frame_store)
    if store is not None:  # absent = raw: raw sets keep their bytes and resume as before
        request["frame_store"] = info["frame_store"] = store_name(store)
        request["frame_chunk"] = info["frame_chunk"] = DEFAULT_CHUNK
    w = DatasetWriter(out, request, "maze", name, spec.split, TASK_ENV_TABLE, part, mine)
    if w.begin():
        return w.root

    facts = write_tasks(w, spec, seed)

    make = generate_shard if store is None else partial(generate_shard,
                                                        frame_store=store_name(store))
    w.write_shards(make, (name, seed, scale, resolution, texture_filter),
                   info["n_trajectories"], shard_traj, info["traj_len"], workers, progress,
                   desc=f"generate {name}", unit="frame")
    return w.finish(info, maze_spec(resolution), facts)


def maze_name_from_args(args) -> str:
    """The set `l2world generate maze` asks for: --dataset NAME, the sizes of a custom set
    (--envs, --traj-len, --frames, optional --maze-size), or --eval-seen-of / --eval-unseen-of
    a training set's name."""
    sizes = (args.envs, args.traj_len, args.frames)
    maze_size = getattr(args, "maze_size", None)
    evals = [(w, n) for w in ("seen", "unseen", "homogeneous")
             if (n := getattr(args, f"eval_{w}_of", None))]
    given = [bool(args.dataset), any(v is not None for v in sizes) or maze_size is not None,
             bool(evals)]
    if sum(given) != 1 or len(evals) > 1:
        raise DatasetError("give exactly one of: --dataset NAME; --envs, --traj-len, --frames "
                           "(and optionally --maze-size); --eval-seen-of NAME; "
                           "--eval-unseen-of NAME; --eval-homogeneous-of NAME")
    if evals:
        which, of = evals[0]
        return eval_name(of, which)
    if given[1]:
        if None in sizes:
            raise DatasetError("a custom set needs all of --envs, --traj-len, --frames")
        return custom_name(*sizes, maze_size=maze_size or MAZE_SIZE)
    return args.dataset


def generate_maze_from_args(args) -> Path:
    """`l2world generate maze`: args has dataset, out, scale, seed, workers, resolution,
    no_progress, the custom-set flags and optionally texture_filter and part ("I/N")."""
    if getattr(args, "behaviour", None) not in (None, "tour"):
        raise DatasetError(f"--behaviour {args.behaviour!r}: first-person sets follow the tour "
                           "oracle only (goto: --view topdown or topdown-raw)")
    return generate_maze(maze_name_from_args(args), args.out, scale=args.scale, seed=args.seed,
                         workers=args.workers, resolution=args.resolution,
                         progress=not args.no_progress,
                         texture_filter=getattr(args, "texture_filter", "mip"),
                         part=parse_part(getattr(args, "part", None)),
                         frame_store=getattr(args, "frame_store", None) or "raw")
