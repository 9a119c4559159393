"""`l2world show maze`: a picture (and optionally a GIF) of the noise-0 oracle touring one maze.

PNG layout, R = resolution: a top-down map of side 2R on the left (walls grey, free cells light,
objects as squares in their colour, the trajectory as a dark line, start a white disc, end a
black disc, numbered dots where the frames were taken), then `frames` first-person frames of
R x R in 2 rows (1 row for a single frame), taken at evenly spaced steps, numbered alike.
GIF: one image per step, first-person frame (R x R) beside the map shrunk to R x R.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from l2world.cli_help import default_help, given
from l2world.envs.errors import EnvError
from l2world.envs.maze.env import Maze3DEnv
from l2world.envs.maze.oracle import OracleAgent
from l2world.envs.maze.task import MazeSamplerConfig, MazeTask, sample_task
from l2world.envs.maze.textures import TEXTURE_FILTERS, make_textures

WALL_RGB, FREE_RGB, PATH_RGB = (110, 110, 110), (235, 235, 235), (20, 20, 20)


def _blank(task, textures, poses, resolution):
    """No-op renderer for the rollout: frames are rendered afterwards, only where needed."""
    return np.zeros((len(poses), resolution, resolution, 3), dtype=np.uint8)


def oracle_rollout(task: MazeTask, seed: int, steps: int) -> np.ndarray:
    """float64 `[T + 1, 3]` poses of the noise-0 oracle over `steps` steps (fewer if the tour
    ends first), the tour order drawn by `reset(seed=seed)`."""
    env = Maze3DEnv(task=task, resolution=32, render_fn=_blank)
    _, info = env.reset(seed=seed)
    agent = OracleAgent(task, env.dynamics)
    poses = [info["pose"]]
    for _ in range(steps):
        _, _, terminated, _, info = env.step(agent.act(info["pose"], info["target_cell"]))
        poses.append(info["pose"])
        if terminated:
            break
    return np.array(poses)


def _draw_map(task: MazeTask, poses: np.ndarray, side: int, marks: list[int]) -> Image.Image:
    """Top-down map `side x side` with the trajectory `poses [T, 3]` and numbered `marks`."""
    n, cs = task.n, task.cell_size
    scale = side / n  # pixels per cell
    img = Image.new("RGB", (side, side), FREE_RGB)
    draw = ImageDraw.Draw(img)
    grid = task.grid_array()
    for r, c in np.argwhere(grid == 1):
        draw.rectangle([c * scale, r * scale, (c + 1) * scale - 1, (r + 1) * scale - 1], WALL_RGB)
    inset = 0.2 * scale
    for r, c, *rgb in task.objects:
        draw.rectangle([c * scale + inset, r * scale + inset, (c + 1) * scale - inset,
                        (r + 1) * scale - inset], tuple(rgb))  # fmt: skip
    pts = [(float(x / cs * scale), float(y / cs * scale)) for x, y, _ in poses]
    if len(pts) > 1:
        draw.line(pts, PATH_RGB, width=max(1, side // 150))
    rad = max(2.0, 0.18 * scale)
    for (x, y), fill in ((pts[0], (255, 255, 255)), (pts[-1], (0, 0, 0))):
        draw.ellipse([x - rad, y - rad, x + rad, y + rad], fill, outline=(0, 0, 0))
    for k, t in enumerate(marks):
        x, y = pts[t]
        draw.ellipse([x - 2, y - 2, x + 2, y + 2], (255, 0, 0))
        draw.text((x + 3, y - 10), str(k), fill=(200, 0, 0))
    return img


def show_maze(
    seed: int,
    out: str | Path,
    steps: int = 200,
    resolution: int = 96,
    gif: bool = False,
    frames: int = 8,
    texture_filter: str = "mip",
) -> list[Path]:
    """Sample the task of `seed`, run the noise-0 oracle for `steps` steps, write `out` (.png)
    and with `gif` also `out` with suffix .gif; returns the paths written."""
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise EnvError(f"out: must end in .png, got {str(out)!r}")
    if steps < 1 or frames < 1:
        raise EnvError(f"steps and frames: must be >= 1, got {steps} and {frames}")
    R = int(resolution)
    env_textures = make_textures()  # the env's default textures
    task = sample_task(MazeSamplerConfig(), seed=seed)
    poses = oracle_rollout(task, seed, steps)
    marks = [int(t) for t in np.linspace(0, len(poses) - 1, frames).round()]
    from l2world.envs.maze.render import render_frames  # numba kernels: not for --help
    views = render_frames(task, env_textures, poses[marks], R, texture_filter)  # [frames, R, R, 3]
    rows = 1 if frames == 1 else 2
    cols = math.ceil(frames / rows)
    sheet = Image.new("RGB", (2 * R + cols * R, 2 * R))
    sheet.paste(_draw_map(task, poses, 2 * R, marks), (0, 0))
    for k, view in enumerate(views):
        tile = Image.fromarray(view)
        ImageDraw.Draw(tile).text((3, 2), str(k), fill=(255, 0, 0))
        sheet.paste(tile, (2 * R + (k % cols) * R, (k // cols) * R))
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)
    written = [out]
    if gif:
        all_views = render_frames(task, env_textures, poses, R, texture_filter)  # [T+1, R, R, 3]
        images = []
        for t, view in enumerate(all_views):
            img = Image.new("RGB", (2 * R, R))
            img.paste(Image.fromarray(view), (0, 0))
            img.paste(_draw_map(task, poses[: t + 1], R, []), (R, 0))
            images.append(img)
        gif_path = out.with_suffix(".gif")
        images[0].save(gif_path, save_all=True, append_images=images[1:], duration=250, loop=0)
        written.append(gif_path)
    return written


def _show_maze_cmd(a: argparse.Namespace) -> None:
    kw = given(a, {k: k for k in ("steps", "resolution", "frames", "texture_filter")})
    for path in show_maze(a.seed, a.out, gif=a.gif, **kw):
        print(f"wrote {path}")


_FN = "l2world.envs.maze.show:show_maze."


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add `show` (with sub-subcommand `maze`) to an argparse subparsers object."""
    s = subparsers.add_parser("show", help="pictures of an environment")
    what = s.add_subparsers(dest="what", required=True)
    m = what.add_parser("maze", help="the noise-0 oracle touring one sampled maze")
    m.add_argument("--seed", type=int, default=0, help="task sampler seed (and tour order)")
    m.add_argument("--out", required=True, metavar="FILE.png", help="PNG to write")
    m.add_argument("--gif", action="store_true", help="also write FILE.gif, one image per step")
    m.add_argument("--steps", type=int,
                   help=default_help("oracle steps (default {})", _FN + "steps"))
    m.add_argument("--resolution", type=int, help=default_help(
        "first-person frame side, 32..512 (default {})", _FN + "resolution"))
    m.add_argument("--frames", type=int, help=default_help(
        "first-person frames in the PNG (default {})", _FN + "frames"))
    m.add_argument("--texture-filter", choices=TEXTURE_FILTERS,
                   help="texture lookup: mip (filtered, default) or nearest (the old renderer)")
    m.set_defaults(func=_show_maze_cmd)
    return s
