"""Photometric error: SSIM + L1 (the Monodepth2 mix) and the per-pixel minimum over sources."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from monopp.geometry.precision import float32_geometry

__all__ = ["ssim_error", "photometric_error", "min_over"]

_C1 = 0.01**2
_C2 = 0.03**2


@float32_geometry
def ssim_error(x: Tensor, y: Tensor) -> Tensor:
    """(1 - SSIM) / 2 in [0, 1] per pixel and channel, 3x3 windows, reflection padding."""
    if x.shape != y.shape or x.dim() != 4:
        raise ValueError(
            f"ssim_error needs two [B,C,H,W] tensors of one shape, got {x.shape}, {y.shape}"
        )
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x = F.avg_pool2d(x, 3, 1)
    mu_y = F.avg_pool2d(y, 3, 1)
    var_x = F.avg_pool2d(x * x, 3, 1) - mu_x**2
    var_y = F.avg_pool2d(y * y, 3, 1) - mu_y**2
    cov = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + _C1) * (2 * cov + _C2)
    den = (mu_x**2 + mu_y**2 + _C1) * (var_x + var_y + _C2)
    return ((1 - num / den) / 2).clamp(0, 1)


@float32_geometry
def photometric_error(pred: Tensor, target: Tensor, alpha: float = 0.85) -> Tensor:
    """pe = alpha (1 - SSIM) / 2 + (1 - alpha) |pred - target|, averaged over channels.

    Returns:
        [B,1,H,W] per-pixel error.
    """
    l1 = (pred - target).abs().mean(dim=1, keepdim=True)
    if alpha == 0:
        return l1
    return alpha * ssim_error(pred, target).mean(dim=1, keepdim=True) + (1 - alpha) * l1


@float32_geometry
def min_over(errors: Sequence[Tensor]) -> tuple[Tensor, Tensor]:
    """Per-pixel minimum of [B,1,H,W] maps and the index of the winner, both [B,1,H,W]."""
    if not errors:
        raise ValueError("min_over needs at least one error map")
    values, index = torch.cat(list(errors), dim=1).min(dim=1, keepdim=True)
    return values, index
