"""First-person renderer of the procedural 3-D maze: a numba ray caster (``render_kernels.py``).

Camera model (docs/maze-render.md has the derivation):

- pose (x, y, heading) in metres / radians; heading 0 looks along +x, pi/2 along +y; the screen's
  right-hand direction is (sin h, -cos h), so a growing heading turns the view to the left.
- pinhole camera, no pitch: focal f = (W / 2) / tan(fov / 2) pixels, the same vertically, so
  pixels are square; the horizon is between rows H/2 - 1 and H/2.
- column c casts one DDA ray along forward + right * (c + 0.5 - W/2) / f; a wall at perpendicular
  distance d spans rows H/2 - f (ceiling_height - camera_height) / d .. H/2 + f camera_height / d.
- floor and ceiling are cast per pixel; walls get |cos| shading with an ambient floor of 0.3;
  everything fades linearly to FOG_RGB between FOG_NEAR and FOG_FAR metres (horizontal range).
- object ("light wall") cells: every crossing of such a cell's boundary up to the wall hit blends
  the object's colour at LIGHT_ALPHA over what lies behind, far to near, floor to ceiling.

Textures: uint8 [N, S, S, 3]; walls, floor and ceiling tile every 1 m. `texture_filter="mip"`
(default) samples the box-filtered mip level whose texels best match the pixel's footprint (one
level per wall column, one per floor pixel; nearest texel within the level), so far floors and
walls show their mean colour instead of moire; `"nearest"` samples level 0 (the renderer before
filtering, bit for bit).
"""

from __future__ import annotations

import weakref

import numpy as np

from l2world.envs.errors import EnvError
from l2world.envs.maze.render_kernels import render_batch_kernel, render_batch_serial
from l2world.envs.maze.textures import TEXTURE_FILTERS, mip_atlas, mip_levels

FOG_NEAR = 6.0  # m: no fog up to here
FOG_FAR = 12.0  # m: only fog from here on
FOG_RGB = (0.0, 0.0, 0.0)
LIGHT_ALPHA = 0.3  # opacity of one light wall


def task_arrays(task) -> dict:
    """A task object (attributes grid, wall_texture, ..., objects) as the kernel's arrays for one
    maze: grid/wall_tex/obj_mask [n, n], obj_rgb [n, n, 3], scalars for the rest."""
    grid = np.ascontiguousarray(task.grid, dtype=np.int8)
    n = grid.shape[0]
    if grid.ndim != 2 or grid.shape[1] != n:
        raise ValueError(f"grid must be square [n, n], got {grid.shape}")
    obj_mask = np.zeros((n, n), np.bool_)
    obj_rgb = np.zeros((n, n, 3), np.float64)
    for row, col, r, g, b in task.objects:
        obj_mask[int(row), int(col)] = True
        obj_rgb[int(row), int(col)] = (r, g, b)
    return dict(
        grid=grid,
        wall_tex=np.ascontiguousarray(task.wall_texture, dtype=np.int32),
        obj_mask=obj_mask,
        obj_rgb=obj_rgb,
        ground=int(task.ground_texture),
        ceil=int(task.ceiling_texture),
        cell_size=float(task.cell_size),
        ceil_h=float(task.ceiling_height),
        cam_h=float(task.camera_height),
        fov=float(task.fov),
    )


def stack_task_arrays(tasks) -> dict:
    """task_arrays of several tasks stacked to batch arrays [B, ...], grids padded with walls to
    the largest n (padding is unreachable behind the border walls)."""
    parts = [task_arrays(t) for t in tasks]
    n = max(p["grid"].shape[0] for p in parts)
    B = len(parts)
    out = dict(
        grids=np.ones((B, n, n), np.int8),
        wall_tex=np.zeros((B, n, n), np.int32),
        obj_mask=np.zeros((B, n, n), np.bool_),
        obj_rgb=np.zeros((B, n, n, 3), np.float64),
    )
    for b, p in enumerate(parts):
        m = p["grid"].shape[0]
        out["grids"][b, :m, :m] = p["grid"]
        out["wall_tex"][b, :m, :m] = p["wall_tex"]
        out["obj_mask"][b, :m, :m] = p["obj_mask"]
        out["obj_rgb"][b, :m, :m] = p["obj_rgb"]
    for key in ("ground", "ceil", "cell_size", "ceil_h", "cam_h", "fov"):
        out[key] = np.array([p[key] for p in parts])
    return out


_ATLASES: dict[int, tuple] = {}  # id(read-only textures) -> (weakref, atlas)


