"""`MazeBatch`: B mazes (one task each) stepped together and rendered with one kernel call.

Same semantics as `Maze3DEnv` (rewards, target tour, collisions; see its docstring): the motion
is the env's `step_pose` (its compiled twin `motion_kernels.step_batch_k`), the image the env's default renderer (`render_batch`, which
`render_frames` also calls), so B batched envs equal B single `Maze3DEnv` runs given the same
tasks, start poses, tours and actions. Not a Gymnasium `VectorEnv`: no auto-reset; a finished
tour stays finished until `new_tour` (the data generator starts a fresh tour in place).

| info key       | shape  | dtype   | meaning                                                  |
|----------------|--------|---------|----------------------------------------------------------|
| `pose`         | [B, 3] | float64 | (x, y, heading) after the step                           |
| `cell`         | [B, 2] | int64   | (row, col) of the agent's cell                           |
| `target_index` | [B]    | int64   | position in the tour of the current target               |
| `target`       | [B]    | int64   | index into `task.objects` of the current target, -1 done |
| `collided`     | [B]    | bool    | the step was blocked by a wall                           |
| `impact_speed` | [B]    | float64 | largest velocity component into a wall (m/s)             |
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from l2world.envs.errors import EnvError
from l2world.envs.maze.dynamics import ACTIONS, DynamicsConfig, disc_hits_wall
from l2world.envs.maze.motion_kernels import step_batch_k
from l2world.envs.maze.render import prepare_batch, render_prepared, stack_task_arrays
from l2world.envs.maze.task import MazeSamplerConfig, MazeTask
from l2world.envs.maze.textures import make_textures

Rng = np.random.Generator | Sequence[np.random.Generator]
_TURNS = np.array([a[0] for a in ACTIONS], np.float64)
_SPEEDS = np.array([a[1] for a in ACTIONS], np.float64)


class MazeBatch:
    """B mazes: `reset(rng | seeds) -> (frames [B, H, W, 3], info)`,
    `step(actions [B]) -> (frames, reward [B], terminated [B], info)`.

    `textures` defaults to the env's (`make_textures(96, 64)`); `goal_reward` and
    `collision_penalty` as `Maze3DEnv`; `texture_filter` as `render.render_batch`; `parallel`
    as `render.render_prepared` (False: render on the calling thread).
    """

    def __init__(
        self,
        tasks: Sequence[MazeTask],
        resolution: int = 128,
        dynamics: DynamicsConfig | None = None,
        textures: np.ndarray | None = None,
        goal_reward: float = 1.0,
        collision_penalty: float = 0.1,
        texture_filter: str = "mip",
        parallel: bool = True,
    ) -> None:
        if not tasks:
            raise EnvError("tasks: need at least one MazeTask")
        if not 32 <= int(resolution) <= 512:
            raise EnvError(f"resolution: must lie in [32, 512], got {resolution}")
        self.tasks = list(tasks)
        self.B = len(self.tasks)
        self.resolution = int(resolution)
        self.dynamics = dynamics or DynamicsConfig()
        if textures is None:
            textures = make_textures(n=MazeSamplerConfig().n_textures, size=64)
        self.textures = textures
        self.goal_reward = float(goal_reward)
        self.collision_penalty = float(collision_penalty)
        for t in self.tasks:
            used = max(max(max(r) for r in t.wall_texture), t.ground_texture, t.ceiling_texture)
            if used >= len(textures):
                raise EnvError(f"task {t.task_id}: texture index {used} >= {len(textures)}")
        self._grids = [t.grid_array() for t in self.tasks]
        self._arrays = a = stack_task_arrays(self.tasks)
        self.texture_filter = texture_filter
        self.parallel = bool(parallel)
        self._render_args = prepare_batch(
            a["grids"], a["wall_tex"], a["ground"], a["ceil"], a["cell_size"], a["ceil_h"],
            a["cam_h"], a["fov"], a["obj_mask"], a["obj_rgb"], self.textures, texture_filter)
        # object cells [B][k] as tuples, and as an array [B, K, 2] for the goal test
        self._obj_cells = [[tuple(o[:2]) for o in t.objects] for t in self.tasks]
        K = max(len(c) for c in self._obj_cells)
        self._obj_arr = np.zeros((self.B, K, 2), np.int64)
        for b, c in enumerate(self._obj_cells):
            self._obj_arr[b, :len(c)] = c
        self._tour_arr = np.zeros((self.B, K), np.int64)  # self.tours as an array
        self._tour_len = np.zeros(self.B, np.int64)
        self._rows = np.arange(self.B)
        self._targets: np.ndarray | None = None  # current_targets(), until a target changes
        self.poses = np.zeros((self.B, 3))
        self.tours: list[list[int]] = [[] for _ in range(self.B)]
        self.target_index = np.zeros(self.B, np.int64)
        self._ready = False

    def _rngs(self, rng: Rng | None, seeds: Sequence[int] | None) -> list[np.random.Generator]:
        if seeds is not None:
            if len(seeds) != self.B:
                raise EnvError(f"seeds: need {self.B}, got {len(seeds)}")
            # the same generator Maze3DEnv.reset(seed=s) builds (PCG64 over SeedSequence(s))
            return [np.random.default_rng(int(s)) for s in seeds]
        if rng is None:
            rng = np.random.default_rng()
        if isinstance(rng, np.random.Generator):
            return [rng] * self.B
        if len(rng) != self.B:
            raise EnvError(f"rng: need one Generator or {self.B}, got {len(rng)}")
        return list(rng)

    def reset(
        self, rng: Rng | None = None, seeds: Sequence[int] | None = None,
        poses: np.ndarray | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Start every maze at `poses [B, 3]` (default: each task's start) with a random tour.

        Tour b is `rng_b.permutation(k_b)`, drawn in order b = 0..B-1: one shared `rng`, one
        Generator per maze, or `seeds` (then tour b equals `Maze3DEnv.reset(seed=seeds[b])`'s).
        """
        rngs = self._rngs(rng, seeds)
        poses = np.array([t.start for t in self.tasks] if poses is None else poses, np.float64)
        if poses.shape != (self.B, 3):
            raise EnvError(f"poses: must be [{self.B}, 3], got {poses.shape}")
        for b, (task, p) in enumerate(zip(self.tasks, poses)):
            if disc_hits_wall(self._grids[b], task.cell_size, p[0], p[1], self.dynamics.radius):
                raise EnvError(f"poses[{b}]: {tuple(p)} overlaps a wall")
        self.poses = poses
        self._ready = True
        self.new_tour(np.ones(self.B, bool), rngs)
        zeros = np.zeros(self.B)
        return self._render(), self._info(zeros > 0, zeros)

    def new_tour(self, mask: np.ndarray, rng: Rng) -> None:
        """Draw a fresh tour (and restart at its first target) for the mazes where `mask [B]`."""
        rngs = self._rngs(rng, None)
        for b in np.flatnonzero(mask):
            self.tours[b] = [int(i) for i in rngs[b].permutation(len(self.tasks[b].objects))]
            self._tour_arr[b, :len(self.tours[b])] = self.tours[b]
            self._tour_len[b] = len(self.tours[b])
            self.target_index[b] = 0
        self._targets = None

    def current_targets(self) -> np.ndarray:
        """int64 [B]: index into `task.objects` of each current target, -1 once a tour is done."""
        if self._targets is None:
            last = self._tour_arr.shape[1] - 1
            k = self._tour_arr[self._rows, np.minimum(self.target_index, last)]
            self._targets = np.where(self.target_index < self._tour_len, k, -1)
        return self._targets.copy()

    def target_cells(self) -> list[tuple[int, int] | None]:
        """(row, col) of each current target, None once a tour is done."""
        return [None if k < 0 else cells[k] for k, cells in zip(self.current_targets(),
                                                                 self._obj_cells)]

    def cells(self) -> np.ndarray:
        """int64 [B, 2]: (row, col) of each agent's cell, as `MazeTask.cell_of`."""
        cs = self._arrays["cell_size"][:, None]
        return np.floor(self.poses[:, [1, 0]] / cs).astype(np.int64)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Apply `actions [B]` (ints in [0, 17)); reward/termination as `Maze3DEnv.step`."""
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape != (self.B,) or actions.dtype.kind not in "iu" or (
                (actions < 0) | (actions >= len(ACTIONS))).any():
            raise EnvError(f"actions: must be {self.B} ints in [0, {len(ACTIONS)}), "
                             f"got {actions!r}")
        impact = np.zeros(self.B)
        d = self.dynamics
        # compiled `step_pose` over the batch (bit-identical, tests/envs/maze/test_motion_kernels.py)
        step_batch_k(self._arrays["grids"], self._arrays["cell_size"], self.poses,
                     _TURNS[actions], _SPEEDS[actions], float(d.dt), int(d.substeps),
                     float(d.radius), impact)
        reward = -self.collision_penalty * impact
        k, cells = self.current_targets(), self.cells()
        hit = (k >= 0) & (cells == self._obj_arr[self._rows, np.maximum(k, 0)]).all(1)
        if hit.any():
            reward[hit] += self.goal_reward
            self.target_index[hit] += 1
            self._targets = None
        terminated = self.target_index >= self._tour_len
        return self._render(), reward, terminated, self._info(impact > 0, impact, cells)

    def _render(self) -> np.ndarray:
        return render_prepared(self._render_args, self.poses, self.resolution, self.resolution,
                               parallel=self.parallel)

    def _info(self, collided: np.ndarray, impact: np.ndarray,
              cells: np.ndarray | None = None) -> dict[str, np.ndarray]:
        return {
            "pose": self.poses.copy(),
            "cell": self.cells() if cells is None else cells,
            "target_index": self.target_index.copy(),
            "target": self.current_targets(),
            "collided": np.asarray(collided, bool),
            "impact_speed": np.asarray(impact, np.float64),
        }
