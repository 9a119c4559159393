"""Maze sets in the egocentric top-down view (`l2world generate maze --view topdown`).

The CPU rung of the maze experiments (`envs.maze.topdown`): the same set names, the same
environments (tasks) and the same seen/unseen checks as the first-person sets of `data.maze`;
only the view, the dynamics (grid cells, 4 headings, 3 actions) and the oracle differ.
Behaviour (``behaviour=``, BEHAVIOURS): per trajectory a noise level eps ~ U[0.05, 0.95]; each
step the noise-free grid oracle's action toward the current goal is replaced by a uniform
action with probability eps. ``tour`` (the paper's oracle, the default): the goals are the
maze's objects in a random order; a finished tour is followed at once by a fresh one from where
the agent stands. ``goto`` (Memory Maze's go-to-random-point policy): each goal is a uniformly
random free cell other than the agent's own, so routes cross, loop and return.
Trajectory `i` belongs to env `i % n_envs` and draws all its randomness from its own generator,
so shards and workers never change the bytes. Arrays per trajectory: frames [T, R, R, 3] uint8,
action [T] uint8, reward [T] float32 (1 when the step reaches the current goal), pose [T, 3]
int16 (row, col, heading) of the frame, target [T] int16 (the goal's object index, -1 for a
goal that holds none), collided [T] bool. The manifest's ``revisits`` holds
``data.revisits.revisit_stats`` of the set (docs/maze-datasets.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from l2world.data.format import FORMAT, SCHEMA_VERSION, DatasetError, open_npy
from l2world.data.maze import (NOISE_RANGE, SHARD_FRAMES, describe, maze_name_from_args,
                               trajectory_rng, write_tasks)
from l2world.data.maze_sets import get_spec, make_task
from l2world.data.revisits import OLD_LAG, revisit_stats
from l2world.data.spec import TASK_ENV_TABLE, DataSpec, maze_spec
from l2world.data.writer import DatasetWriter
from l2world.envs.maze.task import MazeSamplerConfig, MazeTask, free_cells
from l2world.envs.maze.textures import make_textures
from l2world.envs.maze.topdown import (N_ACTIONS, TopDownView, distance_field4, next_action,
                                       step_cell)

VIEWS = ("topdown", "topdown-raw")  # frames [T, R, R, 3] uint8 / one vector per cell colour
WINDOW = 8  # cells per side of the view (the default; `window=` / `--window`)
WINDOWS = range(3, 17)
RAW_MEAN, RAW_SCALE = 0.5, 0.3  # topdown-raw: obs = colour / 255 of each cell, normalised thus
TEXTURE_SIZE = 64  # the 3D renderer's texture size; cell_px must divide it
BEHAVIOUR = "tour"  # the default behaviour (module docstring)
REVISIT_T_MIN = 100  # position of the first target scored "late" (t >= 101, as the report)


def _tour(task: MazeTask, rng: np.random.Generator, cell) -> list[tuple[int, int]]:
    cells = [tuple(o[:2]) for o in task.objects] or free_cells(task.grid_array())[:1]
    return [cells[k] for k in rng.permutation(len(cells))]


def _goto(task: MazeTask, rng: np.random.Generator, cell) -> list[tuple[int, int]]:
    cells = [c for c in free_cells(task.grid_array()) if c != cell]
    return [cells[int(rng.integers(len(cells)))]]


BEHAVIOURS = {"tour": _tour, "goto": _goto}  # name -> (task, rng, agent's cell) -> next goals


def _check_behaviour(behaviour: str) -> None:
    if behaviour not in BEHAVIOURS:
        raise DatasetError(f"--behaviour {behaviour!r}: valid behaviours are "
                           f"{', '.join(BEHAVIOURS)}")


class _Agent:
    """The grid oracle of one trajectory: toward a queue of goals (``behaviour``), with noise."""

    def __init__(self, task: MazeTask, rng: np.random.Generator, behaviour: str = BEHAVIOUR):
        self.task, self.rng, self.grid = task, rng, task.grid_array()
        self.plan = BEHAVIOURS[behaviour]
        self.noise = float(rng.uniform(*NOISE_RANGE))
        self.fields: dict[tuple[int, int], np.ndarray] = {}
        objects = {tuple(o[:2]) for o in task.objects}
        starts = [c for c in free_cells(self.grid) if c not in objects]
        r, c = starts[int(rng.integers(len(starts)))]
        self.pose = np.array([r, c, int(rng.integers(4))], dtype=np.int64)
        self.tour = self.plan(task, rng, (r, c))

    @property
    def target(self) -> tuple[int, int]:
        return self.tour[0]

    def act(self) -> int:
        t = self.target
        if t not in self.fields:
            self.fields[t] = distance_field4(self.grid, t)
        a = next_action(self.fields[t], self.pose)
        if self.rng.random() < self.noise:
            a = int(self.rng.integers(N_ACTIONS))
        return a

    def arrived(self) -> bool:
        """Pop the reached goal off the queue (fresh goals when it was the last)."""
        cell = tuple(int(v) for v in self.pose[:2])
        if cell != self.target:
            return False
        self.tour.pop(0)
        if not self.tour:
            self.tour = self.plan(self.task, self.rng, cell)
        return True


def target_index(task: MazeTask, cell: tuple[int, int]) -> int:
    return next((k for k, o in enumerate(task.objects) if tuple(o[:2]) == cell), -1)


def rollout(task: MazeTask, rng: np.random.Generator, traj_len: int, cell_px: int,
            textures: np.ndarray, window: int = WINDOW,
            behaviour: str = BEHAVIOUR) -> dict[str, np.ndarray]:
    """One trajectory of the noisy grid oracle in ``task`` (arrays in the module docstring)."""
    agent = _Agent(task, rng, behaviour)
    view = TopDownView(task, textures, window, cell_px)
    poses = np.empty((traj_len, 3), np.int64)
    out = {"action": np.empty(traj_len, np.uint8), "reward": np.zeros(traj_len, np.float32),
           "target": np.empty(traj_len, np.int16), "collided": np.empty(traj_len, bool)}
    for t in range(traj_len):
        poses[t] = agent.pose
        out["target"][t] = target_index(task, agent.target)
        a = agent.act()
        new, hit = step_cell(agent.grid, agent.pose[None], np.array([a]))
        agent.pose = new[0]
        out["action"][t], out["collided"][t] = a, hit[0]
        out["reward"][t] = float(agent.arrived())
    out["frames"] = view.render(poses)
    out["pose"] = poses.astype(np.int16)
    out["noise"] = np.float32(agent.noise)
    return out


def generate_shard(name: str, seed: int, scale: float, resolution: int, view: str,
                   window: int, behaviour: str, start: int, stop: int
                   ) -> dict[str, np.ndarray]:
    spec = get_spec(name)
    _, traj_len = spec.sizes(scale)
    textures = make_textures(n=MazeSamplerConfig().n_textures, size=TEXTURE_SIZE)
    env_index = np.arange(start, stop) % spec.n_envs
    trajs = [rollout(make_task(seed, spec.env_source, int(e), spec.maze_size),
                     trajectory_rng(spec, seed, i), traj_len, resolution // window, textures,
                     window, behaviour)
             for i, e in zip(range(start, stop), env_index)]
    data = {k: np.stack([t[k] for t in trajs]) for k in trajs[0]}
    if view == "topdown-raw":  # one pixel per cell: the window's cell colours as a vector
        frames = data.pop("frames")
        data["obs"] = frames.reshape(*frames.shape[:2], -1).astype(np.float32) / 255
    data["env_index"] = env_index.astype(np.int32)
    data["task_id"] = np.array([make_task(seed, spec.env_source, int(e), spec.maze_size).task_id
                                for e in env_index], dtype="<U16")
    return data


def generate_topdown(name: str, out: str | Path, scale: float = 1.0, seed: int = 0,
                     workers: int = 1, resolution: int | None = None, progress: bool = True,
                     shard_frames: int = SHARD_FRAMES, view: str = "topdown",
                     window: int = WINDOW, behaviour: str = BEHAVIOUR) -> Path:
    """Generate the named maze set in the top-down view into `out` (resumable, same bytes for
    any `workers` or shard size). `resolution` = window x cell_px, 32 by default.
    ``view="topdown-raw"``: no frames; `obs` [T, window^2 x 3] float32 (192 for the default
    8 x 8), the colour of each cell in [0, 1] (a raw-vector set for `l2world-raw`: no VAE
    between the model and the map). `window`: cells per side of the view; a smaller window in
    a larger maze leaves more of the map to memory. `behaviour`: BEHAVIOURS (module docstring)."""
    _check_behaviour(behaviour)
    if view not in VIEWS:
        raise DatasetError(f"view {view!r}: valid top-down views are {', '.join(VIEWS)}")
    if window not in WINDOWS:
        raise DatasetError(f"--window must lie in [{WINDOWS[0]}, {WINDOWS[-1]}], got {window}")
    if view == "topdown-raw":
        resolution = window
    spec = get_spec(name)
    if not (scale > 0 and np.isfinite(scale)):
        raise DatasetError(f"--scale must be a positive number, got {scale}")
    if workers < 1:
        raise DatasetError(f"--workers must be >= 1, got {workers}")
    resolution = int(resolution or 4 * window)
    if resolution % window or TEXTURE_SIZE % (resolution // window) or resolution < window:
        raise DatasetError(f"--resolution {resolution}: the top-down view needs {window} x "
                           f"cell_px with cell_px dividing {TEXTURE_SIZE} (1, 2, 4, 8, ...)")
    info = {**describe(spec, seed, scale, resolution), "view": view, "window": window,
            "behaviour": behaviour}
    n_traj, traj_len = info["n_trajectories"], info["traj_len"]
    shard_traj = max(1, shard_frames // traj_len)
    request = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "kind": "maze", "name": name,
               "view": view, "seed": seed, "scale": scale, "resolution": resolution,
               "shard_traj": shard_traj, "env_set": spec.env_source, "maze_size": spec.maze_size}
    if window != WINDOW:  # absent = 8: sets from before the option resume
        request["window"] = window
    if behaviour != BEHAVIOUR:  # absent = tour: sets from before the option resume
        request["behaviour"] = behaviour
    w = DatasetWriter(out, request, "maze", name, spec.split, TASK_ENV_TABLE)
    if w.begin():
        return w.root
    facts = write_tasks(w, spec, seed)
    shards = w.write_shards(generate_shard, (name, seed, scale, resolution, view, window,
                                             behaviour), n_traj, shard_traj, traj_len, workers,
                            progress, desc=f"generate {name} (top-down)", unit="frame")
    revisits = set_revisits(w.root, shards, "obs" if view == "topdown-raw" else "frames")
    return w.finish(info, topdown_spec(view, resolution, window), facts, {"revisits": revisits})


def set_revisits(root: Path, shards: list[dict], key: str) -> dict:
    """The manifest's ``revisits``: ``revisit_stats`` over every trajectory of the set read from
    its shards (observations ``key``), for all targets and for targets t >= 101 (positions
    p >= REVISIT_T_MIN, as the report's late targets)."""
    n = sum(e["n_trajectories"] for e in shards)
    out: dict = {"old_lag": OLD_LAG}
    for label, t_min in (("all", 0), (f"t_ge_{REVISIT_T_MIN + 1}", REVISIT_T_MIN)):
        acc: dict[str, float] = {}
        for e in shards:  # every trajectory has as many targets: weigh shards by trajectories
            obs, action = (open_npy(root / e["name"] / f"{k}.npy", e["files"][k])
                           for k in (key, "action"))
            for tag, f in revisit_stats(obs, action, t_min).items():
                acc[tag] = acc.get(tag, 0.0) + f * e["n_trajectories"] / n
        out[label] = {tag: round(f, 6) for tag, f in acc.items()}
    return out


def topdown_spec(view: str, resolution: int, window: int = WINDOW) -> DataSpec:
    """The data spec of a top-down set of ``view`` (frames or raw cells)."""
    if view == "topdown":
        return maze_spec(resolution, n_actions=N_ACTIONS)
    d = window * window * 3
    return DataSpec("raw", "obs", (d,), "float32", N_ACTIONS, obs_mean=(RAW_MEAN,) * d,
                    obs_scale=(RAW_SCALE,) * d, extra={"references": ["copy_last"]})


def generate_topdown_from_args(args) -> Path:
    if getattr(args, "part", None):
        raise DatasetError("--part: top-down sets are generated whole (256K frames take ~30 s)")
    return generate_topdown(maze_name_from_args(args), args.out, scale=args.scale,
                            seed=args.seed, workers=args.workers, resolution=args.resolution,
                            progress=not args.no_progress, view=args.view,
                            window=getattr(args, "window", None) or WINDOW,
                            behaviour=getattr(args, "behaviour", None) or BEHAVIOUR)
