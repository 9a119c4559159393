"""MiniWorld datasets (``l2world generate miniworld``): noisy room-graph navigation in MiniWorld's
own environments, in the common sharded format (docs/miniworld.md has names and schema).

Names::

    mw-e<E>-l<L>-f<F>           training: E envs, L-step trajectories, F frames (>= 1 per env)
    eval-seen-mw-e<E>-l<L>      EVAL_TRAJ trajectories over the first min(E, EVAL_TRAJ) of its envs
    eval-unseen-mw-e<E>-l<L>    EVAL_TRAJ new envs (stream ``mw-unseen``), one trajectory each

Env ``e`` of a stream is ``MiniWorldTask(variant_of_index(e), layout_seed(seed, stream, e))``;
training sets use stream ``mw-train``, so sets of E envs are nested (4 envs are the first 4 of
100) and their seen sets can always be made. Unseen sets are checked, by task id, against the
first max(TRAIN_ENVS_CHECKED, E) envs of ``mw-train``.

Behaviour: per trajectory eps ~ U[0.05, 0.95]; each step the oracle's action
(``envs.miniworld.oracle``) is replaced by a uniform one of the 3 with probability eps (one
``rng.random()`` every step, one ``rng.integers(3)`` only then, as the maze behaviour policy).
The agent starts at a random free pose; its goal is, with probability 1/2, one of the env's boxes
(reached at MiniWorld's own ``near`` distance), else a random point 0.6 m from the walls
(reached within 0.3 m); a reached goal, or one not reached within its budget (GOAL_BUDGET: 3x
the planned path's forward steps + 60), is followed at once by a new one, so no trajectory ends
early; the goal still open at the end counts neither way. Trajectory ``i`` belongs to env ``i % E`` and
draws all its randomness from ``SeedSequence(seed, spawn_key=(1, set, i))``.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from l2world.data.format import FORMAT, SCHEMA_VERSION, DatasetError
from l2world.data.spec import TASK_ENV_TABLE, DataSpec
from l2world.data.writer import DatasetWriter
from l2world.envs.miniworld.env import (FORWARD, FORWARD_STEP, N_ACTIONS, VARIANTS, MiniWorldTask, layout_seed,
                                        name_key, open_task, place_agent, pose, variant_of_index)
from l2world.envs.miniworld.oracle import Oracle, RoomGraph, goal_radius

NOISE_RANGE = (0.05, 0.95)
# an unreached goal is given up (a failure) after 3x the forward steps of the oracle's planned
# path from where the goal was set, plus 60 (turns): the noise-free oracle needs ~1.2x
GOAL_BUDGET = (3.0, 60)
EVAL_TRAJ = 32  # trajectories of an eval set
TRAIN_ENVS_CHECKED = 1024  # training-stream envs every unseen set is checked against, at least
SHARD_FRAMES = 8192  # frames per shard (at least one trajectory): 25 MB at 32x32
RESOLUTIONS = (32, 64)  # the maze VAE presets' inputs (cpu32, cpu64)

_TRAIN = re.compile(r"^mw-e(\d+)-l(\d+)-f(\d+)$")
_EVAL = re.compile(r"^eval-(seen|unseen)-mw-e(\d+)-l(\d+)$")


@dataclass(frozen=True)
class MiniWorldSetSpec:
    name: str
    n_envs: int
    traj_len: int
    traj_per_env: int
    split: str  # "train" | "eval"
    stream: str  # env stream: "mw-train" or "mw-unseen"
    unseen: bool = False
    train_envs: int = 0  # eval sets: E of their training set


def _check(n_envs: int, traj_len: int, frames: int = 1) -> None:
    for key, v, lo in (("envs", n_envs, 1), ("traj-len", traj_len, 2), ("frames", frames, 1)):
        if v < lo:
            raise DatasetError(f"--{key} must be >= {lo}, got {v}")


def train_name(n_envs: int, traj_len: int, frames: int) -> str:
    _check(n_envs, traj_len, frames)
    return f"mw-e{n_envs}-l{traj_len}-f{frames}"


def eval_name(of: str, which: str) -> str:
    """The ``which`` ("seen" | "unseen") evaluation set of training set ``of``."""
    spec = get_spec(of)
    if spec.split != "train":
        raise DatasetError(f"{of!r} is not a miniworld training set (mw-e<E>-l<L>-f<F>)")
    return f"eval-{which}-mw-e{spec.n_envs}-l{spec.traj_len}"


def get_spec(name: str) -> MiniWorldSetSpec:
    if m := _TRAIN.match(name):
        e, length, f = map(int, m.groups())
        _check(e, length, f)
        return MiniWorldSetSpec(name, e, length, max(1, f // (e * length)), "train", "mw-train")
    if m := _EVAL.match(name):
        which, (e, length) = m.group(1), map(int, m.groups()[1:])
        _check(e, length)
        if which == "seen":
            n = min(e, EVAL_TRAJ)
            return MiniWorldSetSpec(name, n, length, EVAL_TRAJ // n, "eval", "mw-train",
                                    train_envs=e)
        return MiniWorldSetSpec(name, EVAL_TRAJ, length, 1, "eval", "mw-unseen", unseen=True,
                                train_envs=e)
    raise DatasetError(f"unknown miniworld dataset {name!r}; valid: mw-e<E>-l<L>-f<F> (--envs, "
                       "--traj-len, --frames), eval-seen-/eval-unseen-mw-e<E>-l<L>")


def make_task(seed: int, stream: str, e: int) -> MiniWorldTask:
    return MiniWorldTask(variant_of_index(e), layout_seed(seed, name_key(stream), e))


def overlap_with_training(spec: MiniWorldSetSpec, seed: int, ids: list[str]) -> dict[str, int]:
    k = max(TRAIN_ENVS_CHECKED, spec.train_envs, spec.n_envs)
    train = {make_task(seed, "mw-train", e).task_id for e in range(k)}
    return {f"mw-train[:{k}]": len(set(ids) & train)}


def _new_goal(env, graph: RoomGraph, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    from miniworld.entity import Box
    u = env.unwrapped
    boxes = [e for e in u.entities if isinstance(e, Box)]
    if boxes and rng.random() < 0.5:
        box = boxes[int(rng.integers(len(boxes)))]
        return box.pos[[0, 2]].astype(float), goal_radius(env, box)
    for _ in range(1000):
        p = graph.random_point(rng)
        if not u.intersect(u.agent, np.array([p[0], 0.0, p[1]]), u.agent.radius):
            return p, goal_radius(env)
    raise DatasetError(f"{u.spec.id}: found no free point for a goal")


def rollout(task: MiniWorldTask, rng: np.random.Generator, traj_len: int, resolution: int,
            noise: float | None = None) -> dict[str, np.ndarray]:
    """One trajectory of ``task`` with the noisy oracle; arrays [T, ...] (schema in the docs).
    ``noise``: the eps of this trajectory instead of its draw from NOISE_RANGE (0: the oracle)."""
    env, obs = open_task(task, resolution)
    graph = RoomGraph(env)
    drawn = float(rng.uniform(*NOISE_RANGE))  # drawn always: the later draws stay in place
    noise = drawn if noise is None else float(noise)
    for _ in range(1000):
        p = graph.random_point(rng, margin=0.5)
        frame = place_agent(env, p[0], p[1], rng.uniform(-math.pi, math.pi))
        if frame is not None:
            obs = frame
            break
    oracle = Oracle(graph, rng)
    goal, radius = _new_goal(env, graph, rng)
    oracle.set_goal(goal)
    budget = _budget(oracle, pose(env))
    out = {"frames": np.empty((traj_len, resolution, resolution, 3), np.uint8),
           "action": np.empty(traj_len, np.uint8), "reward": np.zeros(traj_len, np.float32),
           "pose": np.empty((traj_len, 3), np.float64), "goal": np.empty((traj_len, 2), np.float32),
           "collided": np.zeros(traj_len, bool)}
    reached = failed = on_goal = 0
    for t in range(traj_len):
        here = pose(env)
        out["frames"][t], out["pose"][t], out["goal"][t] = obs, here, goal
        a = oracle.act(here)
        if rng.random() < noise:
            a = int(rng.integers(N_ACTIONS))
        oracle.record(here, a)
        obs, *_ = env.step(a)  # MiniWorld's termination and truncation are not ours
        there = pose(env)
        out["action"][t] = a
        out["collided"][t] = a == FORWARD and np.allclose(there[:2], here[:2])
        on_goal += 1
        if np.linalg.norm(there[:2] - goal) < radius:
            out["reward"][t], reached = 1.0, reached + 1
        elif on_goal >= budget:
            failed += 1
        else:
            continue
        goal, radius = _new_goal(env, graph, rng)
        oracle.set_goal(goal)
        budget, on_goal = _budget(oracle, there), 0
    out.update(noise=np.float32(noise), goals_reached=np.int32(reached),
               goals_failed=np.int32(failed))
    return out


def _budget(oracle: Oracle, here: np.ndarray) -> int:
    factor, turns = GOAL_BUDGET
    return int(math.ceil(factor * oracle.cost_to_goal(here[:2]) / FORWARD_STEP)) + turns


def trajectory_rng(name: str, seed: int, i: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1, name_key(name), i)))


def generate_shard(name: str, seed: int, resolution: int, start: int,
                   stop: int) -> dict[str, np.ndarray]:
    """Trajectories [start, stop) of set ``name``; trajectory i depends only on (set, seed,
    resolution, i)."""
    spec = get_spec(name)
    env_index = np.arange(start, stop) % spec.n_envs
    tasks = [make_task(seed, spec.stream, int(e)) for e in env_index]
    trajs = [rollout(t, trajectory_rng(name, seed, i), spec.traj_len, resolution)
             for t, i in zip(tasks, range(start, stop))]
    data = {k: np.stack([d[k] for d in trajs]) for k in trajs[0]}
    data["env_index"] = env_index.astype(np.int32)
    data["task_id"] = np.array([t.task_id for t in tasks], dtype="<U32")
    return data


def miniworld_spec(resolution: int) -> DataSpec:
    return DataSpec("image", "frames", (resolution, resolution, 3), "uint8", N_ACTIONS,
                    extra={"domain": "miniworld"})


def generate_miniworld(name: str, out: str | Path, seed: int = 0, resolution: int = 32,
                       workers: int = 1, progress: bool = True,
                       shard_frames: int = SHARD_FRAMES) -> Path:
    """Generate set ``name`` into ``out`` (resumable; same bytes for any ``workers`` or
    shard size)."""
    spec = get_spec(name)
    if resolution not in RESOLUTIONS:
        raise DatasetError(f"--resolution must be one of {RESOLUTIONS} (the maze VAE inputs), "
                           f"got {resolution}")
    if workers < 1:
        raise DatasetError(f"--workers must be >= 1, got {workers}")
    n_traj = spec.n_envs * spec.traj_per_env
    shard_traj = max(1, shard_frames // spec.traj_len)
    request = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "kind": "miniworld",
               "name": name, "seed": seed, "resolution": resolution, "shard_traj": shard_traj}
    from l2world.envs.miniworld import load_miniworld
    miniworld = load_miniworld()  # before anything is written: a missing extra leaves no trace
    w = DatasetWriter(out, request, "miniworld", name, spec.split, TASK_ENV_TABLE)
    if w.begin():
        return w.root
    tasks = [make_task(seed, spec.stream, e) for e in range(spec.n_envs)]
    w.write_env_table({"stream": spec.stream, "tasks": [
        {"index": e, **t.to_dict()} for e, t in enumerate(tasks)]})
    overlap = overlap_with_training(spec, seed, [t.task_id for t in tasks])
    if spec.unseen and any(overlap.values()):
        raise DatasetError(f"{name}: environments overlap the training stream: {overlap}")
    shards = w.write_shards(generate_shard, (name, seed, resolution), n_traj, shard_traj,
                            spec.traj_len, workers, progress, desc=f"generate {name}",
                            unit="frame")
    reached = failed = 0
    for entry in shards:
        s = w.root / entry["name"]
        reached += int(np.load(s / "goals_reached.npy").sum())
        failed += int(np.load(s / "goals_failed.npy").sum())
    config = {"spec": asdict(spec), "seed": seed, "resolution": resolution,
              "traj_len": spec.traj_len, "n_envs": spec.n_envs,
              "traj_per_env": spec.traj_per_env, "n_trajectories": n_traj,
              "n_frames": n_traj * spec.traj_len, "noise_range": list(NOISE_RANGE),
              "goal_budget": {"path_factor": GOAL_BUDGET[0], "plus_steps": GOAL_BUDGET[1]},
              "variants": {k: [v[0], v[1]] for k, v in
                                                       VARIANTS.items()},
              "miniworld_version": getattr(miniworld, "__version__", None)}
    return w.finish(config, miniworld_spec(resolution), {
        "tasks_file": w.envs.file, "env_overlap_with_training_sets": overlap,
        "behaviour": {"goals_reached": reached, "goals_failed": failed,
                      "success_rate": round(reached / max(1, reached + failed), 4)}})


def generate_miniworld_from_args(args) -> Path:
    """``l2world generate miniworld``: --envs/--traj-len/--frames, or --eval-seen-of /
    --eval-unseen-of NAME, or --dataset NAME."""
    sizes = (args.envs, args.traj_len, args.frames)
    evals = [(w, n) for w in ("seen", "unseen") if (n := getattr(args, f"eval_{w}_of", None))]
    given = [bool(args.dataset), any(v is not None for v in sizes), bool(evals)]
    if sum(given) != 1 or len(evals) > 1:
        raise DatasetError("generate miniworld: give exactly one of --envs/--traj-len/--frames; "
                           "--eval-seen-of NAME; --eval-unseen-of NAME; --dataset NAME")
    if given[1] and None in sizes:
        raise DatasetError("generate miniworld: a set needs all of --envs, --traj-len, --frames")
    name = (eval_name(evals[0][1], evals[0][0]) if evals else
            train_name(*sizes) if given[1] else args.dataset)
    return generate_miniworld(name, args.out, seed=args.seed, resolution=args.resolution or 32,
                              workers=args.workers, progress=not args.no_progress)
