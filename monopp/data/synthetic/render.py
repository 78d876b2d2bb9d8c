"""Rendering one camera frame: primary rays, ray casting, shading and supersampling.

``_render(world, k, K, width, height, supersample)`` returns the image, the exact z-depth (0 on
the sky and beyond ``max_depth``) and the instance id of every pixel. Geometry always comes from
the single ray through the pixel centre; ``supersample`` s adds s x s colour rays per pixel.
"""

from __future__ import annotations

import numpy as np

from monopp.data.synthetic.raycast import _cast, _pixel_rays, _screen_boxes
from monopp.data.synthetic.shading import _FILTER, _shade, _sky
from monopp.data.synthetic.world import _World


def _render(world: _World, k: int, K: np.ndarray, width: int, height: int, supersample: int):
    """Render frame k: (image [H, W, 3] float32, depth [H, W] float64, instance [H, W])."""
    rot, centre = world.rotations[k], world.centres[k]
    t_max = world.params.max_depth
    boxes = _screen_boxes(world, k, rot, centre, K, width, height, t_max, margin=1.0)
    selections = [(b, (slice(v0, v1), slice(u0, u1))) for b, v0, v1, u0, u1 in boxes]
    d = _pixel_rays(rot, K, width, height)
    t, inst, face = _cast(world, k, centre, d, t_max, selections)
    depth = np.where(inst > 0, t, 0.0)
    du, dv = rot[:, 0] / K[0, 0], rot[:, 1] / K[1, 1]
    n = width * height
    if supersample == 1:
        passes = [(d, t, inst, face)]
    else:
        offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
        passes = []
        for ov in offsets:
            for ou in offsets:
                ds = _pixel_rays(rot, K, width, height, ou, ov)
                passes.append((ds, *_cast(world, k, centre, ds, t_max, selections)))
    colour = np.zeros((n, 3))
    for ds, ts, insts, faces in passes:
        flat_d = ds.reshape(3, n)
        flat_inst = insts.reshape(n)
        hit = np.flatnonzero(flat_inst > 0)
        sky = np.flatnonzero(flat_inst == 0)
        rgb = np.empty((n, 3))
        rgb[sky] = _sky(flat_d[:, sky])
        rgb[hit] = _shade(world, k, centre, flat_d[:, hit], ts.reshape(n)[hit], flat_inst[hit],
                          faces.reshape(n)[hit], du, dv, _FILTER / supersample)
        colour += rgb
    colour *= world.gains[k] / len(passes)
    image = np.clip(colour, 0.0, 1.0).reshape(height, width, 3).astype(np.float32)
    return image, depth, inst
