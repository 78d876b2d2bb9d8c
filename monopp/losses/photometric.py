"""Photometric error: SSIM + L1 (the Monodepth2 mix) and the per-pixel minimum over sources."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from monopp.geometry.precision import float32_geometry

__all__ = ["ssim_error", "photometric_error", "min_over", "shared_target_statistics"]

_C1 = 0.01**2
_C2 = 0.03**2


def _pool(x: Tensor) -> Tensor:
    return F.avg_pool2d(x, 3, 1)


def _box(x: Tensor) -> Tensor:
    """The 3x3 mean of every full window (avg_pool2d(x, 3, 1)) as two passes of 3-sums.

    No gradient (in-place sums): for the closed-form SSIM backward. Several times faster
    than the CPU avg_pool2d kernel (1.3 ms against 7.8 ms for 3 x 194 x 642, one thread);
    equal to it to float round-off (the nine values summed in another order), so it is kept
    out of the forward, whose values stay bitwise those of the plain formula (an auto-mask
    compares two errors, and a round-off there flips pixels).
    """
    rows = x[..., :-2] + x[..., 1:-1]
    rows += x[..., 2:]
    out = rows[..., :-2, :] + rows[..., 1:-1, :]
    out += rows[..., 2:, :]
    return out.div_(9)


def _target_terms(y: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """What SSIM needs of its second image alone: padded y, mu_y, mu_y^2 and var_y."""
    yp = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_y = _pool(yp)
    mu_y2 = mu_y**2
    return yp, mu_y, mu_y2, _pool(yp * yp) - mu_y2


# The target statistics of the image inside shared_target_statistics, keyed by the tensor
# object and its version counter (an in-place change of the image invalidates them).
_SHARED: list[tuple[Tensor, int, tuple[Tensor, Tensor, Tensor, Tensor]]] | None = None


@contextlib.contextmanager
def shared_target_statistics() -> Iterator[None]:
    """SSIM for a step that compares many images with one target (MonoPP's step).

    A training step compares dozens of warped images with one target; inside this context
    the target's reflection-padded copy, local mean and variance are computed at its first
    :func:`ssim_error` and reused while the same tensor (unchanged in place) comes back
    (only targets that need no gradient are cached). The values are the same ops on the
    same data: bitwise equal to computing them every time.

    Inside it, too, an image that needs a gradient against such a target gets the closed-form
    backward of :class:`_SSIMError` (its gradient equal to autograd's to float round-off),
    which saves one image per call instead of a dozen full-size intermediates. Outside it,
    :func:`ssim_error` is plain autograd through the ops above (what Monodepth2 does, and
    what the benchmark's Monodepth2-style baseline runs).
    """
    global _SHARED
    saved, _SHARED = _SHARED, []
    try:
        yield
    finally:
        _SHARED = saved


def _terms_of(y: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    if _SHARED is None or y.requires_grad:
        return _target_terms(y)
    for tensor, version, terms in _SHARED:
        if tensor is y and version == y._version:
            return terms
    with torch.no_grad():
        terms = _target_terms(y)
    _SHARED.append((y, y._version, terms))
    return terms


def _ssim_map(xp, yp, mu_y, mu_y2, var_y, pool=_pool):
    """(1 - SSIM) / 2 before the clamp, with its intermediates (x padded, y's terms given)."""
    mu_x = pool(xp)
    mu_x2 = mu_x**2
    var_x = pool(xp * xp) - mu_x2
    cov = pool(xp * yp) - mu_x * mu_y
    a = 2 * mu_x * mu_y + _C1
    b = 2 * cov + _C2
    dn = mu_x2 + mu_y2 + _C1
    dv = var_x + var_y + _C2
    num, den = a * b, dn * dv
    return (1 - num / den) / 2, (mu_x, a, b, dn, dv, num / den, den)


class _SSIMError(torch.autograd.Function):
    """(1 - SSIM) / 2 with a gradient for x only, saving x (not a dozen full-size maps).

    The forward runs the same ops as the autograd version (bitwise equal values); the backward
    recomputes the local statistics and applies the chain rule in closed form through the
    3x3 box filter (whose adjoint is the box filter of the zero-padded gradient, computed by
    :func:`_box`) and the
    reflection padding, which autograd would otherwise do through every saved intermediate.
    """

    @staticmethod
    def forward(ctx, x, yp, mu_y, mu_y2, var_y):
        xp = F.pad(x, (1, 1, 1, 1), mode="reflect")
        half, _ = _ssim_map(xp, yp, mu_y, mu_y2, var_y)
        out = half.clamp(0, 1)
        ctx.save_for_backward(x, yp, mu_y, mu_y2, var_y, half)
        return out

    @staticmethod
    def backward(ctx, grad):
        x, yp, mu_y, mu_y2, var_y, half = ctx.saved_tensors
        xp = F.pad(x, (1, 1, 1, 1), mode="reflect")
        _, (mu_x, a, b, dn, dv, s, den) = _ssim_map(xp, yp, mu_y, mu_y2, var_y, _box)
        # d out / d s = -1/2 where the clamp passes the gradient (0 <= half <= 1)
        g = torch.where((half >= 0) & (half <= 1), grad * -0.5, torch.zeros_like(grad))
        g_exy = g * (2 * a / den)
        g_exx = g * (-s / dv)
        g_mu = g * (2 * mu_y * (b - a) / den - 2 * mu_x * s * (1 / dn - 1 / dv))
        adj = _box(F.pad(torch.cat([g_mu, g_exx, g_exy], dim=1), (2, 2, 2, 2)))
        c = x.shape[1]
        grad_xp = adj[:, :c] + 2 * xp * adj[:, c : 2 * c] + yp * adj[:, 2 * c :]
        grad_x = torch.ops.aten.reflection_pad2d_backward(grad_xp, x, [1, 1, 1, 1])
        return grad_x, None, None, None, None


@float32_geometry
def ssim_error(x: Tensor, y: Tensor) -> Tensor:
    """(1 - SSIM) / 2 in [0, 1] per pixel and channel, 3x3 windows, reflection padding."""
    if x.shape != y.shape or x.dim() != 4:
        raise ValueError(
            f"ssim_error needs two [B,C,H,W] tensors of one shape, got {x.shape}, {y.shape}"
        )
    yp, mu_y, mu_y2, var_y = _terms_of(y)
    if _SHARED is not None and not y.requires_grad and x.requires_grad and torch.is_grad_enabled():
        return _SSIMError.apply(x, yp, mu_y, mu_y2, var_y)
    xp = F.pad(x, (1, 1, 1, 1), mode="reflect")
    return _ssim_map(xp, yp, mu_y, mu_y2, var_y)[0].clamp(0, 1)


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
