"""Maze agent dynamics: a differential-drive disc that slides along wall cells.

paper: 17 discrete actions, collisions penalised in proportion to speed; Xenoverse ships a
16-action table and a soft push-back. Here: the table below (Xenoverse's 16 plus "stop"), and a
hard constraint -- the disc never overlaps a wall cell, so the agent never enters one.
This file is the readable reference; `motion_kernels.py` holds its compiled, batched twin
(bit-identical, tests/envs/maze/test_motion_kernels.py), which `MazeBatch` and the data
generator use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from l2world.envs.errors import EnvError

ACTIONS: tuple[tuple[float, float], ...] = (
    (0.0, 0.0),  # 0 stop
    (-0.05, 0.0), (0.05, 0.0),  # 1, 2 turn in place, slowest
    (-0.1, 0.0), (0.1, 0.0),  # 3, 4
    (-0.2, 0.0), (0.2, 0.0),  # 5, 6
    (-0.3, 0.0), (0.3, 0.0),  # 7, 8
    (-0.5, 0.0), (0.5, 0.0),  # 9, 10 turn in place, fastest
    (0.0, 0.5),  # 11 walk slowly
    (0.0, 1.0),  # 12 walk
    (-0.05, 1.0), (0.05, 1.0),  # 13, 14 walk while turning a little
    (-0.1, 1.0), (0.1, 1.0),  # 15, 16 walk while turning more
)  # fmt: skip
"""(turn rate in units of pi rad/s, positive = towards +y; forward speed in m/s) per action."""


@dataclass(frozen=True)
class DynamicsConfig:
    """Physics constants of the maze agent."""

    dt: float = 1.0  # seconds per action (as Xenoverse)
    substeps: int = 25  # integration steps per action; 4 cm per sub-step at 1 m/s
    radius: float = 0.2  # agent disc radius, metres (Xenoverse's push-back distance)
    wheel_base: float = 0.4  # distance between the two wheels, metres (only for wheel speeds)

    def __post_init__(self) -> None:
        if not (self.dt > 0 and self.substeps >= 1 and self.radius > 0 and self.wheel_base > 0):
            raise EnvError(f"dt, substeps, radius and wheel_base must be > 0, got {self}")


def wheel_speeds(turn: float, speed: float, wheel_base: float) -> tuple[float, float]:
    """(left, right) wheel speeds in m/s of action (turn [pi rad/s], speed [m/s])."""
    omega = turn * math.pi
    return speed - omega * wheel_base / 2, speed + omega * wheel_base / 2


def disc_hits_wall(grid: np.ndarray, cell_size: float, x: float, y: float, radius: float) -> bool:
    """Whether the disc of `radius` at (x, y) overlaps any wall cell of `grid [n, n]`."""
    n = grid.shape[0]
    c0, c1 = math.floor((x - radius) / cell_size), math.floor((x + radius) / cell_size)
    r0, r1 = math.floor((y - radius) / cell_size), math.floor((y + radius) / cell_size)
    for r in range(r0, r1 + 1):
        for c in range(c0, c1 + 1):
            if 0 <= r < n and 0 <= c < n and grid[r, c] == 0:
                continue
            # Nearest point of the cell's square to the disc centre.
            nx = min(max(x, c * cell_size), (c + 1) * cell_size)
            ny = min(max(y, r * cell_size), (r + 1) * cell_size)
            dx, dy = nx - x, ny - y
            # d * d, not d ** 2: CPython's ** calls libm pow(), which differs from the product
            # in the last bit for ~1 in 1000 values, and the compiled kernel multiplies
            if dx * dx + dy * dy < radius * radius:
                return True
    return False


def step_pose(
    grid: np.ndarray,
    cell_size: float,
    pose: tuple[float, float, float],
    turn: float,
    speed: float,
    cfg: DynamicsConfig,
) -> tuple[tuple[float, float, float], float]:
    """Integrate one action; returns the new pose (x, y, heading) and the impact speed.

    Differential drive (equivalently a unicycle): heading' = turn * pi, (x, y)' = speed *
    (cos, sin)(heading), integrated with the midpoint heading of each sub-step. A sub-step whose
    x (or y) displacement would overlap a wall is dropped on that axis only, so the agent slides
    along walls and stops short of them by at most one sub-step. The impact speed is the largest
    velocity component into a wall over the sub-steps (0.0 if none was blocked).
    """
    x, y, heading = pose
    h = cfg.dt / cfg.substeps
    omega = turn * math.pi
    impact = 0.0
    for _ in range(cfg.substeps):
        mid = heading + 0.5 * omega * h
        vx, vy = speed * math.cos(mid), speed * math.sin(mid)
        heading += omega * h
        if not disc_hits_wall(grid, cell_size, x + vx * h, y, cfg.radius):
            x += vx * h
        else:
            impact = max(impact, abs(vx))
        if not disc_hits_wall(grid, cell_size, x, y + vy * h, cfg.radius):
            y += vy * h
        else:
            impact = max(impact, abs(vy))
    heading = (heading + math.pi) % (2 * math.pi) - math.pi
    return (x, y, heading), impact
