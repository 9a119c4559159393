"""Procedural textures for the maze: deterministic, tileable, no downloads.

paper/Xenoverse: 87 photographs of 256 x 256 with no stated licence; here: `n` (default 96)
images made from eight families (bricks, tiles, planks, value noise, stripes, checker, dots,
waves) with random colours and parameters. Every family is periodic on the image, so a texture
tiles seamlessly (the renderer repeats it every metre).
"""

from __future__ import annotations

import functools

import numpy as np

from l2world.envs.errors import EnvError

MIN_DISTANCE = 12.0
"""Least mean absolute difference (uint8 units) between any two textures of one set."""


def _colours(rng: np.random.Generator, k: int) -> np.ndarray:
    """float `[k, 3]` random colours in [0, 255]; the first two far apart so patterns show."""
    base = rng.uniform(20, 235, size=3)
    out = [base]
    for _ in range(k - 1):
        offset = rng.uniform(40, 110, size=3) * rng.choice((-1, 1), size=3)
        out.append(np.clip(base + offset, 0, 255))
    return np.stack(out)


def _value_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """float `[size, size]` in [0, 1]: periodic bilinear value noise on a `cells` lattice."""
    lattice = rng.uniform(size=(cells, cells))
    t = np.arange(size) * cells / size
    i0 = np.floor(t).astype(int)
    f = t - i0
    f = f * f * (3 - 2 * f)  # smoothstep, so lattice lines do not show
    i1 = (i0 + 1) % cells
    rows = lattice[i0] * (1 - f)[:, None] + lattice[i1] * f[:, None]
    return rows[:, i0] * (1 - f)[None, :] + rows[:, i1] * f[None, :]


def _fractal(rng: np.random.Generator, size: int) -> np.ndarray:
    octaves = [_value_noise(rng, size, c) * 0.5**i for i, c in enumerate((4, 8, 16, 32))]
    v = sum(octaves)
    return (v - v.min()) / (np.ptp(v) + 1e-9)


