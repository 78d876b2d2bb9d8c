"""Image sampling and inverse warping; the one place that calls grid_sample.

Sampling uses ``align_corners=True`` with coordinates normalised by (W - 1) and (H - 1), so
pixel centres sit exactly at integer coordinates, the convention of the whole package.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from monopp.geometry._checks import check_batch, check_tensor
from monopp.geometry.camera import Intrinsics
from monopp.geometry.precision import apply_matrix, float32_geometry
from monopp.geometry.projection import (
    MIN_Z,
    OUTSIDE,
    backproject,
    homogeneous,
    pixel_grid,
    project,
    transform_points,
)

__all__ = ["sample", "warp_with_depth", "warp_with_homography"]

# Positions this far (pixels) outside the outermost pixel centres still count as inside, so
# round-off in a projection does not drop the border; the border value is used there.
EDGE_TOLERANCE = 1e-3


def _matrix(name: str, K: Tensor | Intrinsics) -> Tensor:
    return check_tensor(name, K.K if isinstance(K, Intrinsics) else K, ("B", 3, 3))


@float32_geometry
def sample(image: Tensor, pixels: Tensor) -> tuple[Tensor, Tensor]:
    """Bilinearly sample ``image`` at sub-pixel positions.

    Args:
        image: [B,C,H,W] image to sample from.
        pixels: [B,2,H',W'] positions (u, v) in ``image``'s pixel coordinates.

    Returns:
        sampled [B,C,H',W'] and valid [B,1,H',W'] (bool): the position is finite and inside
        the image, 0 <= u <= W - 1 and 0 <= v <= H - 1 (to 1e-3 px). Outside positions
        take the border value (they are invalid anyway).
    """
    check_tensor("image", image, ("B", "C", "H", "W"))
    check_tensor("pixels", pixels, ("B", 2, "H'", "W'"))
    batch = check_batch(image=image, pixels=pixels)
    _, _, height, width = image.shape
    finite = torch.isfinite(pixels).all(dim=1, keepdim=True)
    pixels = torch.where(finite, pixels, torch.full_like(pixels, OUTSIDE))
    u, v = pixels[:, 0], pixels[:, 1]
    tol = EDGE_TOLERANCE
    valid = (u >= -tol) & (u <= width - 1 + tol) & (v >= -tol) & (v <= height - 1 + tol)
    grid = torch.stack([2 * u / max(width - 1, 1) - 1, 2 * v / max(height - 1, 1) - 1], dim=-1)
    image = image.expand(batch, -1, -1, -1)
    grid = grid.expand(batch, -1, -1, -1)
    sampled = F.grid_sample(
        image, grid.to(image.dtype), mode="bilinear", padding_mode="border", align_corners=True
    )
    return sampled, (valid[:, None] & finite).expand(batch, -1, -1, -1)


@float32_geometry
def warp_with_depth(
    source: Tensor,
    depth: Tensor,
    T_src_tgt: Tensor,
    K: Tensor | Intrinsics,
    rays: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Synthesise the target view from a source image, the target depth and the pose.

    Each target pixel p is lifted to X_t = D K^-1 p~, moved to the source frame with
    X_s = R_ts X_t + t_ts, projected, and the source is sampled there.

    Args:
        source: [B,C,H,W] source image.
        depth: [B,1,H,W] target depth in metres (<= 0 means unknown).
        T_src_tgt: [B,4,4] maps target-frame points into the source frame.
        K: [B,3,3] intrinsics (or an :class:`Intrinsics`), shared by both frames.
        rays: optional [B,3,H,W] :func:`~monopp.geometry.projection.camera_rays` of K at
            this size, when many warps share one camera (computed here otherwise).

    Returns:
        warped [B,C,H,W] and valid [B,1,H,W]: positive depth, in front of the source camera
        and inside the source image.
    """
    check_tensor("source", source, ("B", "C", "H", "W"))
    check_tensor("depth", depth, ("B", 1, "H", "W"))
    check_tensor("T_src_tgt", T_src_tgt, ("B", 4, 4))
    K = _matrix("K", K)
    check_batch(source=source, depth=depth, T_src_tgt=T_src_tgt, K=K)
    points = transform_points(
        T_src_tgt, backproject(depth, Intrinsics(K, *depth.shape[-2:]).inverse, rays)
    )
    pixels, z = project(points, K)
    warped, valid = sample(source, pixels)
    return warped, valid & (z > MIN_Z) & (depth > 0)


@float32_geometry
def warp_with_homography(source: Tensor, H_src_tgt: Tensor) -> tuple[Tensor, Tensor]:
    """Warp a source image into the target view by a homography: I_w(p) = I_s(H p).

    Args:
        source: [B,C,H,W] source image.
        H_src_tgt: [B,3,3] maps target pixels (homogeneous) to source pixels.

    Returns:
        warped [B,C,H,W] and valid [B,1,H,W]: H p has a positive third coordinate and lands
        inside the source image.
    """
    check_tensor("source", source, ("B", "C", "H", "W"))
    check_tensor("H_src_tgt", H_src_tgt, ("B", 3, 3))
    check_batch(source=source, H_src_tgt=H_src_tgt)
    _, _, height, width = source.shape
    p = homogeneous(pixel_grid(height, width, source.device, source.dtype))
    q = apply_matrix(H_src_tgt, p)
    front = q[:, 2:3] > MIN_Z
    den = torch.where(front, q[:, 2:3], torch.ones_like(q[:, 2:3]))
    pixels = torch.where(front, q[:, :2] / den, torch.full_like(q[:, :2], OUTSIDE))
    warped, valid = sample(source, pixels)
    return warped, valid & front
