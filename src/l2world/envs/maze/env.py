"""`Maze3DEnv`: the paper's procedurally generated maze (Gymnasium API).

The observation comes from a pluggable `render_fn(task, textures, poses [B, 3], resolution)
-> uint8 [B, H, W, 3]`. The default is the first-person numba ray caster
(`l2world.envs.maze.render.render_frames`); when it cannot be imported the env raises instead
of rendering something else. `render_topdown`, an egocentric top-down map of the nearby cells
in plain numpy, is used only when passed as `render_fn`.
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from l2world.envs.errors import EnvError
from l2world.envs.maze.dynamics import ACTIONS, DynamicsConfig, disc_hits_wall, step_pose
from l2world.envs.maze.task import MazeSamplerConfig, MazeTask, sample_task
from l2world.envs.maze.textures import make_textures

RenderFn = Callable[[MazeTask, np.ndarray, np.ndarray, int], np.ndarray]

VIEW_CELLS = 2.5
"""Half-width of the `render_topdown` view, in cells."""


def render_topdown(
    task: MazeTask, textures: np.ndarray, poses: np.ndarray, resolution: int
) -> np.ndarray:
    """uint8 `[B, R, R, 3]`: egocentric top-down map around each pose `[B, 3]` (x, y, heading).

    Heading points up the image; the agent sits at the centre (a white dot). Wall cells show the
    mean colour of their texture, free cells a darkened ground colour, object cells their
    colour, outside the grid is black.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    grid = task.grid_array()
    n = grid.shape[0]
    mean_tex = textures.reshape(len(textures), -1, 3).mean(axis=1)
    colour = np.zeros((n, n, 3))
    wall_tex = np.array(task.wall_texture)
    colour[grid == 1] = mean_tex[wall_tex[grid == 1]]
    colour[grid == 0] = 0.5 * mean_tex[task.ground_texture]
    for r, c, *rgb in task.objects:
        colour[r, c] = rgb
    extent = VIEW_CELLS * task.cell_size
    u = (np.arange(resolution) + 0.5) / resolution * 2 - 1  # [-1, 1], pixel centres
    fwd = -u[:, None] * extent  # image rows: forward is up
    side = u[None, :] * extent  # image cols: right is the positive-turn side
    x, y, th = (poses[:, i, None, None] for i in range(3))
    wx = x + fwd * np.cos(th) - side * np.sin(th)
    wy = y + fwd * np.sin(th) + side * np.cos(th)
    col = np.floor(wx / task.cell_size).astype(np.int64)
    row = np.floor(wy / task.cell_size).astype(np.int64)
    inside = (row >= 0) & (row < n) & (col >= 0) & (col < n)
    img = colour[np.clip(row, 0, n - 1), np.clip(col, 0, n - 1)] * inside[..., None]
    dot = (fwd**2 + side**2) < (0.1 * extent) ** 2
    img[:, dot] = 255.0
    return img.astype(np.uint8)


def default_render_fn() -> RenderFn:
    """The first-person renderer `render_frames`; ImportError, naming the cause, when numba or
    the kernels cannot be imported (pass `render_fn=render_topdown` to use the top-down map)."""
    try:
        from l2world.envs.maze.render import render_frames
    except ImportError as e:
        raise ImportError(
            f"Maze3DEnv: the first-person renderer (numba) cannot be imported: {e}. Install numba "
            "(a dependency of l2world), or pass render_fn=render_topdown for the top-down map"
        ) from e
    return render_frames


