"""The maze oracle: a shortest path on the occupancy grid, then a greedy one-step action choice.

paper / Xenoverse: shortest path on the 8-connected occupancy grid, then a greedy choice among
the discrete actions toward the next waypoint. Here: Dijkstra with cost 1 per straight move and
sqrt(2) per diagonal move, diagonals only where both cells they pass between are free (no
cutting of wall corners); each of the 17 actions is simulated one step ahead with the env's own
`step_pose`, and the action with the lowest (distance to the waypoint + heading error) wins;
an action that would touch a wall is taken only if every action would.
`OracleAgent` is the readable reference; `BatchOracle` runs the same choice for B mazes in a
compiled kernel (`motion_kernels.oracle_batch_k`, same actions), as the data generator does.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from l2world.envs.errors import EnvError
from l2world.envs.maze.dynamics import ACTIONS, DynamicsConfig, step_pose
from l2world.envs.maze.task import MazeTask

Cell = tuple[int, int]

MOVES: tuple[tuple[int, int, float], ...] = tuple(
    (dr, dc, math.sqrt(2.0) if dr and dc else 1.0)
    for dr in (-1, 0, 1)
    for dc in (-1, 0, 1)
    if dr or dc
)
"""(d_row, d_col, cost) of the 8 grid moves."""


def _moves_from(grid: np.ndarray, cell: Cell):
    """Yield (neighbour, cost) of the legal moves out of free `cell` of `grid [n, n]`."""
    n = grid.shape[0]
    r, c = cell
    for dr, dc, cost in MOVES:
        nr, nc = r + dr, c + dc
        if not (0 <= nr < n and 0 <= nc < n) or grid[nr, nc] != 0:
            continue
        if dr and dc and (grid[r + dr, c] != 0 or grid[r, c + dc] != 0):
            continue  # would cut a wall corner
        yield (nr, nc), cost


def distance_field(grid: np.ndarray, goal: Cell) -> np.ndarray:
    """float64 `[n, n]`: shortest 8-connected path cost from every cell to `goal` (inf if none).

    Moves are symmetric, so Dijkstra from the goal gives the cost *to* the goal.
    """
    grid = np.asarray(grid)
    dist = np.full(grid.shape, np.inf)
    if grid[goal] != 0:
        raise EnvError(f"goal: cell {goal} is a wall")
    dist[goal] = 0.0
    heap = [(0.0, goal)]
    while heap:
        d, cell = heapq.heappop(heap)
        if d > dist[cell]:
            continue
        for nxt, cost in _moves_from(grid, cell):
            if d + cost < dist[nxt]:
                dist[nxt] = d + cost
                heapq.heappush(heap, (d + cost, nxt))
    return dist


def path_from_field(grid: np.ndarray, dist: np.ndarray, start: Cell) -> list[Cell]:
    """Cells from `start` to the goal of `dist` (both included), descending the field."""
    if not np.isfinite(dist[start]):
        raise EnvError(f"start: cell {start} cannot reach the goal")
    path = [start]
    while dist[path[-1]] > 0:
        cell = path[-1]
        path.append(min(_moves_from(grid, cell), key=lambda m: m[1] + dist[m[0]])[0])
    return path


def shortest_path(grid: np.ndarray, start: Cell, goal: Cell) -> list[Cell]:
    """Cells of a shortest 8-connected, corner-safe path from `start` to `goal`, both included."""
    grid = np.asarray(grid)
    return path_from_field(grid, distance_field(grid, goal), start)


def path_length(path: list[Cell]) -> float:
    """Cost of a cell path: 1 per straight move, sqrt(2) per diagonal move."""
    return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path, path[1:]))


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


class OracleAgent:
    """Noise-free expert: `act(pose, target_cell) -> action` in [0, 17).

    The waypoint is the centre of the next cell on a shortest path from the agent's cell to
    the target; the cost of an action is |p' - waypoint| + heading_weight * |heading error at
    p'| (metres), plus `collision_cost` if the simulated step touched a wall.
    """

    def __init__(
        self,
        task: MazeTask,
        dynamics_config: DynamicsConfig | None = None,
        heading_weight: float = 1.0,  # metres per radian of heading error
        collision_cost: float = 100.0,  # metres; only chosen when every action collides
    ) -> None:
        self.task = task
        self.dynamics = dynamics_config or DynamicsConfig()
        self.heading_weight = float(heading_weight)
        self.collision_cost = float(collision_cost)
        self._grid = task.grid_array()
        self._fields: dict[Cell, np.ndarray] = {}

    def path(self, cell: Cell, target_cell: Cell) -> list[Cell]:
        """Shortest cell path from `cell` to `target_cell` (distance fields cached per target)."""
        target_cell = (int(target_cell[0]), int(target_cell[1]))
        if target_cell not in self._fields:
            self._fields[target_cell] = distance_field(self._grid, target_cell)
        return path_from_field(self._grid, self._fields[target_cell], cell)

    def waypoint(self, pose, target_cell: Cell) -> tuple[float, float]:
        """World (x, y) of the centre of the next cell on the path (the target's, once there)."""
        path = self.path(self.task.cell_of(pose[0], pose[1]), target_cell)
        return self.task.cell_centre(*path[min(1, len(path) - 1)])

    def act(self, pose, target_cell: Cell | None) -> int:
        """The action whose simulated one-step result best approaches the next waypoint."""
        if target_cell is None:
            return 0
        pose = tuple(float(v) for v in pose)
        wx, wy = self.waypoint(pose, target_cell)
        best, best_cost = 0, math.inf
        for a, (turn, speed) in enumerate(ACTIONS):
            if speed == 0.0:  # turning in place never moves the disc: no need to integrate
                x, y, impact = pose[0], pose[1], 0.0
                h = _wrap(pose[2] + turn * math.pi * self.dynamics.dt)
            else:
                (x, y, h), impact = step_pose(
                    self._grid, self.task.cell_size, pose, turn, speed, self.dynamics
                )
            d = math.hypot(wx - x, wy - y)
            err = abs(_wrap(math.atan2(wy - y, wx - x) - h)) if d > 1e-6 else 0.0
            cost = d + self.heading_weight * err + (self.collision_cost if impact > 0 else 0.0)
            if cost < best_cost - 1e-12:
                best, best_cost = a, cost
        return best


def behaviour_action(oracle_action: int, noise: float, rng: np.random.Generator) -> int:
    """The behaviour policy: `oracle_action`, or with probability `noise` a uniform action.

    Draw order (fixed, so that data are reproducible): one `rng.random()` every call; only if it
    is below `noise`, one `rng.integers(len(ACTIONS))` (which may equal `oracle_action`). Each
    step is independent: no temporal structure (no action repeats or correlated noise).
    paper: per-trajectory noise in [0.05, 0.95]; drawing it, U(0.05, 0.95) once per trajectory,
    is the data generator's job, not this function's.
    """
    if not 0.0 <= noise <= 1.0:
        raise EnvError(f"noise: must lie in [0, 1], got {noise}")
    if rng.random() < noise:
        return int(rng.integers(len(ACTIONS)))
    return int(oracle_action)


class BatchOracle:
    """`OracleAgent.act` for B mazes at once: `act(poses [B, 3], target_cells [B]) -> int64 [B]`.

    Fast path of `OracleAgent` (same actions, tests/envs/maze/test_motion_kernels.py): the
    waypoint choice and the 17 one-step simulations run in `motion_kernels.oracle_batch_k`.
    `grids [B, n, n]` are the tasks' grids padded with walls (`render.stack_task_arrays`);
    distance fields are computed once per (task, target) by `distance_field`.
    """

    def __init__(self, tasks, grids: np.ndarray, dynamics_config: DynamicsConfig | None = None,
                 heading_weight: float = 1.0, collision_cost: float = 100.0) -> None:
        from l2world.envs.maze.motion_kernels import oracle_batch_k
        self._kernel = oracle_batch_k
        self.tasks = list(tasks)
        self.dynamics = dynamics_config or DynamicsConfig()
        self.heading_weight = float(heading_weight)
        self.collision_cost = float(collision_cost)
        self._grids = np.ascontiguousarray(grids, dtype=np.int8)
        self._cell_size = np.array([t.cell_size for t in self.tasks], np.float64)
        self._turns = np.array([a[0] for a in ACTIONS], np.float64)
        self._speeds = np.array([a[1] for a in ACTIONS], np.float64)
        self._fields = np.full(self._grids.shape, np.inf)
        self._field_of: list[Cell | None] = [None] * len(self.tasks)
        self._cache: dict[tuple[str, Cell], np.ndarray] = {}

    def _field(self, b: int, target: Cell) -> None:
        if self._field_of[b] == target:
            return
        task = self.tasks[b]
        key = (task.task_id, target)
        if key not in self._cache:
            self._cache[key] = distance_field(task.grid_array(), target)
        m = task.n
        self._fields[b, :m, :m] = self._cache[key]
        self._field_of[b] = target

    def act(self, poses: np.ndarray, target_cells) -> np.ndarray:
        has = np.array([c is not None for c in target_cells], np.bool_)
        for b, c in enumerate(target_cells):
            if c is not None:
                self._field(b, (int(c[0]), int(c[1])))
        actions = np.zeros(len(self.tasks), np.int64)
        d = self.dynamics
        bad = self._kernel(self._grids, self._cell_size, np.ascontiguousarray(poses, np.float64),
                           self._fields, has, self._turns, self._speeds, float(d.dt),
                           int(d.substeps), float(d.radius), self.heading_weight,
                           self.collision_cost, actions)
        if bad >= 0:
            cell = self.tasks[bad].cell_of(poses[bad][0], poses[bad][1])
            raise EnvError(f"start: cell {cell} cannot reach the goal")
        return actions
