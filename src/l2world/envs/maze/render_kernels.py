"""Numba kernels of the maze ray caster. ``render.py`` holds the Python API and the docs of the
camera model; this file only turns padded per-maze arrays into pixels.

Shapes: B mazes (one pose each), n cells a side (padded), H x W pixels, N textures of S x S,
given as an atlas [N, S, S or 2S, 3] of `levels` mip levels (``textures.mip_atlas``; levels = 1
is the plain textures, nearest texel).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

MAX_LAYERS = 64  # light-wall crossings kept per column; farther ones are dropped


@njit(cache=True, inline="always")
def _frac(x):
    return x - math.floor(x)


@njit(cache=True, inline="always")
def _texel(x, size):
    """Texel index of coordinate x (metres) on a texture that tiles every 1 m."""
    i = int(_frac(x) * size)
    return size - 1 if i >= size else i


@njit(cache=True, inline="always")
def _level(footprint, levels):
    """Mip level whose texels best match a pixel covering `footprint` level-0 texels:
    round(log2(footprint)), clipped to [0, levels - 1]."""
    lv = 0
    t = 1.4142135623730951
    while lv < levels - 1 and footprint >= t:
        lv += 1
        t *= 2.0
    return lv


@njit(cache=True, inline="always")
def _fog_weight(dist, fog_near, fog_far):
    if dist <= fog_near:
        return 0.0
    if dist >= fog_far:
        return 1.0
    return (dist - fog_near) / (fog_far - fog_near)


@njit(cache=True)
def _cast_column(grid, omask, px, py, rdx, rdy, cs, lay_d, lay_k):
    """DDA from (px, py) metres along the unnormalised ray (rdx, rdy) whose forward component is 1,
    so ray parameters are perpendicular distances. Returns (wall distance m, side, hit row, hit
    col, layer count); side 0 = crossed a line x = const. Light-wall crossings before (and on) the
    wall face go to lay_d (distance m) and lay_k (flat index of the object cell), near to far."""
    n = grid.shape[0]
    posx = px / cs
    posy = py / cs
    mc = int(math.floor(posx))
    mr = int(math.floor(posy))
    ddx = abs(1.0 / rdx) if rdx != 0.0 else 1e30
    ddy = abs(1.0 / rdy) if rdy != 0.0 else 1e30
    if rdx < 0.0:
        stepx = -1
        sdx = (posx - mc) * ddx
    else:
        stepx = 1
        sdx = (mc + 1.0 - posx) * ddx
    if rdy < 0.0:
        stepy = -1
        sdy = (posy - mr) * ddy
    else:
        stepy = 1
        sdy = (mr + 1.0 - posy) * ddy
    nl = 0
    t = 0.0
    side = 0
    for _ in range(4 * n + 4):
        if sdx < sdy:
            t = sdx
            sdx += ddx
            nc = mc + stepx
            nr = mr
            side = 0
        else:
            t = sdy
            sdy += ddy
            nr = mr + stepy
            nc = mc
            side = 1
        inside = 0 <= mr < n and 0 <= mc < n
        if inside and omask[mr, mc] and nl < MAX_LAYERS:
            lay_d[nl] = t * cs
            lay_k[nl] = mr * n + mc
            nl += 1
        if nr < 0 or nr >= n or nc < 0 or nc >= n:
            return t * cs, side, -1, -1, nl  # left the grid: drawn as wall texture 0
        if grid[nr, nc] != 0:
            return t * cs, side, nr, nc, nl
        if omask[nr, nc] and nl < MAX_LAYERS:
            lay_d[nl] = t * cs
            lay_k[nl] = nr * n + nc
            nl += 1
        mr = nr
        mc = nc
    return t * cs, side, -1, -1, nl


@njit(cache=True)
def _render_one(grid, wtex, omask, orgb, gtex, ctex, cs, ch, camh, fov, textures, levels, px, py,
                th, fog_rgb, fog_near, fog_far, alpha, out):
    """Fill out [H, W, 3] with the view of one maze from pose (px, py, th).

    Footprints (level-0 texels per pixel, for the mip level): wall d / f per row and
    d / (f |D_side|) per column (D_side the ray component along the wall normal; exact, as
    screen-right is a unit vector); floor/ceiling t / f per column and t^2 |D| / (h f) per row,
    h the camera's height above that plane; the larger of the two (isotropic)."""
    H, W = out.shape[0], out.shape[1]
    n = grid.shape[0]
    size = textures.shape[1]
    focal = 0.5 * W / math.tan(0.5 * fov)
    fx, fy = math.cos(th), math.sin(th)
    rx, ry = math.sin(th), -math.cos(th)  # screen-right; heading grows to the left
    # perpendicular distance of the floor (dy > 0) or ceiling (dy < 0) seen by each row
    rowdist = np.empty(H)
    rowfp = np.empty(H)  # floor/ceiling footprint across columns, texels
    rowratio = np.empty(H)  # t / h: the along-row footprint is rowfp * rowratio * |D|
    for r in range(H):
        dy = r + 0.5 - 0.5 * H
        hgt = camh if dy > 0.0 else ch - camh
        rowdist[r] = hgt * focal / abs(dy)
        rowfp[r] = size * rowdist[r] / focal
        rowratio[r] = rowdist[r] / hgt
    lay_d = np.empty(MAX_LAYERS)
    lay_k = np.empty(MAX_LAYERS, np.int64)
    lay_c = np.empty((MAX_LAYERS, 3))
    fr, fg, fb = fog_rgb[0], fog_rgb[1], fog_rgb[2]
    for col in range(W):
        s = (col + 0.5 - 0.5 * W) / focal
        rdx = fx + rx * s
        rdy = fy + ry * s
        raylen = math.sqrt(rdx * rdx + rdy * rdy)
        d, side, hr, hc, nl = _cast_column(grid, omask, px, py, rdx, rdy, cs, lay_d, lay_k)
        d = max(d, 1e-6)
        if side == 0:
            u = py + d * rdy
            shade = abs(rdx) / raylen
            across = abs(rdx)
        else:
            u = px + d * rdx
            shade = abs(rdy) / raylen
            across = abs(rdy)
        lw = 0
        if levels > 1:
            lw = _level(size * d / focal / min(1.0, max(across, 1e-9)), levels)
        wsize = size >> lw
        woff = 0 if lw == 0 else 2 * size - (size >> (lw - 1))
        shade = 0.3 + 0.7 * shade  # paper's renderer: |cos|; here an ambient floor keeps grazing walls visible
        ti = wtex[hr, hc] if hr >= 0 else 0
        ti = max(ti, 0)
        tu = woff + _texel(u, wsize)
        wfog = _fog_weight(d * raylen, fog_near, fog_far)
        for j in range(nl):
            w = _fog_weight(lay_d[j] * raylen, fog_near, fog_far)
            rr, cc = lay_k[j] // n, lay_k[j] % n
            for ch3 in range(3):
                lay_c[j, ch3] = alpha * ((1.0 - w) * orgb[rr, cc, ch3] + w * fog_rgb[ch3])
        for r in range(H):
            dy = r + 0.5 - 0.5 * H
            z = camh - dy * d / focal
            if 0.0 <= z <= ch:
                tv = wsize - 1 - _texel(z, wsize)
                gain = shade * (1.0 - wfog)
                cr = gain * textures[ti, tv, tu, 0] + wfog * fr
                cg = gain * textures[ti, tv, tu, 1] + wfog * fg
                cb = gain * textures[ti, tv, tu, 2] + wfog * fb
            else:
                dist = rowdist[r]
                tex = gtex if dy > 0.0 else ctex
                wx = px + dist * rdx
                wy = py + dist * rdy
                lf = 0
                if levels > 1:
                    lf = _level(rowfp[r] * max(1.0, rowratio[r] * raylen), levels)
                fsize = size >> lf
                tr = _texel(wy, fsize)
                tc = (0 if lf == 0 else 2 * size - (size >> (lf - 1))) + _texel(wx, fsize)
                w = _fog_weight(dist * raylen, fog_near, fog_far)
                gain = 1.0 - w
                cr = gain * textures[tex, tr, tc, 0] + w * fr
                cg = gain * textures[tex, tr, tc, 1] + w * fg
                cb = gain * textures[tex, tr, tc, 2] + w * fb
            for j in range(nl - 1, -1, -1):  # far to near
                zj = camh - dy * lay_d[j] / focal
                if 0.0 <= zj <= ch:
                    cr = (1.0 - alpha) * cr + lay_c[j, 0]
                    cg = (1.0 - alpha) * cg + lay_c[j, 1]
                    cb = (1.0 - alpha) * cb + lay_c[j, 2]
            out[r, col, 0] = min(255, int(cr + 0.5))
            out[r, col, 1] = min(255, int(cg + 0.5))
            out[r, col, 2] = min(255, int(cb + 0.5))