class Maze3DEnv(gym.Env):
    """Navigate a textured maze to a sequence of coloured target objects.

    ## Action Space
    `Discrete(17)`; each action is held for `dt` = 1 s. Turn rate in pi rad/s (positive turns
    towards +y), speed in m/s:

    | action | turn | speed |   | action | turn  | speed |
    |--------|------|-------|---|--------|-------|-------|
    | 0      | 0    | 0     |   | 9, 10  | -+0.5 | 0     |
    | 1, 2   | -+0.05 | 0   |   | 11     | 0     | 0.5   |
    | 3, 4   | -+0.1 | 0    |   | 12     | 0     | 1.0   |
    | 5, 6   | -+0.2 | 0    |   | 13, 14 | -+0.05 | 1.0  |
    | 7, 8   | -+0.3 | 0    |   | 15, 16 | -+0.1 | 1.0   |

    ## Observation Space
    `Box(0, 255, (resolution, resolution, 3), uint8)`: the camera image from `render_fn`.

    | index     | meaning                    |
    |-----------|----------------------------|
    | [h, w, c] | pixel row h, column w, RGB |

    ## Rewards
    `goal_reward` (1.0) on the step that ends in the current target's cell, after which the next
    target of the tour becomes current; `-collision_penalty * v` on a step where the agent was
    blocked by a wall, with v the largest velocity component into the wall (m/s).

    ## Episode End
    Terminated when every object of the tour (all objects, in a random order drawn at reset)
    has been reached. Truncated by `TimeLimit` (10000 steps for `l2world/Maze3D-v0`).

    ## Arguments
    - `task`: a `MazeTask` (or its dict); None samples a new task at every reset from the reset's
      RNG with `sampler`, so `reset(seed=s)` gives the same task and start for the same s.
    - `resolution`: image side, 32..512.
    - `render_fn`: see the module docstring; None picks `default_render_fn()`, the
      first-person renderer (ImportError if numba is missing; no silent fallback), with
      mip-filtered textures; `functools.partial(render_frames, texture_filter="nearest")`
      gives the unfiltered lookups (docs/maze-render.md#texture-filtering).
    - `sampler`: `MazeSamplerConfig` used when `task` is None.
    - `dynamics`: `DynamicsConfig` (dt, sub-steps, agent radius).
    - `goal_reward`, `collision_penalty`: reward scales.
    - `texture_size`: side of each procedural texture.

    `reset(options={"task": MazeTask, "pose": (x, y, heading)})` overrides the task or the start.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        task: MazeTask | dict | None = None,
        resolution: int = 128,
        render_fn: RenderFn | None = None,
        sampler: MazeSamplerConfig | None = None,
        dynamics: DynamicsConfig | None = None,
        goal_reward: float = 1.0,
        collision_penalty: float = 0.1,
        texture_size: int = 64,
        render_mode: str | None = None,
    ) -> None:
        if not 32 <= int(resolution) <= 512:
            raise EnvError(f"resolution: must lie in [32, 512], got {resolution}")
        if render_mode not in (None, "rgb_array"):
            raise EnvError(f"render_mode: must be None or 'rgb_array', got {render_mode!r}")
        self.fixed_task = MazeTask.from_dict(task) if isinstance(task, dict) else task
        self.resolution = int(resolution)
        self.render_fn = render_fn or default_render_fn()
        self.sampler = sampler or MazeSamplerConfig()
        self.dynamics = dynamics or DynamicsConfig()
        self.goal_reward = float(goal_reward)
        self.collision_penalty = float(collision_penalty)
        self.render_mode = render_mode
        self.textures = make_textures(n=self.sampler.n_textures, size=texture_size)
        if self.fixed_task is not None:
            self._check_textures(self.fixed_task)
        self.action_space = spaces.Discrete(len(ACTIONS))
        shape = (self.resolution, self.resolution, 3)
        self.observation_space = spaces.Box(0, 255, shape, dtype=np.uint8)
        self.task: MazeTask | None = None
        self._last_obs: np.ndarray | None = None

    def _check_textures(self, task: MazeTask) -> None:
        used = max(max(max(row) for row in task.wall_texture), task.ground_texture,
                   task.ceiling_texture)  # fmt: skip
        if used >= len(self.textures):
            raise EnvError(f"task: texture index {used} >= {len(self.textures)} textures")

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        task = options.get("task", self.fixed_task)
        if isinstance(task, dict):
            task = MazeTask.from_dict(task)
        if task is None:
            task = sample_task(self.sampler, seed=int(self.np_random.integers(2**31)))
        self._check_textures(task)
        self.task = task
        self._grid = task.grid_array()
        pose = tuple(float(v) for v in options.get("pose", task.start))
        if len(pose) != 3 or disc_hits_wall(
            self._grid, task.cell_size, pose[0], pose[1], self.dynamics.radius
        ):
            raise EnvError(f"pose: {pose} overlaps a wall or is not (x, y, heading)")
        self.pose = pose
        self.tour = [int(i) for i in self.np_random.permutation(len(task.objects))]
        self.target_index = 0
        self._last_obs = self._observe()
        return self._last_obs, self._info(collided=False, impact=0.0)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.task is None:
            raise RuntimeError("call reset() before step()")
        if isinstance(action, (bool, np.bool_)) or not self.action_space.contains(action):
            raise EnvError(f"action: must be an int in [0, {len(ACTIONS)}), got {action!r}")
        turn, speed = ACTIONS[int(action)]
        self.pose, impact = step_pose(
            self._grid, self.task.cell_size, self.pose, turn, speed, self.dynamics
        )
        reward = -self.collision_penalty * impact
        target = self.current_target()
        if target is not None and self.cell() == tuple(self.task.objects[target][:2]):
            reward += self.goal_reward
            self.target_index += 1
        terminated = self.target_index >= len(self.tour)
        self._last_obs = self._observe()
        info = self._info(collided=impact > 0, impact=impact)
        return self._last_obs, float(reward), terminated, False, info

    def render(self) -> np.ndarray | None:
        return None if self.render_mode is None else self._last_obs

    def current_target(self) -> int | None:
        """Index into `task.objects` of the current target, None once the tour is done."""
        return self.tour[self.target_index] if self.target_index < len(self.tour) else None

    def cell(self) -> tuple[int, int]:
        return self.task.cell_of(self.pose[0], self.pose[1])

    def _observe(self) -> np.ndarray:
        poses = np.array([self.pose], dtype=np.float64)
        frames = self.render_fn(self.task, self.textures, poses, self.resolution)
        return np.ascontiguousarray(frames[0], dtype=np.uint8)

    def _info(self, collided: bool, impact: float) -> dict[str, Any]:
        target = self.current_target()
        obj = self.task.objects[target] if target is not None else None
        return {
            "pose": np.array(self.pose, dtype=np.float64),
            "cell": self.cell(),
            "target_index": self.target_index,
            "target": -1 if target is None else target,
            "target_cell": None if obj is None else tuple(obj[:2]),
            "target_colour": None if obj is None else tuple(obj[2:]),
            "collided": bool(collided),
            "impact_speed": float(impact),
            "task_id": self.task.task_id,
        }

