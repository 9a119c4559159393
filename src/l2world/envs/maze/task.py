"""The maze task: a frozen, JSON-serialisable description of one maze, and its sampler.

A `MazeTask` holds everything that differs between mazes (topology, textures, geometry,
camera, objects, start pose); the env and the renderer read nothing else. World coordinates:
cell (row, col) covers x in [col * cell_size, (col + 1) * cell_size) and
y in [row * cell_size, (row + 1) * cell_size); heading 0 points to +x, pi/2 to +y.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections import deque
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from l2world.envs.errors import EnvError

PALETTE: tuple[tuple[int, int, int], ...] = (
    (230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48),
    (145, 30, 180), (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212),
    (0, 128, 128), (220, 190, 255), (170, 110, 40), (128, 0, 0), (0, 0, 128),
)  # fmt: skip
"""Object colours (Sasha Trubetskoy's 15 distinct colours); an object's colour is its name."""


def free_cells(grid: np.ndarray) -> list[tuple[int, int]]:
    """(row, col) of every free cell of `grid [n, n]`, row-major."""
    return [(int(r), int(c)) for r, c in np.argwhere(np.asarray(grid) == 0)]


def reachable(grid: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """bool `[n, n]`: free cells 4-connected to `start` (breadth-first search)."""
    grid = np.asarray(grid)
    seen = np.zeros(grid.shape, dtype=bool)
    if grid[start] != 0:
        return seen
    seen[start] = True
    queue = deque([start])
    while queue:
        r, c = queue.popleft()
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if grid[nr, nc] == 0 and not seen[nr, nc]:
                seen[nr, nc] = True
                queue.append((nr, nc))
    return seen


def _as_tuple(value: Any) -> Any:
    """Lists (from JSON) to nested tuples, so that equality and hashing work."""
    if isinstance(value, (list, tuple)):
        return tuple(_as_tuple(v) for v in value)
    return value


@dataclass(frozen=True)
class MazeTask:
    """One maze. All fields are plain JSON types; `task_id` is derived, pass "" to compute it."""

    grid: tuple[tuple[int, ...], ...]  # [n][n] 0 = free cell, 1 = wall cell; border all walls
    wall_texture: tuple[tuple[int, ...], ...]  # [n][n] texture index per wall cell, -1 if free
    ground_texture: int  # texture index of the floor
    ceiling_texture: int  # texture index of the ceiling
    cell_size: float  # metres
    ceiling_height: float  # metres
    camera_height: float  # metres, below ceiling_height
    fov: float  # horizontal field of view, radians, in (0, pi)
    objects: tuple[tuple[int, int, int, int, int], ...]  # (row, col, r, g, b), distinct cells
    start: tuple[float, float, float]  # (x, y, heading) in world coordinates
    seed: int  # the sampler seed that made it (-1 if hand-made)
    task_id: str = ""  # 16 hex digits of sha256 over the other fields

    def __post_init__(self) -> None:
        for name in ("grid", "wall_texture", "objects", "start"):
            object.__setattr__(self, name, _as_tuple(getattr(self, name)))
        object.__setattr__(self, "grid", tuple(tuple(int(v) for v in row) for row in self.grid))
        object.__setattr__(self, "start", tuple(float(v) for v in self.start))
        for name in ("ground_texture", "ceiling_texture", "seed"):
            object.__setattr__(self, name, int(getattr(self, name)))
        for name in ("cell_size", "ceiling_height", "camera_height", "fov"):
            object.__setattr__(self, name, float(getattr(self, name)))
        self._validate()
        expected = self._compute_id()
        if self.task_id == "":
            object.__setattr__(self, "task_id", expected)
        elif self.task_id != expected:
            raise EnvError(f"task_id: {self.task_id!r} does not match the fields ({expected!r})")

    def _validate(self) -> None:
        grid = np.array(self.grid)
        n = len(self.grid)
        if n < 3 or any(len(row) != n for row in self.grid):
            raise EnvError(f"grid: must be square [n][n] with n >= 3, got {n} rows")
        if not np.isin(grid, (0, 1)).all():
            raise EnvError("grid: cells must be 0 (free) or 1 (wall)")
        border = np.concatenate([grid[0], grid[-1], grid[:, 0], grid[:, -1]])
        if not (border == 1).all():
            raise EnvError("grid: the border must be all walls")
        free = free_cells(grid)
        if not free:
            raise EnvError("grid: has no free cell")
        tex = np.array(self.wall_texture)
        if tex.shape != grid.shape:
            raise EnvError(f"wall_texture: shape {tex.shape} != grid shape {grid.shape}")
        if (tex[grid == 1] < 0).any() or (tex[grid == 0] != -1).any():
            raise EnvError("wall_texture: must be >= 0 on wall cells and -1 on free cells")
        for name in ("ground_texture", "ceiling_texture"):
            if getattr(self, name) < 0:
                raise EnvError(f"{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("cell_size", "ceiling_height", "camera_height"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise EnvError(f"{name}: must be finite and > 0, got {value}")
        if self.camera_height >= self.ceiling_height:
            raise EnvError(
                f"camera_height: {self.camera_height} must be below "
                f"ceiling_height {self.ceiling_height}"
            )
        if not 0 < self.fov < math.pi:
            raise EnvError(f"fov: must be in (0, pi), got {self.fov}")
        self._validate_objects(grid, free)
        self._validate_start(grid)

    def _validate_objects(self, grid: np.ndarray, free: list[tuple[int, int]]) -> None:
        if len(self.objects) > len(free):
            k = len(self.objects)
            raise EnvError(f"objects: {k} objects but only {len(free)} free cells")
        if any(len(o) != 5 for o in self.objects):
            raise EnvError("objects: each must be (row, col, r, g, b)")
        n = grid.shape[0]
        for r, c, *rgb in self.objects:
            if not (0 <= r < n and 0 <= c < n) or grid[r, c] != 0:
                raise EnvError(f"objects: ({r}, {c}) is not a free cell")
            if not all(0 <= v <= 255 for v in rgb):
                raise EnvError(f"objects: colour {tuple(rgb)} outside 0..255")
        if len({o[:2] for o in self.objects}) != len(self.objects):
            raise EnvError("objects: two objects share a cell")
        if len({o[2:] for o in self.objects}) != len(self.objects):
            raise EnvError("objects: two objects share a colour")

    def _validate_start(self, grid: np.ndarray) -> None:
        if len(self.start) != 3 or not all(math.isfinite(v) for v in self.start):
            raise EnvError(f"start: must be 3 finite floats (x, y, heading), got {self.start}")
        cell = self.cell_of(self.start[0], self.start[1])
        n = grid.shape[0]
        if not (0 <= cell[0] < n and 0 <= cell[1] < n) or grid[cell] != 0:
            raise EnvError(f"start: cell {cell} is not a free cell")
        if cell in {o[:2] for o in self.objects}:
            raise EnvError(f"start: cell {cell} holds an object")
        if not reachable(grid, cell).sum() == len(free_cells(grid)):
            raise EnvError("grid: not every free cell is reachable from the start")

    def _compute_id(self) -> str:
        payload = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "task_id"}
        blob = json.dumps(payload, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    @property
    def n(self) -> int:
        """Grid side length."""
        return len(self.grid)

    def grid_array(self) -> np.ndarray:
        """int8 `[n, n]`, 1 = wall."""
        return np.array(self.grid, dtype=np.int8)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the cell containing world point (x, y)."""
        return int(math.floor(y / self.cell_size)), int(math.floor(x / self.cell_size))

    def cell_centre(self, row: int, col: int) -> tuple[float, float]:
        """World (x, y) of the centre of cell (row, col)."""
        return (col + 0.5) * self.cell_size, (row + 0.5) * self.cell_size

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MazeTask:
        valid = {f.name for f in fields(cls)}
        unknown = set(data) - valid
        if unknown:
            raise EnvError(f"unknown MazeTask keys {sorted(unknown)}; valid: {sorted(valid)}")
        return cls(**data)

    @classmethod
    def from_json(cls, text: str) -> MazeTask:
        return cls.from_dict(json.loads(text))


@dataclass(frozen=True)
class MazeSamplerConfig:
    """Ranges of the maze sampler; defaults are the paper's (Xenoverse's where the paper is silent).

    Every `(lo, hi)` pair is sampled uniformly; integer pairs include both ends.
    """

    n: int = 15  # grid side, odd so that the Prim lattice (odd rows and cols) fills it
    cell_size: tuple[float, float] = (1.5, 4.5)  # metres
    ceiling_height: tuple[float, float] = (2.0, 6.0)  # metres
    camera_height: tuple[float, float] = (1.6, 2.0)  # metres, clipped below the ceiling
    fov: tuple[float, float] = (0.3 * math.pi, 0.8 * math.pi)  # horizontal, radians
    wall_density: tuple[float, float] = (0.2, 0.4)  # target wall fraction of the interior
    n_objects: tuple[int, int] = (5, 15)  # at most len(PALETTE)
    n_rooms: tuple[int, int] = (1, 3)  # rectangular rooms carved before the Prim maze
    room_size: tuple[int, int] = (2, 4)  # room side, cells
    n_textures: int = 96  # texture indices are drawn from [0, n_textures)
    homogeneous: bool = False  # fix everything but the topology (midpoints, textures 0/1/2)

    def __post_init__(self) -> None:
        if self.n < 5 or self.n % 2 == 0:
            raise EnvError(f"n: must be odd and >= 5, got {self.n}")
        for name in ("cell_size", "ceiling_height", "camera_height", "fov", "wall_density",
                     "n_objects", "n_rooms", "room_size"):  # fmt: skip
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise EnvError(f"{name}: need lo <= hi, got ({lo}, {hi})")
        if self.cell_size[0] <= 0 or self.ceiling_height[0] <= 0 or self.camera_height[0] <= 0:
            raise EnvError("cell_size/ceiling_height/camera_height: must be > 0")
        if not (0 < self.fov[0] and self.fov[1] < math.pi):
            raise EnvError(f"fov: must lie in (0, pi), got {self.fov}")
        if not (0 <= self.wall_density[0] and self.wall_density[1] < 1):
            raise EnvError(f"wall_density: must lie in [0, 1), got {self.wall_density}")
        if not (0 <= self.n_objects[0] and self.n_objects[1] <= len(PALETTE)):
            raise EnvError(f"n_objects: must lie in [0, {len(PALETTE)}], got {self.n_objects}")
        if self.room_size[0] < 1 or self.room_size[1] > self.n - 2:
            raise EnvError(f"room_size: must lie in [1, n - 2], got {self.room_size}")
        if self.n_textures < 3:
            raise EnvError(f"n_textures: must be >= 3, got {self.n_textures}")


def _carve(cfg: MazeSamplerConfig, rng: np.random.Generator, density: float) -> np.ndarray:
    """int8 `[n, n]` grid: rooms, a Prim maze on the odd lattice, then loops down to `density`."""
    n = cfg.n
    grid = np.ones((n, n), dtype=np.int8)
    for _ in range(rng.integers(cfg.n_rooms[0], cfg.n_rooms[1] + 1)):
        h, w = rng.integers(cfg.room_size[0], cfg.room_size[1] + 1, size=2)
        r0, c0 = rng.integers(1, n - h), rng.integers(1, n - w)
        grid[r0 : r0 + h, c0 : c0 + w] = 0
    # Randomised Prim on nodes (odd, odd): every room of side >= 2 holds a node, so the spanning
    # tree also connects the rooms.
    node = (2 * rng.integers(0, n // 2) + 1, 2 * rng.integers(0, n // 2) + 1)
    in_maze = {node}
    grid[node] = 0
    frontier = [(node, d) for d in ((-2, 0), (2, 0), (0, -2), (0, 2))]
    while frontier:
        (r, c), (dr, dc) = frontier.pop(rng.integers(len(frontier)))
        nxt = (r + dr, c + dc)
        if not (0 < nxt[0] < n - 1 and 0 < nxt[1] < n - 1) or nxt in in_maze:
            continue
        grid[r + dr // 2, c + dc // 2] = 0
        grid[nxt] = 0
        in_maze.add(nxt)
        frontier += [(nxt, d) for d in ((-2, 0), (2, 0), (0, -2), (0, 2))]
    interior = grid[1:-1, 1:-1]  # a view: writes go to grid
    target_walls = int(math.floor(density * interior.size))
    while interior.sum() > target_walls:
        walls = np.argwhere(interior == 1) + 1
        removed = False
        for r, c in walls[rng.permutation(len(walls))]:
            # Only open walls next to a free cell, so the free space stays connected.
            if min(grid[r - 1, c], grid[r + 1, c], grid[r, c - 1], grid[r, c + 1]) == 0:
                grid[r, c] = 0
                removed = True
                if interior.sum() <= target_walls:
                    break
        if not removed:
            break
    return grid


def sample_task(cfg: MazeSamplerConfig | None = None, seed: int = 0) -> MazeTask:
    """Draw one maze from `cfg` (default: the paper's ranges); same (cfg, seed), same task."""
    cfg = cfg or MazeSamplerConfig()
    rng = np.random.default_rng(seed)

    def uniform(name: str) -> float:
        lo, hi = getattr(cfg, name)
        return 0.5 * (lo + hi) if cfg.homogeneous else float(rng.uniform(lo, hi))

    cell_size, ceiling, camera, fov, density = (
        uniform(k) for k in ("cell_size", "ceiling_height", "camera_height", "fov", "wall_density")
    )
    camera = min(camera, ceiling - 0.1)
    grid = _carve(cfg, rng, density)
    if cfg.homogeneous:
        wall_texture = np.where(grid == 1, 0, -1)
        ground, ceiling_tex = 1, 2
        k = (cfg.n_objects[0] + cfg.n_objects[1]) // 2
        colours = list(range(len(PALETTE)))
    else:
        wall_texture = np.where(grid == 1, rng.integers(0, cfg.n_textures, size=grid.shape), -1)
        ground, ceiling_tex = (int(v) for v in rng.integers(0, cfg.n_textures, size=2))
        k = int(rng.integers(cfg.n_objects[0], cfg.n_objects[1] + 1))
        colours = [int(v) for v in rng.permutation(len(PALETTE))]
    free = free_cells(grid)
    k = min(k, len(free) - 1)
    picks = rng.permutation(len(free))
    objects = tuple((*free[i], *PALETTE[colours[j]]) for j, i in enumerate(picks[:k]))
    start_cell = free[picks[k]]
    x, y = (start_cell[1] + 0.5) * cell_size, (start_cell[0] + 0.5) * cell_size
    heading = float(rng.uniform(-math.pi, math.pi))
    return MazeTask(
        grid=tuple(map(tuple, grid.tolist())),
        wall_texture=tuple(map(tuple, wall_texture.tolist())),
        ground_texture=ground,
        ceiling_texture=ceiling_tex,
        cell_size=cell_size,
        ceiling_height=ceiling,
        camera_height=camera,
        fov=fov,
        objects=objects,
        start=(x, y, heading),
        seed=int(seed),
    )
