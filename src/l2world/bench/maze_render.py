"""Single-core frames/s of the maze ray caster (``l2world.envs.maze.render``) on random mazes and
poses, warm JIT. Self-contained: mazes are random walls at density 0.3 inside border walls, not
the task sampler's mazes, so the number measures the renderer alone."""

from __future__ import annotations

import importlib.util
import math
import platform
import time

import numba
import numpy as np

from l2world.envs.maze.render import render_batch


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _random_batch(rng, batch: int, n: int, n_textures: int) -> dict:
    """Padded batch arrays of `batch` random mazes with 6 light-wall cells each, plus poses [B, 3]
    at the centres of free cells."""
    grids = np.ones((batch, n, n), np.int8)
    grids[:, 1:-1, 1:-1] = rng.random((batch, n - 2, n - 2)) < 0.3
    wall_tex = np.where(grids == 1, rng.integers(0, n_textures, (batch, n, n)), -1)
    obj_mask = np.zeros((batch, n, n), np.bool_)
    poses = np.empty((batch, 3))
    cell = rng.uniform(1.5, 4.5, batch)
    for b in range(batch):
        free = np.argwhere(grids[b] == 0)
        pick = rng.choice(len(free), 7, replace=False)
        obj_mask[b][tuple(free[pick[1:]].T)] = True
        r, c = free[pick[0]]
        poses[b] = ((c + 0.5) * cell[b], (r + 0.5) * cell[b], rng.uniform(-math.pi, math.pi))
    return dict(
        grids=grids, wall_tex=wall_tex, ground=rng.integers(0, n_textures, batch),
        ceil=rng.integers(0, n_textures, batch), cell_size=cell,
        ceil_h=rng.uniform(2, 6, batch), cam_h=rng.uniform(1.6, 2.0, batch),
        fov=rng.uniform(0.3, 0.8, batch) * math.pi, obj_mask=obj_mask,
        obj_rgb=rng.integers(0, 256, (batch, n, n, 3)).astype(np.float64), poses=poses,
    )


def bench_maze_render(
    resolutions=(128, 64, 32),
    frames: int = 2048,
    batch: int = 64,
    grid_size: int = 15,
    texture_size: int = 64,
    n_textures: int = 16,
    seed: int = 0,
) -> dict:
    """Frames/s on one thread for each resolution: `frames` frames rendered as calls of `batch`
    mazes each (a new random maze and pose per frame), after one warm-up call. Returns a
    JSON-serialisable dict; `xenoverse` is left out unless it is importable."""
    rng = np.random.default_rng(seed)
    textures = rng.integers(0, 256, (n_textures, texture_size, texture_size, 3), dtype=np.uint8)
    calls = max(1, frames // batch)
    batches = [_random_batch(rng, batch, grid_size, n_textures) for _ in range(min(calls, 8))]
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        results = {}
        for res in resolutions:
            out = np.empty((batch, res, res, 3), np.uint8)

            def run(a):
                render_batch(a["grids"], a["wall_tex"], a["ground"], a["ceil"], a["cell_size"],
                             a["ceil_h"], a["cam_h"], a["fov"], a["obj_mask"], a["obj_rgb"],
                             textures, a["poses"], res, res, out=out)

            run(batches[0])  # JIT warm-up (or cache load)
            start = time.perf_counter()
            for i in range(calls):
                run(batches[i % len(batches)])
            seconds = time.perf_counter() - start
            results[str(res)] = {"frames_per_s": calls * batch / seconds, "ms_per_frame":
                                 1e3 * seconds / (calls * batch)}
    finally:
        numba.set_num_threads(threads)
    return {
        "renderer": "l2world.envs.maze.render",
        "threads": 1,
        "frames": calls * batch,
        "batch": batch,
        "grid_size": grid_size,
        "texture_size": texture_size,
        "resolutions": results,
        "xenoverse": None if importlib.util.find_spec("xenoverse") is None else "importable, not run",
        "cpu": _cpu_name(),
        "numba": numba.__version__,
    }