def texture_atlas(textures: np.ndarray, texture_filter: str = "mip") -> tuple[np.ndarray, int]:
    """(atlas [N, S, S or 2S, 3], levels) the kernel samples for `texture_filter`; the atlas of
    read-only textures (as `make_textures` returns) is built once and cached."""
    if texture_filter not in TEXTURE_FILTERS:
        raise EnvError(f"texture_filter: must be one of {', '.join(TEXTURE_FILTERS)}, "
                       f"got {texture_filter!r}")
    levels = mip_levels(textures.shape[1])
    if texture_filter == "nearest" or levels == 1:
        return textures, 1
    if textures.flags.writeable:
        return mip_atlas(textures), levels
    hit = _ATLASES.get(id(textures))
    if hit is None or hit[0]() is not textures:
        hit = _ATLASES[id(textures)] = (weakref.ref(textures), mip_atlas(textures))
    return hit[1], levels


def prepare_batch(grids, wall_tex, ground, ceil, cell_size, ceil_h, cam_h, fov, obj_mask,
                  obj_rgb, textures, texture_filter: str = "mip") -> tuple:
    """The kernel's arguments for B mazes (checked, contiguous, texture atlas built), to be
    passed to `render_prepared` once per set of poses (`MazeBatch` prepares once per batch).
    Arguments as `render_batch`."""
    grids = np.ascontiguousarray(grids, dtype=np.int8)
    B, n = grids.shape[0], grids.shape[1]
    if grids.shape != (B, n, n):
        raise ValueError(f"grids must be [B, n, n], got {grids.shape}")
    textures = np.ascontiguousarray(textures, dtype=np.uint8)
    if textures.ndim != 4 or textures.shape[1] != textures.shape[2] or textures.shape[3] != 3:
        raise ValueError(f"textures must be uint8 [N, S, S, 3], got {textures.shape}")
    atlas, levels = texture_atlas(textures, texture_filter)

    def vec(x, dtype):
        return np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=dtype), (B,)))

    return (grids, np.ascontiguousarray(wall_tex, dtype=np.int32),
            np.ascontiguousarray(obj_mask, dtype=np.bool_),
            np.ascontiguousarray(obj_rgb, dtype=np.float64),
            vec(ground, np.int64), vec(ceil, np.int64), vec(cell_size, np.float64),
            vec(ceil_h, np.float64), vec(cam_h, np.float64), vec(fov, np.float64), atlas, levels)


def render_prepared(args: tuple, poses, H: int, W: int, out=None,
                    parallel: bool = True) -> np.ndarray:
    """B mazes prepared by `prepare_batch`, poses [B, 3] -> uint8 [B, H, W, 3]; with
    `parallel` numba's threads split the batch, else the calling thread renders it all (the
    same pixels, and no threading layer to load: what one-thread pool workers want)."""
    B = args[0].shape[0]
    poses = np.ascontiguousarray(poses, dtype=np.float64).reshape(-1, 3)
    if poses.shape[0] != B:
        raise ValueError(f"{poses.shape[0]} poses for {B} mazes")
    if not (1 <= H <= 4096 and 1 <= W <= 4096):
        raise ValueError(f"bad resolution {H}x{W}")
    if out is None:
        out = np.empty((B, H, W, 3), np.uint8)
    kernel = render_batch_kernel if parallel else render_batch_serial
    kernel(*args, poses, np.asarray(FOG_RGB, np.float64), FOG_NEAR, FOG_FAR, LIGHT_ALPHA, out)
    return out


def render_batch(grids, wall_tex, ground, ceil, cell_size, ceil_h, cam_h, fov, obj_mask, obj_rgb,
                 textures, poses, H: int, W: int, out=None,
                 texture_filter: str = "mip") -> np.ndarray:
    """B different mazes, one pose each -> uint8 [B, H, W, 3].

    grids/wall_tex/obj_mask [B, n, n] (0 free, 1 wall / texture index / object cell),
    obj_rgb [B, n, n, 3] (0..255), ground/ceil/cell_size/ceil_h/cam_h/fov [B],
    textures uint8 [N, S, S, 3], poses [B, 3] (x m, y m, heading rad); texture_filter "mip" or
    "nearest" (module docstring)."""
    args = prepare_batch(grids, wall_tex, ground, ceil, cell_size, ceil_h, cam_h, fov, obj_mask,
                         obj_rgb, textures, texture_filter)
    return render_prepared(args, poses, H, W, out)


def render_frames(task, textures, poses, resolution: int,
                  texture_filter: str = "mip") -> np.ndarray:
    """Views of one task from poses [B, 3] -> uint8 [B, resolution, resolution, 3]."""
    if not 32 <= int(resolution) <= 512:
        raise EnvError(f"resolution must be in 32..512, got {resolution}")
    a = task_arrays(task)
    poses = np.ascontiguousarray(poses, dtype=np.float64).reshape(-1, 3)
    B = poses.shape[0]

    def rep(x):
        return np.broadcast_to(x, (B,) + np.shape(x))

    return render_batch(
        rep(a["grid"]), rep(a["wall_tex"]), a["ground"], a["ceil"], a["cell_size"], a["ceil_h"],
        a["cam_h"], a["fov"], rep(a["obj_mask"]), rep(a["obj_rgb"]), textures, poses,
        int(resolution), int(resolution), texture_filter=texture_filter,
    )
