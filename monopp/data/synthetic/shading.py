"""Textures and shading: the colour of a ray hit, band-limited to the pixel footprint.

One shader per material (road with lane markings, sidewalk tiles, curbs and poles, walls with
bricks, floor bands and windows, car bodies and cabins), fractal value noise, and the sky
gradient. ``_shade`` computes each hit's point and filter widths in the primitive's own frame
(from ray differentials) and dispatches on the material.

Textures live in world coordinates (in the box's own frame for moving cars), so a surface
looks the same from every frame. Shading is fixed Lambertian (one sun direction, no
shadows), and there is no per-frame noise unless ``brightness_jitter`` is set (one global
gain per frame). Textures are band-limited to the pixel footprint, computed per pixel and per
texture axis from ray differentials: stripes, bricks, tiles, windows and markings are box-
filtered over 1.5 footprints, and each value-noise octave fades out as its lattice spacing
shrinks from 3 to 1.5 footprints (octaves elongated along the road keep detail at grazing
angles). Frames are thus not aliased at any size (640x192 down to 128x64 and below) and
bilinear resampling reproduces them; ``supersample`` adds s x s colour rays per pixel (the
filter shrinks by s; geometry always comes from the single ray through the pixel centre).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from monopp.data.synthetic.world import (
    _M_BODY,
    _M_CABIN,
    _M_CURB,
    _M_POLE,
    _M_ROAD,
    _M_SIDEWALK,
    _M_WALL,
    _NOISE_SIZE,
    _OCTAVES,
    _World,
)

_FILTER = 1.5  # texture filter width in pixel footprints (sharpness vs. resampling error)
# Standard deviation of one value-noise octave (smoothstep-interpolated uniform lattice).
_OCTAVE_STD = 0.17


@dataclass
class _Hits:
    """Per-hit quantities in the primitive's own frame (flat arrays)."""

    inst: np.ndarray
    axis: np.ndarray
    p: tuple[np.ndarray, np.ndarray, np.ndarray]  # local hit point
    fp: tuple[np.ndarray, np.ndarray, np.ndarray]  # filter width along the local axes
    world_y: np.ndarray

    def take(self, idx: np.ndarray) -> _Hits:
        return _Hits(
            self.inst[idx],
            self.axis[idx],
            tuple(a[idx] for a in self.p),
            tuple(a[idx] for a in self.fp),
            self.world_y[idx],
        )


