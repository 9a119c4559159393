"""Single-core frames/s of the maze ray caster (``l2world.envs.maze.render``) on random mazes and
poses, warm JIT. Self-contained: mazes are random walls at density 0.3 inside border walls, not
the task sampler's mazes, so the number measures the renderer alone.

When the public ``xenoverse`` package is importable (optional extra ``bench``), its renderer is
timed in the same run: its env is built through gymnasium (``mazeworld-v2``) on 15x15 tasks from
its own task sampler, and its numba kernel ``maze_view`` (the call its env makes after every step)
is timed alone at random free-cell poses, one frame per call, after a JIT warm-up. Dynamics and
the pygame surface conversion are left out, so both numbers are rendering only."""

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


def _bench_xenoverse(resolutions, frames: int, grid_size: int, n_tasks: int, seed: int) -> dict:
    """Frames/s of Xenoverse's ray caster on one thread at each resolution (H = W)."""
    import os
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import gymnasium
    import xenoverse
    import xenoverse.mazeworld  # registers mazeworld-v2
    from xenoverse.mazeworld import MazeTaskSampler
    from xenoverse.mazeworld.envs.ray_caster_utils import landmarks_rgb_arr, maze_view
    from xenoverse.mazeworld.envs.task_sampler import MAZE_TASK_MANAGER as tm

    rng = np.random.default_rng(seed)
    state = np.random.get_state()  # the sampler reseeds numpy's global generator
    try:
        tasks = [MazeTaskSampler(n_range=(grid_size, grid_size + 1), seed=seed + i)  # high exclusive
                 for i in range(n_tasks)]
    finally:
        np.random.set_state(state)
    results = {}
    for res in resolutions:
        env = gymnasium.make("mazeworld-v2", enable_render=False, resolution=(res, res))
        core = env.unwrapped.maze_core
        scenes = []
        for task in tasks:
            env.unwrapped.set_task(task)
            env.reset()
            free = np.argwhere(core._cell_walls == 0)
            scenes.append((core._cell_walls, core._cell_landmarks, core._cell_texts, core._cell_size,
                           tm.textlib_grounds[core._ground_text], tm.textlib_ceilings[core._ceiling_text],
                           core._agent_height, core._wall_height, core._fol_angle, free))
        env.close()

        def render(i):
            walls, marks, texts, cell, ground, ceil, cam_h, ceil_h, fov, free = scenes[i % len(scenes)]
            r, c = free[rng.integers(len(free))]
            pos = np.array([(r + 0.5) * cell, (c + 0.5) * cell], dtype=np.float32)
            maze_view(pos, rng.uniform(-math.pi, math.pi), cam_h, walls, marks, texts, cell,
                      tm.textlib_walls, ground, ceil, ceil_h, 1.0, core.visibility_3D, 0.20, fov,
                      res, res, landmarks_rgb_arr)

        render(0)  # warm-up; env.reset() above already ran (and JIT-compiled) the kernel
        render(1)
        start = time.perf_counter()
        for i in range(frames):
            render(i)
        seconds = time.perf_counter() - start
        results[str(res)] = {"frames_per_s": frames / seconds, "ms_per_frame": 1e3 * seconds / frames}
    return {"version": getattr(xenoverse, "__version__", None) or _dist_version("xenoverse"),
            "renderer": "xenoverse.mazeworld.envs.ray_caster_utils.maze_view",
            "measures": "rendering only (no dynamics), one frame per call, random free-cell poses",
            "frames": frames, "tasks": n_tasks, "grid_size": grid_size,
            "resolutions": results}


def _dist_version(name: str):
    try:
        from importlib.metadata import version
        return version(name)
    except Exception:
        return None


def bench_maze_render(
    resolutions=(128, 64, 32),
    frames: int = 2048,
    batch: int = 64,
    grid_size: int = 15,
    texture_size: int = 64,
    n_textures: int = 16,
    seed: int = 0,
    xenoverse_frames: int = 200,
    xenoverse_tasks: int = 8,
    texture_filters=("mip", "nearest"),
) -> dict:
    """Frames/s on one thread for each resolution: `frames` frames rendered as calls of `batch`
    mazes each (a new random maze and pose per frame), after one warm-up call. Returns a
    JSON-serialisable dict. Each texture filter is timed (alternating, same frames):
    `frames_per_s` is the default "mip", `nearest_frames_per_s` the unfiltered lookup and
    `mip_cost` the time ratio mip / nearest. When ``xenoverse`` is importable, its renderer is timed too
    (`xenoverse_frames` frames per resolution on `xenoverse_tasks` 15x15 tasks, see
    `_bench_xenoverse`), and each resolution gets `xenoverse_frames_per_s` and `ratio` (ours /
    theirs); otherwise `"xenoverse"` is null."""
    rng = np.random.default_rng(seed)
    textures = rng.integers(0, 256, (n_textures, texture_size, texture_size, 3), dtype=np.uint8)
    textures.setflags(write=False)  # as make_textures': the mip atlas is built once, cached
    calls = max(1, frames // batch)
    batches = [_random_batch(rng, batch, grid_size, n_textures) for _ in range(min(calls, 8))]
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        results = {}
        for res in resolutions:
            out = np.empty((batch, res, res, 3), np.uint8)

            def run(a, mode):
                render_batch(a["grids"], a["wall_tex"], a["ground"], a["ceil"], a["cell_size"],
                             a["ceil_h"], a["cam_h"], a["fov"], a["obj_mask"], a["obj_rgb"],
                             textures, a["poses"], res, res, out=out, texture_filter=mode)

            seconds = {}
            for mode in texture_filters:
                run(batches[0], mode)  # JIT warm-up (or cache load), atlas built
                seconds[mode] = 0.0
            for rep in range(2):  # the modes alternate, so a change of load hits both
                for mode in texture_filters:
                    start = time.perf_counter()
                    for i in range(max(1, calls // 2)):
                        run(batches[i % len(batches)], mode)
                    seconds[mode] += time.perf_counter() - start
            n = 2 * max(1, calls // 2) * batch
            r = results[str(res)] = {
                f"{mode}_frames_per_s" if mode != "mip" else "frames_per_s": n / sec
                for mode, sec in seconds.items()}
            r["ms_per_frame"] = 1e3 * seconds[texture_filters[0]] / n
            if len(seconds) == 2:
                r["mip_cost"] = seconds["mip"] / seconds["nearest"]  # time ratio
        xeno = None
        if importlib.util.find_spec("xenoverse") is not None:
            xeno = _bench_xenoverse(resolutions, xenoverse_frames, grid_size, xenoverse_tasks, seed)
            for res, r in results.items():
                theirs = xeno["resolutions"][res]["frames_per_s"]
                r["xenoverse_frames_per_s"] = theirs
                r["ratio"] = r["frames_per_s"] / theirs
    finally:
        numba.set_num_threads(threads)
    return {
        "renderer": "l2world.envs.maze.render",
        "threads": 1,
        "frames": 2 * max(1, calls // 2) * batch,  # per filter and resolution
        "batch": batch,
        "grid_size": grid_size,
        "texture_size": texture_size,
        "resolutions": results,
        "xenoverse": xeno,
        "cpu": _cpu_name(),
        "numba": numba.__version__,
    }