def _mix(mask: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`[size, size, 3]`: colour `a` where mask = 0, `b` where mask = 1."""
    return a * (1 - mask[..., None]) + b * mask[..., None]


def _bricks(rng, size, yy, xx):
    rows = int(rng.choice((4, 8)))
    cols = rows // 2
    h, w = size / rows, size / cols
    mortar = rng.uniform(0.06, 0.14)
    r = np.floor(yy / h)
    x = (xx + (r % 2) * w / 2) % size
    edge = np.minimum(yy % h, h - yy % h) < mortar * h
    edge |= np.minimum(x % w, w - x % w) < mortar * w
    c = _colours(rng, 2)
    tone = 0.85 + 0.3 * _value_noise(rng, size, rows)
    return _mix(edge.astype(float), c[0] * tone[..., None], c[1])


def _tiles(rng, size, yy, xx):
    k = int(rng.choice((2, 4, 8)))
    s = size / k
    grout = rng.uniform(0.04, 0.1) * s
    edge = (np.minimum(yy % s, s - yy % s) < grout) | (np.minimum(xx % s, s - xx % s) < grout)
    c = _colours(rng, 2)
    return _mix(edge.astype(float), c[0] * (0.9 + 0.2 * _fractal(rng, size))[..., None], c[1])


def _planks(rng, size, yy, xx):
    k = int(rng.choice((2, 4, 8)))
    s = size / k
    grain = np.sin(2 * np.pi * (xx / size * rng.integers(8, 24) + 2 * _fractal(rng, size)))
    seam = (np.minimum(yy % s, s - yy % s) < 1.0).astype(float)
    c = _colours(rng, 3)
    body = _mix(0.5 + 0.5 * grain, c[0], c[1])
    return _mix(seam, body, c[2])


def _noise(rng, size, yy, xx):
    c = _colours(rng, 2)
    return _mix(_fractal(rng, size), c[0], c[1])


def _stripes(rng, size, yy, xx):
    fy, fx = int(rng.integers(0, 5)), int(rng.integers(1, 9))
    phase = 2 * np.pi * (fx * xx + fy * yy) / size
    sharp = rng.uniform(1, 8)
    c = _colours(rng, 2)
    return _mix(0.5 + 0.5 * np.tanh(sharp * np.sin(phase)), c[0], c[1])


def _checker(rng, size, yy, xx):
    k = int(rng.choice((2, 4, 8, 16)))
    s = size / k
    c = _colours(rng, 2)
    return _mix(((np.floor(yy / s) + np.floor(xx / s)) % 2).astype(float), c[0], c[1])


def _dots(rng, size, yy, xx):
    k = int(rng.choice((2, 4, 8)))
    s = size / k
    radius = rng.uniform(0.15, 0.4) * s
    d = np.hypot(yy % s - s / 2, xx % s - s / 2)
    c = _colours(rng, 2)
    return _mix((d < radius).astype(float), c[0], c[1])


def _waves(rng, size, yy, xx):
    f = int(rng.integers(2, 8))
    bend = rng.uniform(1, 4)
    v = np.sin(2 * np.pi * (f * yy / size + bend * np.sin(2 * np.pi * xx / size) / f))
    c = _colours(rng, 2)
    return _mix(0.5 + 0.5 * v, c[0], c[1])


FAMILIES = (_bricks, _tiles, _planks, _noise, _stripes, _checker, _dots, _waves)


@functools.lru_cache(maxsize=8)
def make_textures(n: int = 96, size: int = 64, seed: int = 0) -> np.ndarray:
    """uint8 `[n, size, size, 3]`, read-only and cached; texture i has family i mod 8.

    A candidate within `MIN_DISTANCE` of an earlier texture is redrawn, so all are distinct.
    """
    if n < 1 or size < 8:
        raise EnvError(f"need n >= 1 and size >= 8, got n={n}, size={size}")
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    out = np.empty((n, size, size, 3), dtype=np.uint8)
    for i in range(n):
        for _ in range(100):
            tex = np.clip(FAMILIES[i % len(FAMILIES)](rng, size, yy, xx), 0, 255).astype(np.uint8)
            if i == 0:
                break
            diff = np.abs(out[:i].astype(np.int16) - tex[None]).mean(axis=(1, 2, 3))
            if diff.min() >= MIN_DISTANCE:
                break
        out[i] = tex
    out.setflags(write=False)
    return out


TEXTURE_FILTERS = ("mip", "nearest")
"""Texture lookup modes of the renderer: "mip" (box-filtered level chosen by the pixel's
footprint, the default) or "nearest" (the level-0 texel, the renderer before filtering)."""


def mip_atlas(textures: np.ndarray) -> np.ndarray:
    """uint8 `[N, S, 2S, 3]`: level 0 (the textures) in columns [0, S), and level l >= 1, the
    box average of 2^l x 2^l texel blocks (rounded), at rows [0, S >> l), columns
    [S (2 - 2^(1-l)), + S >> l); levels stop where S >> l is 1 or odd. Unused texels are 0."""
    textures = np.asarray(textures)
    n, s = textures.shape[0], textures.shape[1]
    atlas = np.zeros((n, s, 2 * s, 3), np.uint8)
    atlas[:, :, :s] = textures
    level, size, offset = textures.astype(np.float64), s, s
    while size % 2 == 0 and size > 1:
        size //= 2  # each level averages 2x2 of the previous: the same as 2^l blocks of level 0
        level = level.reshape(n, size, 2, size, 2, 3).mean(axis=(2, 4))
        atlas[:, :size, offset:offset + size] = np.floor(level + 0.5).astype(np.uint8)
        offset += size
    return atlas


def mip_levels(size: int) -> int:
    """Number of levels `mip_atlas` stores for textures of side `size` (1 = level 0 only)."""
    levels = 1
    while size % 2 == 0 and size > 1:
        size //= 2
        levels += 1
    return levels
