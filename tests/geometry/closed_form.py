"""Closed-form planar-parallax scenes for the geometry tests.

A flat road (N . X = h in the target camera frame) with two boxes standing on it, seen by a
target camera and a source camera whose poses are known exactly. Depth, labels, heights above
the road and co-visibility come from analytic ray casting (float64 numpy), so every
planar-parallax quantity has an exact reference independent of the code under test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

SKY, ROAD, BOX_SIDE, BOX_TOP = 0, 1, 2, 3

# float64 checks are exact to 1e-9, float32 to 1e-5 (relative to the quantity's scale).
TOL = {torch.float64: 1e-9, torch.float32: 1e-5}

# Boxes in the road frame (origin at the target camera centre, y along the road normal):
# (x_min, x_max, z_min, z_max, height above road)
BOXES = ((-2.5, -0.6, 7.0, 12.0, 1.1), (1.4, 3.6, 15.0, 19.0, 2.6))

KITTI = dict(pitch_deg=0.0, roll_deg=0.0, height=1.65)
CITYSCAPES = dict(pitch_deg=2.18, roll_deg=0.0, height=1.22)
ROLLED = dict(pitch_deg=1.5, roll_deg=1.2, height=1.4)


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def mount_rotation(pitch: float, roll: float) -> np.ndarray:
    """Road frame -> camera frame rotation; maps the road frame's y axis onto the normal."""
    return rot_z(-roll) @ rot_x(pitch)


def kitti_K(width: int, height: int) -> np.ndarray:
    return np.array([[0.58 * width, 0, 0.5 * width], [0, 1.92 * height, 0.5 * height], [0, 0, 1.0]])


def texture(points: np.ndarray) -> np.ndarray:
    """A smooth world-fixed intensity in [0.1, 0.9] (points [..., 3] in the road frame)."""
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    return (
        0.5
        + 0.2 * np.sin(1.3 * x + 0.45 * z)
        + 0.15 * np.cos(0.6 * z - 0.8 * y)
        + 0.05 * np.sin(2.1 * y)
    )


