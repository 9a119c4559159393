"""Filtered ("mip") texture lookups of the maze renderer against the nearest-texel ones."""

import numpy as np
import pytest

from l2world.envs.errors import EnvError
from l2world.envs.maze import sample_task
from l2world.envs.maze.render import render_frames, texture_atlas
from l2world.envs.maze.textures import make_textures, mip_atlas, mip_levels


def test_mip_atlas_levels_are_block_means():
    rng = np.random.default_rng(0)
    tex = rng.integers(0, 256, (3, 16, 16, 3), dtype=np.uint8)
    atlas = mip_atlas(tex)
    assert atlas.shape == (3, 16, 32, 3) and mip_levels(16) == 5 and mip_levels(12) == 3
    np.testing.assert_array_equal(atlas[:, :, :16], tex)
    offset = 16
    for level in range(1, 5):
        k, size = 2 ** level, 16 >> level
        naive = np.zeros((3, size, size, 3))
        for r in range(size):
            for c in range(size):
                naive[:, r, c] = tex[:, r * k:(r + 1) * k, c * k:(c + 1) * k].reshape(3, -1, 3).mean(1)
        np.testing.assert_array_equal(atlas[:, :size, offset:offset + size],
                                      np.floor(naive + 0.5).astype(np.uint8))
        offset += size
    assert atlas[:, :, offset:].max() == 0  # nothing beyond the last level


def _checker_textures(n=96, size=64):
    """Every texture a one-texel black/white checker: the worst case for aliasing."""
    yy, xx = np.mgrid[0:size, 0:size]
    tex = np.repeat((((yy + xx) % 2) * 255).astype(np.uint8)[None, ..., None], 3, axis=3)
    out = np.ascontiguousarray(np.broadcast_to(tex, (n, size, size, 3)))
    out.setflags(write=False)
    return out


def test_flat_textures_render_the_same_in_both_modes():
    tex = np.ascontiguousarray(np.broadcast_to(
        np.arange(96, dtype=np.uint8)[:, None, None, None] * 2, (96, 64, 64, 3)))
    task = sample_task(seed=3)
    pose = np.array([task.start])
    for res in (32, 64):
        np.testing.assert_array_equal(render_frames(task, tex, pose, res),
                                      render_frames(task, tex, pose, res, "nearest"))


def test_mip_removes_moire_and_shimmer():
    task, tex = sample_task(seed=3), _checker_textures()
    x, y, h = task.start
    poses = np.array([[x, y, h], [x + 0.01, y + 0.007, h + 0.002]])  # a tiny camera move
    for res in (32, 64):
        near = render_frames(task, tex, poses, res, "nearest").astype(float)
        mip = render_frames(task, tex, poses, res, "mip").astype(float)
        # far floor/ceiling and far walls: nearest jumps between black and white texels, mip
        # shows (close to) the mean grey, steadily from frame to frame
        assert np.abs(mip[0] - mip[1]).mean() < 0.5 * np.abs(near[0] - near[1]).mean()
        assert mip[0].std() < 0.6 * near[0].std()


def test_bad_filter_and_atlas_cache():
    task, tex = sample_task(seed=3), make_textures()
    with pytest.raises(EnvError, match="texture_filter"):
        render_frames(task, tex, np.array([task.start]), 32, "linear")
    a1, levels = texture_atlas(tex, "mip")
    assert levels == 7 and texture_atlas(tex, "mip")[0] is a1  # built once, cached
    assert texture_atlas(tex, "nearest") == (tex, 1)
