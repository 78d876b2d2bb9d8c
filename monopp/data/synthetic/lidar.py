"""The simulated 64-beam lidar: a velodyne scan of a frame, ray cast in the same world.

The beams span +2 to -24.8 deg of elevation (``LIDAR_ELEVATIONS_DEG``) at
``LIDAR_AZIMUTH_STEPS`` azimuths over 360 deg, from the lidar centre of the rig
(``monopp.data.synthetic.rig``), up to ``max_depth``. Points are returned in the velodyne frame
(x forward, y left, z up) with a reflectance in [0, 1].

Notes on the lidar: a point is kept in the camera view when the camera ray through its exact
sub-pixel position sees it, so a sub-pixel thin object (a distant pole) can be hit between
pixel centres while the nearest pixel shows the surface behind it, as with a real lidar.
"""

from __future__ import annotations

import math

import numpy as np

from monopp.data.synthetic.raycast import _NEAR, _box_corners, _cast, _screen_boxes
from monopp.data.synthetic.rig import CAM2_FROM_CAM0, VELO_TO_CAM_R, VELO_TO_CAM_T
from monopp.data.synthetic.world import FIRST_BOX_INSTANCE, _World

LIDAR_ELEVATIONS_DEG = np.linspace(2.0, -24.8, 64)
LIDAR_AZIMUTH_STEPS = 1000


def _lidar_scan(world: _World, k: int, K: np.ndarray, width: int, height: int,
                azimuth_steps: int = LIDAR_AZIMUTH_STEPS) -> np.ndarray:
    """A 64-beam scan of frame k in the velodyne frame, [N, 4] float32 (x, y, z, reflectance)."""
    rot, centre = world.rotations[k], world.centres[k]
    t_max = world.params.max_depth
    lidar_cam = VELO_TO_CAM_T + CAM2_FROM_CAM0  # lidar centre in the cam-2 frame
    origin = centre + rot @ lidar_cam
    elev = np.radians(LIDAR_ELEVATIONS_DEG)[:, None]
    step = 2.0 * math.pi / azimuth_steps
    azim = -math.pi + (np.arange(azimuth_steps) + 0.5) * step
    dir_velo = np.stack(
        [np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim),
         np.sin(elev) * np.ones_like(azim)]
    )  # [3, beams, az]
    dir_world = np.einsum("ij,jk,k...->i...", rot, VELO_TO_CAM_R, dir_velo)
    # Cull boxes by range and by azimuth sector (as seen from the lidar).
    selections = []
    if world.num_boxes:
        corners = _box_corners(world, k)  # [B, 8, 3]
        velo = (((corners - origin) @ rot) @ VELO_TO_CAM_R)  # velodyne axes
        az = np.arctan2(velo[..., 1], velo[..., 0])
        mid = np.arctan2(velo[..., 1].mean(1), velo[..., 0].mean(1))
        rel = (az - mid[:, None] + math.pi) % (2 * math.pi) - math.pi
        lo, hi = mid + rel.min(1), mid + rel.max(1)
        near = np.linalg.norm(velo, axis=2).min(1) - np.linalg.norm(
            2 * world.prim_half[FIRST_BOX_INSTANCE:], axis=1)
        for b in np.flatnonzero(near < t_max):
            c0 = math.floor((lo[b] + math.pi) / step - 0.5) - 1
            c1 = math.ceil((hi[b] + math.pi) / step - 0.5) + 1
            cols = np.arange(c0, c1 + 1) % azimuth_steps
            selections.append((int(b), (slice(None), cols)))
    t, inst, _ = _cast(world, k, origin, dir_world, t_max, selections)
    hit = inst > 0
    points_w = origin[:, None] + t[hit] * dir_world[:, hit]
    inst_hit = inst[hit]
    cam = rot.T @ (points_w - centre[:, None])  # cam-2 coordinates
    z = cam[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * cam[0] / z + K[0, 2]
        v = K[1, 1] * cam[1] / z + K[1, 2]
    in_view = (z > _NEAR) & (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)
    keep = ~in_view
    idx = np.flatnonzero(in_view)
    if idx.size:
        # Keep in-view points only where the camera sees the same surface point.
        ray = rot @ (cam[:, idx] / z[idx])  # unit camera z: ray parameter = depth
        boxes = _screen_boxes(world, k, rot, centre, K, width, height, t_max, margin=1.0)
        sel = []
        for b, v0, v1, u0, u1 in boxes:
            m = np.flatnonzero((u[idx] >= u0 - 1) & (u[idx] <= u1) & (v[idx] >= v0 - 1)
                               & (v[idx] <= v1))
            if m.size:
                sel.append((b, (m,)))
        t_cam, _, _ = _cast(world, k, centre, ray, t_max, sel)
        visible = (t_cam >= z[idx] * (1.0 - 1e-9)) & (z[idx] < t_max)
        keep[idx[visible]] = True
    velo = VELO_TO_CAM_R.T @ (cam[:, keep] - lidar_cam[:, None])
    refl = world.prim_reflectance[inst_hit[keep]]
    return np.concatenate([velo, refl[None]], axis=0).T.astype(np.float32)
