"""Maze renderer: projection geometry, FOV, light walls, determinism, parameters, batching."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from l2world.envs.maze import render
from l2world.envs.maze.render import render_batch, render_frames, stack_task_arrays

RED, GREEN, BLUE, YELLOW, GREY = (200, 0, 0), (0, 200, 0), (0, 0, 200), (200, 200, 0), (90, 90, 90)


@dataclasses.dataclass(frozen=True)
class Task:
    grid: np.ndarray
    wall_texture: np.ndarray
    ground_texture: int = 1
    ceiling_texture: int = 2
    cell_size: float = 1.0
    ceiling_height: float = 3.0
    camera_height: float = 1.7
    fov: float = math.pi / 2
    objects: tuple = ()


def flat_textures(size=8):
    """Textures 0..4 of one colour each: wall red, ground green, ceiling blue, yellow, grey."""
    colours = np.array([RED, GREEN, BLUE, YELLOW, GREY], np.uint8)
    return np.ascontiguousarray(np.broadcast_to(colours[:, None, None], (5, size, size, 3)))


def room(n, **kw):
    """n x n cells with border walls (texture 0) and an empty inside."""
    grid = np.ones((n, n), np.int64)
    grid[1:-1, 1:-1] = 0
    return Task(grid=grid, wall_texture=np.where(grid == 1, 0, -1), **kw)


def focal(res, fov):
    return 0.5 * res / math.tan(0.5 * fov)


def is_colour(img, rgb):
    """[..., 3] -> bool mask of pixels whose hue matches rgb (zero channels stay zero)."""
    rgb = np.array(rgb)
    return np.all((img[..., rgb == 0] == 0), axis=-1) & np.all(img[..., rgb > 0] > 0, axis=-1)


@pytest.mark.parametrize("cam_h", [1.2, 1.9])
@pytest.mark.parametrize("cell, x", [(1.0, 1.5), (2.0, 3.3)])
def test_wall_projected_height_and_horizon(cell, x, cam_h):
    res, fov, ch = 128, math.pi / 2, 3.0
    task = room(7, cell_size=cell, ceiling_height=ch, camera_height=cam_h, fov=fov)
    y = 3.5 * cell
    d = 6 * cell - x  # the far wall's face is at x = 6 cells
    img = render_frames(task, flat_textures(), [[x, y, 0.0]], res)[0]
    rows = np.flatnonzero(is_colour(img[:, res // 2], RED))
    f = focal(res, fov)
    assert abs(len(rows) - f * ch / d) <= 1.0
    assert abs(rows[0] - (res / 2 - f * (ch - cam_h) / d)) <= 1.0
    assert abs(rows[-1] + 1 - (res / 2 + f * cam_h / d)) <= 1.0
    # floor below the wall, ceiling above
    assert is_colour(img[rows[-1] + 1 :, res // 2], GREEN).all()
    assert is_colour(img[: rows[0], res // 2], BLUE).all()


@pytest.mark.parametrize("fov", [math.pi / 2, 0.8 * math.pi])
def test_fov_places_pillar_edges(fov):
    res = 128
    task = room(15, fov=fov)
    grid = task.grid.copy()
    wt = task.wall_texture.copy()
    grid[4, 6], wt[4, 6] = 1, 3  # yellow pillar, x in [6, 7], y in [4, 5]
    task = dataclasses.replace(task, grid=grid, wall_texture=wt)
    img = render_frames(task, flat_textures(), [[1.5, 7.5, 0.0]], res)[0]
    cols = np.flatnonzero(is_colour(img[res // 2], YELLOW))
    f = focal(res, fov)
    # screen-right is -y: left edge is the far corner (7, 5), right edge the near corner (6, 4)
    left = res / 2 + f * 2.5 / 5.5
    right = res / 2 + f * 3.5 / 4.5
    assert abs(cols[0] - left) <= 1.0 and abs(cols[-1] + 1 - right) <= 1.0
    assert len(cols) == cols[-1] - cols[0] + 1
    if fov > math.pi / 2:
        assert len(cols) < 0.75 * (res / 2) * (3.5 / 4.5 - 2.5 / 5.5)


def ray_hits_square(ox, oy, dx, dy, x0, x1, y0, y1):
    tx = sorted(((x0 - ox) / dx, (x1 - ox) / dx)) if dx else (-np.inf, np.inf)
    ty = sorted(((y0 - oy) / dy, (y1 - oy) / dy)) if dy else (-np.inf, np.inf)
    return max(tx[0], ty[0], 0.0) < min(tx[1], ty[1])


def test_light_wall_tints_exactly_crossing_columns(monkeypatch):
    monkeypatch.setattr(render, "FOG_NEAR", 1e3)
    monkeypatch.setattr(render, "FOG_FAR", 2e3)
    res, fov, colour = 128, math.pi / 2, np.array([255.0, 0.0, 255.0])
    tex = np.random.default_rng(0).integers(0, 256, (3, 16, 16, 3), dtype=np.uint8)
    plain_task = room(8, fov=fov)
    task = dataclasses.replace(plain_task, objects=((2, 4, *colour),))  # x [4, 5], y [2, 3]
    pose = [[1.5, 4.0, 0.0]]
    plain = render_frames(plain_task, tex, pose, res)[0].astype(float)
    lit = render_frames(task, tex, pose, res)[0].astype(float)
    f = focal(res, fov)
    expected = np.array(
        [ray_hits_square(1.5, 4.0, 1.0, -(c + 0.5 - res / 2) / f, 4, 5, 2, 3) for c in range(res)]
    )
    tinted = np.any(lit != plain, axis=(0, 2))
    assert expected.sum() > 5
    np.testing.assert_array_equal(tinted, expected)
    a = render.LIGHT_ALPHA
    blend = (1 - a) ** 2 * plain + (1 - (1 - a) ** 2) * colour  # two boundaries: in and out
    horizon = slice(res // 2 - 1, res // 2 + 1)
    np.testing.assert_allclose(lit[horizon, expected], blend[horizon, expected], atol=1.01)


def random_task(seed, n=9):
    rng = np.random.default_rng(seed)
    grid = np.ones((n, n), np.int64)
    grid[1:-1, 1:-1] = rng.random((n - 2, n - 2)) < 0.25
    grid[1, 1] = 0
    wt = np.where(grid == 1, rng.integers(0, 4, (n, n)), -1)
    free = np.argwhere(grid == 0)
    objects = tuple((int(r), int(c), *rng.integers(0, 256, 3).tolist()) for r, c in free[1:4])
    task = Task(grid=grid, wall_texture=wt, ground_texture=4, ceiling_texture=5,
                cell_size=float(rng.uniform(1.5, 4.5)), ceiling_height=float(rng.uniform(2, 6)),
                camera_height=float(rng.uniform(1.6, 2.0)), fov=float(rng.uniform(0.3, 0.8) * math.pi),
                objects=objects)
    pose = [1.5 * task.cell_size, 1.5 * task.cell_size, float(rng.uniform(0, 2 * math.pi))]
    return task, np.array([pose])


def random_textures(seed=1, size=32):
    return np.random.default_rng(seed).integers(0, 256, (6, size, size, 3), dtype=np.uint8)


def test_deterministic():
    task, pose = random_task(3)
    tex = random_textures()
    a = render_frames(task, tex, pose, 64)
    b = render_frames(task, tex, pose, 64)
    assert a.dtype == np.uint8 and a.shape == (1, 64, 64, 3)
    np.testing.assert_array_equal(a, b)


def test_every_parameter_changes_the_image():
    task = room(9, cell_size=1.0, objects=())
    tex = random_textures()
    pose = np.array([[1.5, 4.5, 0.0]])
    base = render_frames(task, tex, pose, 64)
    grid = task.grid.copy()
    grid[4, 4] = 1
    wt = task.wall_texture.copy()
    wt[4, 8] = 3  # the far wall straight ahead
    variants = {
        "grid": dict(grid=grid, wall_texture=np.where(grid == 1, 0, -1)),
        "wall_texture": dict(wall_texture=wt),
        "ground_texture": dict(ground_texture=4),
        "ceiling_texture": dict(ceiling_texture=5),
        "cell_size": dict(cell_size=1.2),
        "ceiling_height": dict(ceiling_height=3.5),
        "camera_height": dict(camera_height=1.5),
        "fov": dict(fov=1.2),
        "objects": dict(objects=((4, 4, 255, 255, 0),)),
    }
    for name, change in variants.items():
        img = render_frames(dataclasses.replace(task, **change), tex, pose, 64)
        assert not np.array_equal(img, base), name
    for i, delta in enumerate([0.3, 0.3, 0.2]):
        moved = pose.copy()
        moved[0, i] += delta
        assert not np.array_equal(render_frames(task, tex, moved, 64), base), f"pose[{i}]"


def test_batch_of_different_mazes_equals_single_renders():
    tasks, poses = zip(*(random_task(s, n) for s, n in [(0, 9), (1, 13), (2, 11), (3, 7)]))
    tex = random_textures()
    poses = np.concatenate(poses)
    a = stack_task_arrays(tasks)
    batch = render_batch(a["grids"], a["wall_tex"], a["ground"], a["ceil"], a["cell_size"],
                         a["ceil_h"], a["cam_h"], a["fov"], a["obj_mask"], a["obj_rgb"], tex,
                         poses, 48, 48)
    assert batch.shape == (4, 48, 48, 3)
    for b, task in enumerate(tasks):
        np.testing.assert_array_equal(batch[b], render_frames(task, tex, poses[b : b + 1], 48)[0])
    assert len({batch[b].tobytes() for b in range(4)}) == 4


def test_bad_input():
    task, pose = random_task(0)
    with pytest.raises(ValueError):
        render_frames(task, random_textures(), pose, 16)
    with pytest.raises(ValueError):
        render_frames(task, random_textures()[..., :2], pose, 32)


def test_bench_renders_whole_batches_from_free_cells_and_restores_threads(monkeypatch):
    """What `l2world bench maze` times (speed itself is the bench's output, not a test): whole
    calls of `batch` frames, every pose at a free-cell centre, numba's thread count restored."""
    import json

    import numba

    from l2world.bench import maze_render

    monkeypatch.setattr(maze_render.importlib.util, "find_spec", lambda name: None)
    seen = []
    real = maze_render.render_batch

    def spy(grids, *args, out=None, texture_filter="mip"):
        poses, res = args[10], args[11]
        seen.append((len(grids), res, numba.get_num_threads(), texture_filter))
        cell = args[3]
        col, row = (poses[:, :2] / cell[:, None]).T.astype(int)
        assert (grids[np.arange(len(grids)), row, col] == 0).all()
        return real(grids, *args, out=out, texture_filter=texture_filter)

    monkeypatch.setattr(maze_render, "render_batch", spy)
    threads = numba.get_num_threads()
    out = maze_render.bench_maze_render(resolutions=(40, 32), frames=10, batch=4, grid_size=9)
    assert out["frames"] == 8 and out["batch"] == 4 and out["xenoverse"] is None
    assert list(out["resolutions"]) == ["40", "32"]
    # per resolution: a warm-up per filter, then the filters alternate, 2 x 1 timed calls each
    assert seen == [(4, res, 1, mode) for res in (40, 32)
                    for mode in ("mip", "nearest") + ("mip", "nearest") * 2]
    assert numba.get_num_threads() == threads
    for r in out["resolutions"].values():
        assert r["ms_per_frame"] * r["frames_per_s"] == pytest.approx(1e3)
        assert r["mip_cost"] == pytest.approx(r["nearest_frames_per_s"] / r["frames_per_s"])
    json.dumps(out)


def test_pose_outside_the_grid_does_not_crash():
    task = room(5)
    img = render_frames(task, flat_textures(), [[-3.0, 20.0, 0.7], [2.5, 2.5, 1.0]], 32)
    assert img.shape == (2, 32, 32, 3)


def test_serial_kernel_renders_the_parallel_kernels_pixels():
    from l2world.envs.maze import sample_task
    from l2world.envs.maze.render import prepare_batch, render_prepared, stack_task_arrays
    from l2world.envs.maze.textures import make_textures

    tasks = [sample_task(seed=s) for s in (1, 2, 3)]
    a = stack_task_arrays(tasks)
    poses = np.array([t.start for t in tasks])
    for mode in ("mip", "nearest"):
        args = prepare_batch(a["grids"], a["wall_tex"], a["ground"], a["ceil"], a["cell_size"],
                             a["ceil_h"], a["cam_h"], a["fov"], a["obj_mask"], a["obj_rgb"],
                             make_textures(), mode)
        np.testing.assert_array_equal(render_prepared(args, poses, 48, 40),
                                      render_prepared(args, poses, 48, 40, parallel=False))
