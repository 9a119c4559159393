"""Numba kernels of the maze's motion and oracle, batched over B mazes (one pose each).

Fast paths of the pure-Python references ``dynamics.step_pose`` / ``dynamics.disc_hits_wall``
and ``oracle.OracleAgent.act`` (kept as the readable definitions); the same float operations in
the same order, so results are bit-identical (tests/envs/maze/test_motion_kernels.py).
Shapes: B mazes, grids padded to n x n with walls, 17 actions.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_MOVES = np.array([(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc], np.int64)
"""(d_row, d_col) of the 8 grid moves, in the order of ``oracle.MOVES`` (ties go to the first)."""


@njit(cache=True)
def disc_hits_wall_k(grid, cs, x, y, radius):
    """``dynamics.disc_hits_wall``."""
    n = grid.shape[0]
    c0, c1 = math.floor((x - radius) / cs), math.floor((x + radius) / cs)
    r0, r1 = math.floor((y - radius) / cs), math.floor((y + radius) / cs)
    for r in range(r0, r1 + 1):
        for c in range(c0, c1 + 1):
            if 0 <= r < n and 0 <= c < n and grid[r, c] == 0:
                continue
            nx = min(max(x, c * cs), (c + 1) * cs)
            ny = min(max(y, r * cs), (r + 1) * cs)
            dx, dy = nx - x, ny - y
            if dx * dx + dy * dy < radius * radius:
                return True
    return False


@njit(cache=True, inline="always")
def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


@njit(cache=True)
def step_pose_k(grid, cs, x, y, heading, turn, speed, dt, substeps, radius):
    """``dynamics.step_pose`` -> (x, y, heading, impact speed)."""
    h = dt / substeps
    omega = turn * math.pi
    impact = 0.0
    for _ in range(substeps):
        mid = heading + 0.5 * omega * h
        vx, vy = speed * math.cos(mid), speed * math.sin(mid)
        heading += omega * h
        if not disc_hits_wall_k(grid, cs, x + vx * h, y, radius):
            x += vx * h
        else:
            impact = max(impact, abs(vx))
        if not disc_hits_wall_k(grid, cs, x, y + vy * h, radius):
            y += vy * h
        else:
            impact = max(impact, abs(vy))
    return x, y, _wrap(heading), impact


@njit(cache=True)
def step_batch_k(grids, cell_size, poses, turns, speeds, dt, substeps, radius, impact):
    """poses [B, 3] <- one action each (turns, speeds [B]); impact [B] <- impact speeds."""
    for b in range(poses.shape[0]):
        x, y, h, imp = step_pose_k(grids[b], cell_size[b], poses[b, 0], poses[b, 1], poses[b, 2],
                                   turns[b], speeds[b], dt, substeps, radius)
        poses[b, 0], poses[b, 1], poses[b, 2], impact[b] = x, y, h, imp


@njit(cache=True)
def next_cell_k(grid, dist, r, c):
    """The second cell of ``oracle.path_from_field`` from (r, c) (itself at the goal); (-1, -1)
    if (r, c) cannot reach the goal."""
    if not np.isfinite(dist[r, c]):
        return -1, -1
    if dist[r, c] <= 0:
        return r, c
    n = grid.shape[0]
    best_r, best_c, best = -1, -1, np.inf
    for k in range(8):
        dr, dc = _MOVES[k, 0], _MOVES[k, 1]
        nr, nc = r + dr, c + dc
        if not (0 <= nr < n and 0 <= nc < n) or grid[nr, nc] != 0:
            continue
        if dr != 0 and dc != 0 and (grid[r + dr, c] != 0 or grid[r, c + dc] != 0):
            continue
        cost = (math.sqrt(2.0) if dr != 0 and dc != 0 else 1.0) + dist[nr, nc]
        if cost < best:  # strict: the first of equal costs wins, as Python's min()
            best_r, best_c, best = nr, nc, cost
    return best_r, best_c


@njit(cache=True)
def oracle_batch_k(grids, cell_size, poses, fields, has_target, turns, speeds, dt, substeps,
                   radius, heading_weight, collision_cost, actions):
    """actions [B] <- ``OracleAgent.act`` of each maze; fields [B, n, n] is the distance field of
    each maze's current target (ignored where not has_target [B]: action 0). Returns the first
    b whose pose cannot reach its target, else -1."""
    for b in range(poses.shape[0]):
        if not has_target[b]:
            actions[b] = 0
            continue
        cs = cell_size[b]
        px, py, ph = poses[b, 0], poses[b, 1], poses[b, 2]
        r, c = next_cell_k(grids[b], fields[b], int(math.floor(py / cs)),
                           int(math.floor(px / cs)))
        if r < 0:
            return b
        wx, wy = (c + 0.5) * cs, (r + 0.5) * cs
        best, best_cost = 0, np.inf
        for a in range(turns.shape[0]):
            if speeds[a] == 0.0:  # turning in place never moves the disc
                x, y, impact = px, py, 0.0
                h = _wrap(ph + turns[a] * math.pi * dt)
            else:
                x, y, h, impact = step_pose_k(grids[b], cs, px, py, ph, turns[a], speeds[a], dt,
                                              substeps, radius)
            d = math.hypot(wx - x, wy - y)
            err = abs(_wrap(math.atan2(wy - y, wx - x) - h)) if d > 1e-6 else 0.0
            cost = d + heading_weight * err + (collision_cost if impact > 0 else 0.0)
            if cost < best_cost - 1e-12:
                best, best_cost = a, cost
        actions[b] = best
    return -1