def ray_cast(
    origin: np.ndarray, dirs: np.ndarray, road_height: float, faces: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """First hit along origin + t dirs (road frame).

    Returns (t, label), t = 0 for sky; with ``faces`` the label is a plane id instead
    (0 sky, 1 road, 10 * (box + 1) + slab axis for box faces).
    """
    best = np.full(dirs.shape[:-1], np.inf)
    label = np.zeros(dirs.shape[:-1], dtype=np.int64)
    face = np.zeros(dirs.shape[:-1], dtype=np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_road = (road_height - origin[1]) / dirs[..., 1]
        hit = (dirs[..., 1] > 0) & (t_road > 0)
        best = np.where(hit, t_road, best)
        label = np.where(hit, ROAD, label)
        face = np.where(hit, ROAD, face)
        for index, (x0, x1, z0, z1, bh) in enumerate(BOXES):
            lo = np.array([x0, road_height - bh, z0])
            hi = np.array([x1, road_height, z1])
            t1 = (lo - origin) / dirs
            t2 = (hi - origin) / dirs
            entry = np.minimum(t1, t2)
            t_near = np.nanmax(entry, axis=-1)
            t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = (t_near <= t_far) & (t_near > 0) & (t_near < best)
            top = np.abs(origin[1] + t_near * dirs[..., 1] - (road_height - bh)) < 1e-9
            best = np.where(hit, t_near, best)
            label = np.where(hit, np.where(top, BOX_TOP, BOX_SIDE), label)
            axis = np.argmax(np.nan_to_num(entry, nan=-np.inf), axis=-1)
            face = np.where(hit, 10 * (index + 1) + axis, face)
    return np.where(np.isfinite(best), best, 0.0), face if faces else label


@dataclass
class Scene:
    """One target/source pair; tensors carry a batch dimension of 1."""

    K: torch.Tensor  # [1,3,3]
    T_src_tgt: torch.Tensor  # [1,4,4]
    normal: torch.Tensor  # [1,3]
    height: float
    source_height: float
    depth: torch.Tensor  # [1,1,H,W], 0 = sky
    label: torch.Tensor  # [1,1,H,W]
    face: torch.Tensor  # [1,1,H,W] plane id (see ray_cast)
    height_above_road: torch.Tensor  # [1,1,H,W]
    source_pixels: torch.Tensor  # [1,2,H,W] where each target point projects in the source
    covisible: torch.Tensor  # [1,1,H,W] bool
    image_target: torch.Tensor  # [1,1,H,W]
    image_source: torch.Tensor  # [1,1,H,W]


def make_scene(
    width: int = 192,
    height_px: int = 64,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
    height: float = 1.65,
    source_centre: tuple[float, float, float] = (0.03, 0.0, -1.0),
    yaw_deg: float = 1.0,
    dtype: torch.dtype = torch.float64,
) -> Scene:
    """Render the closed-form scene. ``source_centre`` is in the road frame (metres)."""
    K = kitti_K(width, height_px)
    R_t = mount_rotation(math.radians(pitch_deg), math.radians(roll_deg))
    C_s = np.asarray(source_centre, dtype=np.float64)
    R_s = R_t @ rot_y(math.radians(yaw_deg))  # the car yaws, the mount stays rigid
    R_ts = R_s @ R_t.T
    t_ts = -R_s @ C_s
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_ts, t_ts
    normal = R_t @ np.array([0.0, 1.0, 0.0])
    T_st = R_t @ C_s  # source centre in the target frame

    v, u = np.mgrid[0:height_px, 0:width].astype(np.float64)
    rays_cam = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T  # z = 1
    dirs = rays_cam @ R_t  # rows: R_t^T ray
    t, label = ray_cast(np.zeros(3), dirs, height)
    _, face = ray_cast(np.zeros(3), dirs, height, faces=True)
    depth = t  # rays have unit z in the camera frame
    pts_road = t[..., None] * dirs
    pts_cam = t[..., None] * rays_cam
    above = height - pts_road[..., 1]

    # Source view of the same points, and whether the source sees them unoccluded.
    pts_src = pts_cam @ R_ts.T + t_ts
    z_s = pts_src[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        src_pix = (pts_src @ K.T)[..., :2] / z_s[..., None]
    to_point = pts_road - C_s
    dist = np.linalg.norm(to_point, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_src, _ = ray_cast(C_s, to_point / dist[..., None], height)
    covisible = (label > 0) & (z_s > 0) & (np.abs(t_src - dist) < 1e-6 * np.maximum(dist, 1.0))

    # Source image: the same texture seen from the source camera.
    src_rays_cam = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    src_dirs = src_rays_cam @ R_s
    t2, label2 = ray_cast(C_s, src_dirs, height)
    img_s = np.where(label2 > 0, texture(C_s + t2[..., None] * src_dirs), 0.0)
    img_t = np.where(label > 0, texture(pts_road), 0.0)

    def tt(x: np.ndarray, d: torch.dtype = dtype) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x), dtype=d)

    return Scene(
        K=tt(K)[None],
        T_src_tgt=tt(T)[None],
        normal=tt(normal)[None],
        height=height,
        source_height=float(height - normal @ T_st),
        depth=tt(depth)[None, None],
        label=torch.as_tensor(label)[None, None],
        face=torch.as_tensor(face)[None, None],
        height_above_road=tt(np.where(label > 0, above, 0.0))[None, None],
        source_pixels=tt(
            np.nan_to_num(np.moveaxis(src_pix, -1, 0), nan=-1e3, posinf=-1e3, neginf=-1e3)
        )[None],
        covisible=torch.as_tensor(covisible)[None, None],
        image_target=tt(img_t)[None, None],
        image_source=tt(img_s)[None, None],
    )