@njit(cache=True, parallel=True)
def render_batch_kernel(grids, wall_tex, obj_mask, obj_rgb, ground, ceil, cell_size, ceil_h,
                        cam_h, fov, textures, levels, poses, fog_rgb, fog_near, fog_far, alpha,
                        out):
    """out [B, H, W, 3] uint8 <- B mazes, each seen from its own pose; threads split over B."""
    for b in prange(out.shape[0]):
        _render_one(grids[b], wall_tex[b], obj_mask[b], obj_rgb[b], ground[b], ceil[b],
                    cell_size[b], ceil_h[b], cam_h[b], fov[b], textures, levels,
                    poses[b, 0], poses[b, 1], poses[b, 2], fog_rgb, fog_near, fog_far, alpha,
                    out[b])


@njit(cache=True)
def render_batch_serial(grids, wall_tex, obj_mask, obj_rgb, ground, ceil, cell_size, ceil_h,
                        cam_h, fov, textures, levels, poses, fog_rgb, fog_near, fog_far, alpha,
                        out):
    """`render_batch_kernel` on the calling thread only (same pixels): a parallel kernel's
    threading layer costs ~0.5 s to load per process, which a one-thread pool worker skips."""
    for b in range(out.shape[0]):
        _render_one(grids[b], wall_tex[b], obj_mask[b], obj_rgb[b], ground[b], ceil[b],
                    cell_size[b], ceil_h[b], cam_h[b], fov[b], textures, levels,
                    poses[b, 0], poses[b, 1], poses[b, 2], fog_rgb, fog_near, fog_far, alpha,
                    out[b])
