"""The loss terms of MonoPP (paper Sec. 3.3) as pure functions of tensors.

Every term returns a scalar. Masks are multiplied in (never used to index), and a term whose
mask is empty is exactly 0 with a zero (finite) gradient, so an all-masked batch is safe.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from monopp.geometry.camera import Intrinsics
from monopp.geometry.normals import _masked_median
from monopp.geometry.precision import float32_geometry
from monopp.geometry.projection import camera_rays
from monopp.geometry.warp import warp_with_depth
from monopp.losses.masks import automask
from monopp.losses.photometric import min_over, photometric_error

__all__ = [
    "masked_mean",
    "mono_loss",
    "coarse_mono_loss",
    "residual_loss",
    "pp_loss",
    "homography_loss",
    "consistency_loss",
]

# Error given to invalid pixels before a per-pixel minimum, so a valid candidate wins.
_INVALID_ERROR = 1e3


@float32_geometry
def masked_mean(value: Tensor, mask: Tensor) -> Tensor:
    """sum(value over mask) / max(count, 1); non-finite values outside the mask are ignored."""
    mask = mask.expand_as(value)
    total = torch.where(mask, value, torch.zeros_like(value)).sum()
    return total / mask.sum().clamp(min=1).to(value.dtype)


@float32_geometry
def mono_loss(
    target: Tensor,
    warped: Sequence[Tensor],
    sources: Sequence[Tensor],
    alpha: float = 0.85,
    use_automask: bool = True,
    mask: Tensor | None = None,
    identity_errors: Sequence[Tensor] | None = None,
    valid: Sequence[Tensor] | None = None,
) -> tuple[Tensor, Tensor]:
    """L_mono: minimum reprojection error over sources, auto-masked (Monodepth2).

    Args:
        target: [B,3,H,W] target image.
        warped: per source, [B,3,H,W] the source warped into the target with the student depth.
        sources: per source, [B,3,H,W] the unwarped source (for the auto-mask).
        alpha: SSIM weight.
        use_automask: apply M_auto.
        mask: optional extra [B,1,H,W] bool mask (stage 3: M_static).
        identity_errors: optional, per source, [B,1,H,W] pe(source, target) for the
            auto-mask, when the caller reuses them (they do not depend on the depth); computed
            here otherwise.
        valid: optional, per source, [B,1,H,W] bool: the warp sampled inside that source.
            Given, an outside sample is no candidate of the minimum (nor of the auto-mask's
            comparison), and a pixel with no inside sample is left out; None: every sample
            counts (Monodepth2's border padding).

    Returns:
        (loss, the mask used [B,1,H,W] bool).
    """
    reprojection = [photometric_error(w, target, alpha) for w in warped]
    if valid is not None:
        reprojection = [
            torch.where(v, e, torch.full_like(e, _INVALID_ERROR))
            for e, v in zip(reprojection, valid, strict=True)
        ]
    best, _ = min_over(reprojection)
    keep = torch.ones_like(best, dtype=torch.bool)
    if valid is not None:
        keep = torch.stack(list(valid)).any(dim=0)
    if use_automask:
        if identity_errors is None:
            identity_errors = [photometric_error(s, target, alpha) for s in sources]
        keep = keep & automask(reprojection, identity_errors)
    if mask is not None:
        keep = keep & mask
    return masked_mean(best, keep), keep


@float32_geometry
def coarse_mono_loss(
    target: Tensor,
    sources: Sequence[Tensor],
    depth: Tensor,
    poses: Sequence[Tensor],
    intrinsics: Intrinsics,
    factor: int,
    alpha: float = 0.85,
    use_automask: bool = True,
    mask: Tensor | None = None,
    out_of_view_mask: bool = False,
) -> Tensor:
    """L_mono once more at 1/``factor`` of the size (``loss.mono_coarse``).

    The target and the sources are area-averaged by ``factor``, the depth through its inverse
    (the coarse depth is 1 / the block's mean of 1 / D: exact for any plane, whose inverse
    depth is affine in the pixel; averaging the depth itself draws a road block farther than
    its centre, by 4% for the first block under the horizon at 192x64), the sources are
    warped with it through the scaled intrinsics (:meth:`Intrinsics.scaled`, pixel centres
    kept), then :func:`mono_loss` runs at that size, its auto-mask included. A coarse
    pixel's error trains every full-size pixel under it, and its photometric basin is
    ``factor`` times wider in pixels, so a surface whose depth is off by more than its own
    texture reaches (a near car's plain body) still has a slope to descend.

    Args:
        target: [B,3,H,W] target image; H and W divisible by ``factor``.
        sources: per source, [B,3,H,W] the unwarped source.
        depth: [B,1,H,W] the student's depth in metres, positive everywhere (it is
            inverted; the gradient flows into it).
        poses: per source, [B,4,4] T_src_tgt.
        intrinsics: the cameras at H x W.
        factor: downsampling factor (>= 2).
        alpha: SSIM weight.
        use_automask: apply M_auto (computed at the coarse size).
        mask: optional [B,1,H,W] bool mask at full size (stage 3: M_static); a coarse pixel
            is kept only if every pixel under it is.
        out_of_view_mask: a sample outside a source is no candidate (loss.mono_out_of_view
            "mask"); False: the border value, as at full size.

    Returns:
        The scalar loss.
    """
    H, W = depth.shape[-2:]
    if factor < 2 or H % factor or W % factor:
        raise ValueError(f"coarse_mono_loss: factor {factor} must be >= 2 and divide {H}x{W}")
    h, w = H // factor, W // factor
    cam = intrinsics.scaled(h, w)
    small = [F.avg_pool2d(x, factor) for x in (target, *sources)]
    rays = camera_rays(cam.inverse, h, w)
    depth_c = 1.0 / F.avg_pool2d(1.0 / depth, factor)
    warps = [
        warp_with_depth(src, depth_c, T, cam.K, rays)
        for src, T in zip(small[1:], poses, strict=True)
    ]
    keep = None if mask is None else F.max_pool2d((~mask).float(), factor) == 0
    value, _ = mono_loss(
        small[0],
        [x for x, _ in warps],
        small[1:],
        alpha,
        use_automask,
        keep,
        None,
        [v for _, v in warps] if out_of_view_mask else None,
    )
    return value


@float32_geometry
def residual_loss(
    target: Tensor, synthesized: Sequence[Tensor], valid: Sequence[Tensor], alpha: float = 0.85
) -> tuple[Tensor, Tensor, Tensor]:
    """L_res: pe(I_w sampled at p + u_res, I_t), minimum over the teacher's pairs.

    Args:
        target: [B,3,H,W].
        synthesized: per pair, [B,3,H,W] the warped source I_w sampled at p + u_res.
        valid: per pair, [B,1,H,W] bool (sample inside, pair moving, and gamma valid or, with
            loss.res_mask "flow", only the flow defined).
        alpha: SSIM weight.

    Returns:
        (loss, index of the best pair per pixel [B,1,H,W], any-valid mask [B,1,H,W]).
    """
    errors = [
        torch.where(
            v,
            photometric_error(s, target, alpha),
            torch.full_like(v, _INVALID_ERROR, dtype=target.dtype),
        )
        for s, v in zip(synthesized, valid, strict=True)
    ]
    best, index = min_over(errors)
    any_valid = torch.stack(list(valid)).any(dim=0)
    return masked_mean(best, any_valid), index, any_valid


@float32_geometry
def pp_loss(
    target: Tensor,
    warped: Sequence[Sequence[Tensor]],
    valid: Sequence[Sequence[Tensor]],
    masks: Sequence[Tensor],
    alpha: float = 0.85,
    identity_errors: Sequence[Tensor] | None = None,
) -> Tensor:
    """L_pp: each pair's D_pp reprojects every source; min over sources, masked, mean over pairs.

    Args:
        target: [B,3,H,W].
        warped: warped[j][s] = source s warped into the target with pair j's D_pp and pose s.
        valid: valid[j][s], [B,1,H,W] bool.
        masks: per pair j, [B,1,H,W] bool (M_cert_j of moving pairs, and the student's M_auto
            unless ``identity_errors`` is given).
        alpha: SSIM weight.
        identity_errors: optional, per source s, [B,1,H,W] pe(unwarped source s, target). Given,
            each pair's mask is also ANDed with the teacher's own M_auto: D_pp_j's best valid
            reprojection beats the best unwarped source (``loss.pp_automask = "teacher"``).
    """
    terms = []
    for warped_j, valid_j, mask_j in zip(warped, valid, masks, strict=True):
        errors = [
            torch.where(
                v,
                photometric_error(w, target, alpha),
                torch.full_like(v, _INVALID_ERROR, dtype=target.dtype),
            )
            for w, v in zip(warped_j, valid_j, strict=True)
        ]
        best, _ = min_over(errors)
        any_valid = torch.stack(list(valid_j)).any(dim=0)
        if identity_errors is not None:
            mask_j = mask_j & automask(errors, identity_errors)
        terms.append(masked_mean(best, mask_j & any_valid))
    return torch.stack(terms).mean() if terms else target.new_zeros(())


@float32_geometry
def homography_loss(
    target: Tensor,
    warped: Sequence[Tensor],
    valid: Sequence[Tensor],
    flat_masks: Sequence[Tensor],
    alpha: float = 0.85,
) -> Tensor:
    """L_homo: pe(I_w, I_t) on road pixels, normalised by their count; all sources and scales.

    No pair is left out for standing still: with zero translation the road homography is the
    rotation's, and the term still checks it (unlike the teacher's terms, which need parallax).

    Args:
        target: [B,3,H,W].
        warped: per source, [B,3,H,W] the source warped by the road homography (I_w).
        valid: per source, [B,1,H,W] bool (H p inside the source and in front of it).
        flat_masks: per scale, [B,1,H,W] bool M_flat (from that scale's depth).
        alpha: SSIM weight.
    """
    errors = [photometric_error(w, target, alpha) for w in warped]
    terms = [
        masked_mean(e, v & flat) for flat in flat_masks for e, v in zip(errors, valid, strict=True)
    ]
    return torch.stack(terms).mean() if terms else target.new_zeros(())


@float32_geometry
def consistency_loss(
    depth_mono: Tensor, depth_pp: Tensor, mask: Tensor, form: str = "mean"
) -> Tensor:
    """L_consist: the student's depth against the teacher's, each normalised, on ``mask``.

    ``form`` "mean" (the paper): |D_mono / mean(D_mono) - D_pp / mean(D_pp)|, each map
    normalised by its own mean over the masked pixels of each image. "log_median":
    |(log D_mono - median log D_mono) - (log D_pp - median log D_pp)|, the per-image medians
    over the masked pixels (detached). Both are invariant to a per-image scale of either map
    (they transfer shape, not scale); the log-median form centres each map on its median,
    which median scaling and the ratio GT/pred read, where the mean form centres it on its
    mean, which the far pixels dominate.
    """
    mask = mask & (depth_mono > 0) & (depth_pp > 0)
    if form == "log_median":

        def centred(d: Tensor) -> Tensor:
            log = torch.log(d.clamp(min=1e-6))
            median = _masked_median(log.detach(), mask)
            median = torch.nan_to_num(median, nan=0.0)  # empty mask: the term is 0 anyway
            return log - median[:, None, None, None]

        return masked_mean((centred(depth_mono) - centred(depth_pp)).abs(), mask)
    if form != "mean":
        raise ValueError(f"L_consist form must be 'mean' or 'log_median', not {form!r}")
    count = mask.sum(dim=(1, 2, 3), keepdim=True).clamp(min=1).to(depth_mono.dtype)

    def normalised(d: Tensor) -> Tensor:
        mean = torch.where(mask, d, torch.zeros_like(d)).sum(dim=(1, 2, 3), keepdim=True) / count
        return d / mean.clamp(min=1e-6)

    return masked_mean((normalised(depth_mono) - normalised(depth_pp)).abs(), mask)