def _value_noise(table: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    fa, fb = np.floor(a), np.floor(b)
    sa, sb = a - fa, b - fb
    sa = sa * sa * (3.0 - 2.0 * sa)
    sb = sb * sb * (3.0 - 2.0 * sb)
    mask = _NOISE_SIZE - 1
    ia = fa.astype(np.int64) & mask
    ib = fb.astype(np.int64) & mask
    ia1 = (ia + 1) & mask
    row0 = ib * _NOISE_SIZE
    row1 = ((ib + 1) & mask) * _NOISE_SIZE
    v00, v01 = table[row0 + ia], table[row0 + ia1]
    v10, v11 = table[row1 + ia], table[row1 + ia1]
    top = v00 + sa * (v01 - v00)
    bottom = v10 + sa * (v11 - v10)
    return top + sb * (bottom - top)


def _noise(world: _World, s, t, fs, ft, inst) -> np.ndarray:
    """Band-limited fractal value noise with unit std (all octaves on); s: foreshortened axis."""
    off = world.prim_offset[inst]
    total = np.zeros_like(s)
    norm = 0.0
    for (gs, gt, amp), (oa, ob) in zip(_OCTAVES, world.octave_offsets, strict=True):
        norm += amp * amp
        w = np.clip(gs / fs - 1.0, 0.0, 1.0) * np.clip(gt / ft - 1.0, 0.0, 1.0)
        if not w.any():
            continue
        val = _value_noise(world.noise, s / gs + (oa + off[:, 0]), t / gt + (ob + off[:, 1]))
        total += (amp * w) * (val - 0.5)
    return total / (_OCTAVE_STD * math.sqrt(norm))


def _interval(x, w, a, b):
    """Box-filtered indicator of [a, b] (filter width w)."""
    lo, hi = x - w / 2, x + w / 2
    return (np.clip(hi - a, 0.0, b - a) - np.clip(lo - a, 0.0, b - a)) / w


def _pulses(x, w, period, start, width):
    """Box-filtered indicator of the periodic intervals [start + n period, + width)."""

    def integral(y):
        q = np.floor((y - start) / period)
        return q * width + np.minimum(y - start - q * period, width)

    return (integral(x + w / 2) - integral(x - w / 2)) / w


def _mix(a, b, m):
    return a + (b - a) * m[:, None]


def _shade_road(world, h):
    x, z = h.p[0], h.p[2]
    fx, fz = h.fp[0], h.fp[2]
    n = _noise(world, z, x, fz, fx, h.inst)
    base = world.prim_colour[h.inst] * (1.0 + 0.25 * n)[:, None]
    paint = np.zeros_like(x)
    for xm, half, dashed, period, dash, phase in world.markings:
        m = _interval(x, fx, xm - half, xm + half)
        if dashed:
            m = m * _pulses(z, fz, period, phase, dash)
        paint = np.maximum(paint, m)
    white = np.array([0.86, 0.86, 0.82]) * (1.0 + 0.05 * n)[:, None]
    return _mix(base, white, paint)


def _shade_sidewalk(world, h):
    x, z = h.p[0], h.p[2]
    fx, fz = h.fp[0], h.fp[2]
    n = _noise(world, z, x, fz, fx, h.inst)
    gx = _pulses(x, fx, 0.6, 0.0, 0.03)
    gz = _pulses(z, fz, 0.6, 0.0, 0.03)
    groove = 1.0 - (1.0 - gx) * (1.0 - gz)
    return world.prim_colour[h.inst] * ((1.0 + 0.2 * n) * (1.0 - 0.35 * groove))[:, None]


def _shade_plain(world, h, contrast):
    s, t, fs, ft = _face_coords(h)
    n = _noise(world, s, t, fs, ft, h.inst)
    return world.prim_colour[h.inst] * (1.0 + contrast * n)[:, None]


def _face_coords(h):
    """(s, t, fs, ft): s horizontal along the face (z for x-faces, x for z-faces), t vertical."""
    px, py, pz = h.p
    fx, fy, fz = h.fp
    s = np.where(h.axis == 0, pz, px)
    fs = np.where(h.axis == 0, fz, fx)
    t = np.where(h.axis == 1, pz, py)
    ft = np.where(h.axis == 1, fz, fy)
    return s, t, fs, ft


def _shade_wall(world, h):
    s, t, fs, ft = _face_coords(h)
    inst = h.inst
    prm = world.prim_params[inst]
    half = world.prim_half[inst]
    n = _noise(world, s, t, fs, ft, inst)
    colour = world.prim_colour[inst]
    # Coordinates from the box's lower corner: horizontal along the face, height above base.
    hor = s + np.where(h.axis == 0, half[:, 2], half[:, 0])
    up = half[:, 1] - h.p[1]
    vertical = h.axis != 1
    bay, win_w, floor_h, win_h, sill, brick, bay_off = (prm[:, i] for i in range(7))
    wall = colour * (1.0 + 0.18 * n)[:, None]
    # Bricks: mortar lines every 7.5 cm, joints every 25 cm, offset on alternate courses.
    course = np.floor(up / 0.075)
    mortar_h = _pulses(up, ft, 0.075, 0.0, 0.012)
    mortar_v = _pulses(hor + 0.125 * (course % 2), fs, 0.25, 0.0, 0.012)
    mortar = 1.0 - (1.0 - mortar_h) * (1.0 - mortar_v)
    wall = _mix(wall, np.array([0.78, 0.76, 0.72]), 0.7 * mortar * (brick > 0))
    # Floor bands.
    band = _pulses(up, ft, floor_h, floor_h - 0.2, 0.2) * vertical
    wall = wall * (1.0 - 0.25 * band)[:, None]
    # Windows: one per bay and floor (the top 1.5 m of the facade stays blank).
    win = (
        _pulses(hor, fs, bay, bay_off, win_w)
        * _pulses(up, ft, floor_h, sill, win_h)
        * (up < 2.0 * half[:, 1] - 1.5)
        * vertical
    )
    glass = np.array([0.10, 0.13, 0.17]) * (1.0 + 0.4 * n)[:, None] + 0.08 * (
        np.sin(0.7 * hor + 0.3 * up) ** 2
    )[:, None]
    return _mix(wall, glass, win)


def _shade_body(world, h):
    s, t, fs, ft = _face_coords(h)
    inst = h.inst
    half = world.prim_half[inst]
    n = _noise(world, s, t, fs, ft, inst)
    paint = world.prim_colour[inst] * (1.0 + 0.12 * n)[:, None]
    up = half[:, 1] - h.p[1]
    hor = s + np.where(h.axis == 0, half[:, 2], half[:, 0])
    vertical = h.axis != 1
    # Tyres / shadow under the body: a dark band at the bottom.
    low = _interval(up, ft, -1.0, 0.3) * vertical
    out = _mix(paint, np.array([0.05, 0.05, 0.05]) * (1.0 + 0.3 * n)[:, None], low)
    # Front/back faces: lights near the sides and a number plate in the middle.
    ends = h.axis == 2
    width = 2.0 * half[:, 0]
    lights = (
        (_interval(hor, fs, 0.1, 0.35) + _interval(hor, fs, width - 0.35, width - 0.1))
        * _interval(up, ft, 0.5, 0.65) * ends
    )
    out = _mix(out, np.array([0.85, 0.12, 0.10]), lights)
    plate = _interval(hor, fs, width / 2 - 0.26, width / 2 + 0.26) * _interval(
        up, ft, 0.33, 0.45) * ends
    return _mix(out, np.array([0.9, 0.9, 0.85]), plate)


def _shade_cabin(world, h):
    s, t, fs, ft = _face_coords(h)
    inst = h.inst
    half = world.prim_half[inst]
    n = _noise(world, s, t, fs, ft, inst)
    paint = world.prim_colour[inst] * (1.0 + 0.12 * n)[:, None]
    up = half[:, 1] - h.p[1]
    hor = s + np.where(h.axis == 0, half[:, 2], half[:, 0])
    extent = 2.0 * np.where(h.axis == 0, half[:, 2], half[:, 0])
    glass = (
        _interval(hor, fs, 0.1, extent - 0.1)
        * _interval(up, ft, 0.05, 2.0 * half[:, 1] - 0.07)
        * (h.axis != 1)
    )
    dark = np.array([0.08, 0.10, 0.13]) * (1.0 + 0.4 * n)[:, None] + 0.06
    return _mix(paint, dark, glass)


_SHADERS = {
    _M_ROAD: _shade_road,
    _M_SIDEWALK: _shade_sidewalk,
    _M_CURB: lambda world, h: _shade_plain(world, h, 0.2),
    _M_WALL: _shade_wall,
    _M_BODY: _shade_body,
    _M_CABIN: _shade_cabin,
    _M_POLE: lambda world, h: _shade_plain(world, h, 0.2),
}


def _sky(d: np.ndarray) -> np.ndarray:
    """Sky colour from the ray direction [3, N] (world, y down): a smooth gradient."""
    up = -d[1] / np.sqrt((d * d).sum(axis=0))
    a = np.clip(2.5 * up + 0.15, 0.0, 1.0)[:, None]
    horizon = np.array([0.82, 0.86, 0.90])
    zenith = np.array([0.42, 0.58, 0.86])
    return horizon + (zenith - horizon) * a


def _shade(world, k, origin, d, t, inst, face, du, dv, filt):
    """Colour [N, 3] of hits (inst > 0) along flat rays d [3, N] at parameters t."""
    cs, sn = world.prim_cos[inst], world.prim_sin[inst]
    centre = world.centres_at(k)[inst]
    px_w = origin[0] + t * d[0] - centre[:, 0]
    py_w = origin[1] + t * d[1]
    pz_w = origin[2] + t * d[2] - centre[:, 2]
    p = (cs * px_w - sn * pz_w, py_w - centre[:, 1], sn * px_w + cs * pz_w)
    dl = (cs * d[0] - sn * d[2], d[1], sn * d[0] + cs * d[2])
    ul = (cs * du[0] - sn * du[2], np.full_like(t, du[1]), sn * du[0] + cs * du[2])
    vl = (cs * dv[0] - sn * dv[2], np.full_like(t, dv[1]), sn * dv[0] + cs * dv[2])
    axis = (face >> 1).astype(np.int64)
    dk = np.choose(axis, dl)
    ru = np.choose(axis, ul) / dk
    rv = np.choose(axis, vl) / dk
    scale = filt * t
    fp = tuple(
        np.maximum(scale * (np.abs(ul[i] - dl[i] * ru) + np.abs(vl[i] - dl[i] * rv)), 1e-6)
        for i in range(3)
    )
    hits = _Hits(inst, axis, p, fp, py_w)
    albedo = np.empty((t.shape[0], 3))
    material = world.prim_material[inst]
    for m, shader in _SHADERS.items():
        idx = np.flatnonzero(material == m)
        if idx.size:
            albedo[idx] = shader(world, hits.take(idx))
    return albedo * world.prim_shade[inst, face][:, None]
