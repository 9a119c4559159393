"""The egocentric top-down view of a maze: the CPU rung of the maze experiments.

paper: first-person 3D frames under two-wheeled dynamics with 17 actions; here (an extra view
of the *same* `MazeTask`s, labelled as such wherever it is used): the agent stands on a cell
of the grid, faces one of 4 headings and takes one of 3 discrete actions (forward, turn left,
turn right); it sees a `window x window` patch of cells ahead of it, rotated so that its
heading points up, each cell drawn as a `cell_px x cell_px` square of its texture's mean colour
(walls: all in the colour of the maze's border wall; floor: the ground texture; objects: the
object colour blended over the floor). A map is easy to build from such a context, which is the point: a model that learns
in context must recall the cells that come into view from earlier visits, and nothing else
predicts them. Why this rung exists: docs/results.md, "Maze: the top-down rung".

Coordinates: (row, col) cells of `task.grid`; heading h points along DIRS[h] (0 = +col, the
3D world's heading 0, then clockwise on the page: 1 = +row, 2 = -col, 3 = -row). The agent's
cell is the window's bottom row, column `agent_col(window)`; it is not marked (it never moves).
"""

from __future__ import annotations

import numpy as np

from l2world.envs.errors import EnvError
from l2world.envs.maze.task import MazeTask

DIRS = np.array([(0, 1), (1, 0), (0, -1), (-1, 0)], dtype=np.int64)  # (d_row, d_col) by heading
FORWARD, LEFT, RIGHT = 0, 1, 2
ACTION_NAMES = ("forward", "turn left", "turn right")
N_ACTIONS = len(ACTION_NAMES)
OBJECT_ALPHA = 0.6  # object colour over the floor (the 3D view's translucent light walls)


def agent_col(window: int) -> int:
    """Window column of the agent: the centre (left of centre for an even window)."""
    return (window - 1) // 2


