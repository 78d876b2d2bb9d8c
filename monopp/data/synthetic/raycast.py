"""Ray casting against the world: analytic nearest hits on the road planes, curbs and boxes.

``_cast`` intersects a bundle of rays with the road (y = 0 between the curbs), the sidewalk tops
(y = -SIDEWALK_HEIGHT outside them), the vertical curb faces and the boxes (slab test in each
box's frame), skipping boxes a ray cannot hit (``_screen_boxes``: screen-space culling by the
boxes' projected corners). ``_pixel_rays`` gives one ray per pixel with unit camera z, so the ray
parameter of a hit is its depth.
"""

from __future__ import annotations

import math

import numpy as np

from monopp.data.synthetic.world import (
    FIRST_BOX_INSTANCE,
    INSTANCE_CURB_LEFT,
    INSTANCE_CURB_RIGHT,
    INSTANCE_ROAD,
    INSTANCE_SIDEWALK,
    SIDEWALK_HEIGHT,
    _World,
)

_NEAR = 1e-3  # near plane (m) for the screen-space culling of boxes


def _box_corners(world: _World, k: int) -> np.ndarray:
    """World corners of every box in frame k, [B, 8, 3]."""
    first = FIRST_BOX_INSTANCE
    half = world.prim_half[first:]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    local = signs[None] * half[:, None, :]
    cos, sin = world.prim_cos[first:, None], world.prim_sin[first:, None]
    world_x = cos * local[..., 0] + sin * local[..., 2]
    world_z = -sin * local[..., 0] + cos * local[..., 2]
    corners = np.stack([world_x, local[..., 1], world_z], axis=-1)
    return corners + world.centres_at(k)[first:, None, :]


# The 12 edges of a box: corner pairs whose index differs in one bit (one axis).
_EDGES = np.array([[a, a | bit] for a in range(8) for bit in (1, 2, 4) if not a & bit])


def _screen_boxes(world, k, rot, centre, K, width, height, t_max, margin):
    """Image-space bounding rectangles of the boxes in front of the camera.

    Returns:
        (box index, v0, v1, u0, u1) tuples (half-open pixel ranges, clipped to the image).
    """
    if world.num_boxes == 0:
        return []
    cam = (_box_corners(world, k) - centre) @ rot  # [B, 8, 3] camera coordinates
    z = cam[..., 2]
    keep = (z.min(axis=1) < t_max) & (z.max(axis=1) > _NEAR)
    a, b = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]
    za, zb = a[..., 2], b[..., 2]
    cross = (za - _NEAR) * (zb - _NEAR) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(cross, (_NEAR - za) / (zb - za), 0.0)
    clipped = a + s[..., None] * (b - a)
    pts = np.concatenate([cam, clipped], axis=1)
    valid = np.concatenate([z >= _NEAR, cross], axis=1)
    zz = np.where(valid, pts[..., 2], 1.0)
    u = K[0, 0] * pts[..., 0] / zz + K[0, 2]
    v = K[1, 1] * pts[..., 1] / zz + K[1, 2]
    inf = np.inf
    u_lo = np.where(valid, u, inf).min(axis=1)
    u_hi = np.where(valid, u, -inf).max(axis=1)
    v_lo = np.where(valid, v, inf).min(axis=1)
    v_hi = np.where(valid, v, -inf).max(axis=1)
    keep &= valid.any(axis=1)
    out = []
    for i in np.flatnonzero(keep):
        u0 = int(np.clip(math.floor(u_lo[i] - margin), 0, width))
        u1 = int(np.clip(math.ceil(u_hi[i] + margin) + 1, 0, width))
        v0 = int(np.clip(math.floor(v_lo[i] - margin), 0, height))
        v1 = int(np.clip(math.ceil(v_hi[i] + margin) + 1, 0, height))
        if u1 > u0 and v1 > v0:
            out.append((int(i), v0, v1, u0, u1))
    return out


