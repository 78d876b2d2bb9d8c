"""Edge-aware smoothness of a disparity or flow map."""

from __future__ import annotations

from torch import Tensor

from monopp.geometry.precision import float32_geometry

__all__ = ["edge_aware_smoothness"]


@float32_geometry
def edge_aware_smoothness(value: Tensor, image: Tensor, normalise: bool = True) -> Tensor:
    """Mean of |d value| exp(-|d image|) over both image axes.

    Args:
        value: [B,1,H,W] map (disparity, or the teacher's flow sigmoid).
        image: [B,3,H,W] image whose edges permit discontinuities.
        normalise: divide ``value`` by its per-image mean first (disparity is scale-free).

    Returns:
        A scalar.
    """
    if normalise:
        value = value / (value.mean(dim=(2, 3), keepdim=True) + 1e-7)
    dx = (value[..., :, :-1] - value[..., :, 1:]).abs()
    dy = (value[..., :-1, :] - value[..., 1:, :]).abs()
    ix = (image[..., :, :-1] - image[..., :, 1:]).abs().mean(dim=1, keepdim=True)
    iy = (image[..., :-1, :] - image[..., 1:, :]).abs().mean(dim=1, keepdim=True)
    return (dx * (-ix).exp()).mean() + (dy * (-iy).exp()).mean()