def window_cells(pose: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """pose [B, 3] (row, col, heading) -> (rows, cols) int64 [B, window^2]: the grid cell of
    every cell of the egocentric window, row-major (window row 0 is the farthest ahead; the
    agent stands in the bottom row at ``agent_col``); cells past the border lie outside
    [0, n). The geometry of ``TopDownView.render`` and of the ideal map learner
    (``eval.references``)."""
    pose = np.asarray(pose, dtype=np.int64).reshape(-1, 3)
    i, j = np.mgrid[0:window, 0:window]
    fwd = (window - 1 - i).ravel()  # cells ahead of the agent
    lat = (j - agent_col(window)).ravel()  # cells to its right
    d, right = DIRS[pose[:, 2]], DIRS[(pose[:, 2] + 1) % 4]
    rows = pose[:, 0:1] + fwd * d[:, 0:1] + lat * right[:, 0:1]
    cols = pose[:, 1:2] + fwd * d[:, 1:2] + lat * right[:, 1:2]
    return rows, cols


def step_cell(grid: np.ndarray, pose: np.ndarray, action: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Batched dynamics. pose int64 [B, 3] (row, col, heading), action [B] -> (new pose [B, 3],
    collided bool [B]); a forward move into a wall leaves the agent where it is. `grid` is
    [n, n] for all, or [B, n, n]."""
    pose = np.asarray(pose, dtype=np.int64)
    action = np.asarray(action)
    if np.any((action < 0) | (action >= N_ACTIONS)):
        raise EnvError(f"actions must lie in [0, {N_ACTIONS}), got {np.unique(action)}")
    new = pose.copy()
    new[:, 2] = (pose[:, 2] + np.where(action == LEFT, -1, np.where(action == RIGHT, 1, 0))) % 4
    ahead = pose[:, :2] + DIRS[pose[:, 2]]
    b = np.arange(len(pose))
    wall = (grid[b, ahead[:, 0], ahead[:, 1]] if grid.ndim == 3
            else grid[ahead[:, 0], ahead[:, 1]]) != 0
    move = (action == FORWARD) & ~wall
    new[move, :2] = ahead[move]
    return new, (action == FORWARD) & wall


def _patch(texture: np.ndarray, px: int) -> np.ndarray:
    """uint8 [S, S, 3] -> float [px, px, 3]: the texture's mean colour over the whole cell.

    A cell is one colour (not a filtered copy of its texture) so that a frame holds what a
    map holds, 64 cell colours, which a 128-d VAE latent can carry; texture detail at 4 px per
    cell would be noise the VAE blurs away."""
    return np.broadcast_to(texture.reshape(-1, 3).astype(np.float64).mean(axis=0), (px, px, 3))


class TopDownView:
    """Renders the egocentric window of one task; `render(pose [B, 3]) -> uint8 [B, R, R, 3]`.

    Cells outside the grid are drawn as walls with the border's texture (the border is all
    walls, so the view past it never shows anything the maze does not have).
    """

    def __init__(self, task: MazeTask, textures: np.ndarray, window: int = 8, cell_px: int = 4):
        if window < 3:
            raise EnvError(f"window must be >= 3 cells, got {window}")
        self.window, self.cell_px = window, cell_px
        grid = task.grid_array()
        n = grid.shape[0]
        self.pad = window
        floor = _patch(textures[task.ground_texture], cell_px)
        # every wall (and the world past the border) in the border's colour: a frame then holds
        # a map (the wall layout, the objects) plus two colours per maze, which a 128-d latent
        # carries; per-cell wall colours (64 random colours a frame) were beyond the cpu32
        # VAE (18.9 dB after 1500 steps, cells blurred together)
        border = _patch(textures[task.wall_texture[0][0]], cell_px)
        m = n + 2 * self.pad
        cells = np.broadcast_to(border, (m, m, cell_px, cell_px, 3)).copy()
        free = np.argwhere(grid == 0)
        cells[free[:, 0] + self.pad, free[:, 1] + self.pad] = floor
        for r, c, *rgb in task.objects:
            cells[r + self.pad, c + self.pad] = ((1 - OBJECT_ALPHA) * floor
                                                 + OBJECT_ALPHA * np.array(rgb, np.float64))
        cells = np.clip(np.rint(cells), 0, 255).astype(np.uint8)
        # per heading, each cell's patch turned so that the heading points up on the page
        self.cells = np.stack([np.rot90(cells, k=h + 1, axes=(2, 3)) for h in range(4)])

    @property
    def resolution(self) -> int:
        return self.window * self.cell_px

    def render(self, pose: np.ndarray) -> np.ndarray:
        pose = np.asarray(pose, dtype=np.int64).reshape(-1, 3)
        rows, cols = window_cells(pose, self.window)
        p, w = self.cell_px, self.window
        out = self.cells[pose[:, 2:3], rows + self.pad, cols + self.pad]  # [B, W*W, p, p, 3]
        out = out.reshape(-1, w, w, p, p, 3).transpose(0, 1, 3, 2, 4, 5)
        return np.ascontiguousarray(out.reshape(-1, w * p, w * p, 3))


def next_action(dist: np.ndarray, pose: np.ndarray) -> int:
    """The noise-free oracle's action toward the goal whose 4-connected distance field is
    `dist [n, n]` (inf at walls): forward when the cell ahead is closer, else the turn toward
    the closest neighbour (right when it is behind)."""
    r, c, h = (int(v) for v in pose)
    best = min(range(4), key=lambda k: (dist[r + DIRS[k][0], c + DIRS[k][1]], (k - h) % 4))
    if best == h and dist[r + DIRS[h][0], c + DIRS[h][1]] < dist[r, c]:
        return FORWARD
    return LEFT if (best - h) % 4 == 3 else RIGHT


def distance_field4(grid: np.ndarray, goal: tuple[int, int]) -> np.ndarray:
    """float [n, n]: 4-connected shortest path length from every cell to `goal` (inf if none)."""
    grid = np.asarray(grid)
    if grid[goal] != 0:
        raise EnvError(f"goal: cell {goal} is a wall")
    dist = np.full(grid.shape, np.inf)
    dist[goal] = 0
    frontier, d = [goal], 0
    while frontier:
        d += 1
        nxt = []
        for r, c in frontier:
            for dr, dc in DIRS:
                nr, nc = r + dr, c + dc
                if grid[nr, nc] == 0 and dist[nr, nc] == np.inf:
                    dist[nr, nc] = d
                    nxt.append((nr, nc))
        frontier = nxt
    return dist