def _cast(world: _World, k: int, origin: np.ndarray, d: np.ndarray, t_max: float, selections):
    """Nearest hit along origin + t d for every ray.

    Args:
        world: The world.
        k: Frame index (positions of the moving boxes).
        origin: (3,) ray origin, world frame.
        d: [3, ...] ray directions, world frame (any trailing shape).
        t_max: Hits at t >= t_max are ignored.
        selections: (box index, index tuple into the trailing dims of d) pairs: which rays may
            hit which box (culling); boxes not listed are skipped.

    Returns:
        t (ray parameter of the hit, t_max where nothing is hit), instance ids (0 = sky),
        face codes (axis * 2 + (outward normal along +axis), in the primitive's frame).
    """
    shape = d.shape[1:]
    t_best = np.full(shape, float(t_max))
    inst = np.zeros(shape, dtype=np.int32)
    face = np.zeros(shape, dtype=np.int8)
    ox, oy, _ = origin
    dx, dy = d[0], d[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        down = dy > 0
        inv_dy = np.where(down, 1.0 / np.where(down, dy, 1.0), 0.0)
        # Road plane y = 0 between the curbs.
        t = -oy * inv_dy
        x = ox + t * dx
        hit = down & (x > world.curb_left) & (x < world.curb_right) & (t < t_best) & (t > 0)
        t_best[hit] = t[hit]
        inst[hit] = INSTANCE_ROAD
        face[hit] = 2
        # Sidewalk tops y = -SIDEWALK_HEIGHT outside the curbs.
        t = (-SIDEWALK_HEIGHT - oy) * inv_dy
        x = ox + t * dx
        hit = down & ((x <= world.curb_left) | (x >= world.curb_right)) & (t < t_best) & (t > 0)
        t_best[hit] = t[hit]
        inst[hit] = INSTANCE_SIDEWALK
        face[hit] = 2
        # Curb faces x = curb (vertical, from the road up to the sidewalk top).
        for curb, instance, code, toward in (
            (world.curb_right, INSTANCE_CURB_RIGHT, 0, dx > 0),
            (world.curb_left, INSTANCE_CURB_LEFT, 1, dx < 0),
        ):
            t = np.where(toward, (curb - ox) / np.where(toward, dx, 1.0), np.inf)
            y = oy + t * dy
            hit = toward & (y >= -SIDEWALK_HEIGHT) & (y <= 0.0) & (t < t_best) & (t > 0)
            t_best[hit] = t[hit]
            inst[hit] = instance
            face[hit] = code
        # Boxes (slab test in the box frame).
        all_rays = (slice(None),)
        centres = world.centres_at(k)
        for b, sel in selections:
            pid = FIRST_BOX_INSTANCE + b
            c = centres[pid]
            hx, hy, hz = world.prim_half[pid]
            cs, sn = world.prim_cos[pid], world.prim_sin[pid]
            rel = origin - c
            lx, ly, lz = cs * rel[0] - sn * rel[2], rel[1], sn * rel[0] + cs * rel[2]
            dd = d[all_rays + sel]
            if sn != 0.0:
                bx = cs * dd[0] - sn * dd[2]
                bz = sn * dd[0] + cs * dd[2]
            else:
                bx, bz = dd[0], dd[2]
            by = dd[1]
            ix, iy, iz = 1.0 / bx, 1.0 / by, 1.0 / bz
            t1, t2 = (-hx - lx) * ix, (hx - lx) * ix
            x0, x1 = np.fmin(t1, t2), np.fmax(t1, t2)
            t1, t2 = (-hy - ly) * iy, (hy - ly) * iy
            y0, y1 = np.fmin(t1, t2), np.fmax(t1, t2)
            t1, t2 = (-hz - lz) * iz, (hz - lz) * iz
            z0, z1 = np.fmin(t1, t2), np.fmax(t1, t2)
            t_near = np.fmax(np.fmax(x0, y0), z0)
            t_far = np.fmin(np.fmin(x1, y1), z1)
            tb = t_best[sel]
            hit = (t_near <= t_far) & (t_near > 0) & (t_near < tb)
            if not hit.any():
                continue
            axis = np.where(t_near == x0, 0, np.where(t_near == y0, 1, 2))
            d_axis = np.where(axis == 0, bx, np.where(axis == 1, by, bz))
            code = (2 * axis + (d_axis < 0)).astype(np.int8)
            t_best[sel] = np.where(hit, t_near, tb)
            inst[sel] = np.where(hit, pid, inst[sel])
            face[sel] = np.where(hit, code, face[sel])
    return t_best, inst, face


def _pixel_rays(rot, K, width, height, du=0.0, dv=0.0):
    """World ray directions [3, H, W] with unit camera z (ray parameter = depth)."""
    xs = (np.arange(width) + du - K[0, 2]) / K[0, 0]
    ys = (np.arange(height) + dv - K[1, 2]) / K[1, 1]
    return (
        rot[:, 0, None, None] * xs[None, None, :]
        + rot[:, 1, None, None] * ys[None, :, None]
        + rot[:, 2, None, None]
    )
