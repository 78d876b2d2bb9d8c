"""Pixel grids, back-projection, rigid transforms of point maps and projection."""

from __future__ import annotations

import torch
from torch import Tensor

from monopp.geometry._checks import check_batch, check_tensor
from monopp.geometry.precision import HALF_DTYPES, apply_matrix, float32_geometry

__all__ = [
    "pixel_grid",
    "homogeneous",
    "camera_rays",
    "backproject",
    "transform_points",
    "project",
    "apply_matrix",
]

# Points with z at or below this (metres) are behind or on the camera plane: not projectable.
MIN_Z = 1e-6
# Where a point cannot be projected its pixel is set here, outside every image.
OUTSIDE = -2.0


def pixel_grid(
    height: int,
    width: int,
    device: torch.device | str | None = None,
    dtype: torch.dtype | None = None,
) -> Tensor:
    """Pixel-centre coordinates p = (u, v) = (column, row) as a [1,2,H,W] tensor.

    A float16/bfloat16 ``dtype`` gives float32: half precision cannot hold the coordinates
    (bf16 rounds u = 600 to a multiple of 4).
    """
    dtype = dtype or torch.get_default_dtype()
    if dtype in HALF_DTYPES:
        dtype = torch.float32
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype),
        torch.arange(width, device=device, dtype=dtype),
        indexing="ij",
    )
    return torch.stack([u, v], dim=0)[None]


@float32_geometry
def homogeneous(pixels: Tensor) -> Tensor:
    """[B,2,H,W] pixels -> [B,3,H,W] homogeneous pixels (u, v, 1)."""
    check_tensor("pixels", pixels, ("B", 2, "H", "W"))
    return torch.cat([pixels, torch.ones_like(pixels[:, :1])], dim=1)


@float32_geometry
def camera_rays(K_inv: Tensor, height: int, width: int) -> Tensor:
    """The ray K^-1 (u, v, 1) of every pixel, [B,3,H,W] (a point at depth D is D times it).

    Compute it once per batch and pass it to :func:`backproject` (or
    :func:`~monopp.geometry.warp.warp_with_depth`) when many depth maps share one camera.

    Args:
        K_inv: [B,3,3] inverse intrinsics.
        height: image height in pixels.
        width: image width in pixels.
    """
    check_tensor("K_inv", K_inv, ("B", 3, 3))
    return apply_matrix(K_inv, homogeneous(pixel_grid(height, width, K_inv.device, K_inv.dtype)))


@float32_geometry
def backproject(depth: Tensor, K_inv: Tensor, rays: Tensor | None = None) -> Tensor:
    """Lift every pixel to 3D: X = D K^-1 (u, v, 1).

    Args:
        depth: [B,1,H,W] z-depth in metres.
        K_inv: [B,3,3] inverse intrinsics.
        rays: optional [B,3,H,W] :func:`camera_rays` of ``K_inv`` at this size, to reuse.

    Returns:
        [B,3,H,W] points in the camera frame.
    """
    check_tensor("depth", depth, ("B", 1, "H", "W"))
    check_tensor("K_inv", K_inv, ("B", 3, 3))
    check_batch(depth=depth, K_inv=K_inv)
    _, _, height, width = depth.shape
    if rays is None:
        rays = camera_rays(K_inv.to(depth.dtype), height, width)
    else:
        check_tensor("rays", rays, ("B", 3, height, width))
        check_batch(depth=depth, rays=rays)
    return depth * rays


@float32_geometry
def transform_points(T: Tensor, points: Tensor) -> Tensor:
    """Apply a rigid transform [B,4,4] to a point map [B,3,H,W]: X' = R X + t."""
    check_tensor("T", T, ("B", 4, 4))
    check_tensor("points", points, ("B", 3, "H", "W"))
    check_batch(T=T, points=points)
    return apply_matrix(T[:, :3, :3], points) + T[:, :3, 3, None, None]


@float32_geometry
def project(points: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """Project camera-frame points to pixels.

    Args:
        points: [B,3,H,W] points in the camera frame.
        K: [B,3,3] intrinsics.

    Returns:
        pixels [B,2,H,W] and z [B,1,H,W]. Where z <= 1e-6 the point cannot be projected and
        its pixel is set to (-2, -2), outside any image, so sampling marks it invalid; no inf
        or NaN is produced.
    """
    check_tensor("points", points, ("B", 3, "H", "W"))
    check_tensor("K", K, ("B", 3, 3))
    check_batch(points=points, K=K)
    cam = apply_matrix(K, points)
    z = points[:, 2:3]
    front = cam[:, 2:3] > MIN_Z
    den = torch.where(front, cam[:, 2:3], torch.ones_like(z))
    pixels = torch.where(front, cam[:, :2] / den, torch.full_like(cam[:, :2], OUTSIDE))
    return pixels, z
