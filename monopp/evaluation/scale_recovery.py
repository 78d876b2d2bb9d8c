"""Scale recovery for scale-less depth from the known camera height (paper appendix).

A depth map that is right up to a scale s (monocular self-supervision without MonoPP) puts the
road at s times the camera height. Estimating the camera height h_est from the predicted depth
and rescaling by ``known_height / h_est`` gives metric depth ("Monodepth2 scaled by camera
height", and the zero-shot setting, trained on one camera and tested on another).

Two estimators, both on the road pixels of :func:`monopp.geometry.flat_area_mask` (surface
normal within a few degrees of the road normal N, inside the road trapezoid, small planar
parallax after a height rescale, so the mask does not depend on the depth's scale):

* ``"median"`` (appendix method 2): the median over the road pixels of N . X, the height each
  pixel implies (:func:`monopp.geometry.normals.camera_height_from_depth`).
* ``"ransac"`` (method 1): a RANSAC road plane through the road pixels' 3D points; h_est is the
  camera's distance from it (:func:`monopp.geometry.normals.camera_height_ransac`). The flat
  mask also holds surfaces parallel to the road (sidewalk tops, 0.15 m up), which a plane fit
  happily tilts across; so RANSAC only sees the flat pixels whose implied height N . X lies
  within ``height_band`` (default 5 %) of the median implied height.

When the flat mask holds fewer than ``min_pixels`` pixels (a poor prediction whose road is not
flat) the estimators fall back to every pixel of the road trapezoid, and ``fallback`` says so;
when no estimate exists at all the scale is NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from monopp.geometry.normals import (
    DEFAULT_TRAPEZOID,
    camera_height_from_depth,
    camera_height_ransac,
    flat_area_mask,
    trapezoid_mask,
)
from monopp.geometry.projection import backproject

__all__ = ["METHODS", "ScaleRecovery", "recover_scale", "road_mask", "scale_by_camera_height"]

METHODS = ("median", "ransac")


@dataclass
class ScaleRecovery:
    """The result of :func:`recover_scale` for a batch.

    Attributes:
        scale: [B] factor that makes the depth metric (known height / estimated height);
            NaN where no estimate exists.
        estimated_height: [B] camera height implied by the unscaled depth (depth's unit).
        known_height: [B] the camera height in metres it was scaled to.
        num_pixels: [B] road pixels the estimate used.
        fallback: [B] bool, True where the flat mask was too small and the whole road
            trapezoid was used instead.
        normal: [B,3] the road normal used (RANSAC: the fitted plane's normal).
    """

    scale: Tensor
    estimated_height: Tensor
    known_height: Tensor
    num_pixels: Tensor
    fallback: Tensor
    normal: Tensor


def _implied_heights(depth: Tensor, K: Tensor, normal: Tensor) -> Tensor:
    """N . X per pixel [B,1,H,W]: the camera height a pixel implies if it lies on the road."""
    points = backproject(depth, torch.linalg.inv(K.to(depth.dtype)))
    return (points * normal.to(depth.dtype)[:, :, None, None]).sum(dim=1, keepdim=True)


def road_mask(
    depth: Tensor,
    K: Tensor,
    normal: Tensor,
    camera_height: float | Tensor,
    max_angle_deg: float = 3.0,
    max_gamma: float = 0.05,
    normal_offset: int = 1,
    trapezoid: tuple[float, float, float, float, float, float] = DEFAULT_TRAPEZOID,
    min_pixels: int = 20,
) -> tuple[Tensor, Tensor]:
    """Road pixels for scale recovery: the flat mask, or the trapezoid where it is too small.

    Args:
        depth: [B,1,H,W] depth (any scale, > 0).
        K: [B,3,3] intrinsics at (H, W).
        normal: [B,3] road normal (camera towards road).
        camera_height: known camera height (m), float or [B]; only used for the parallax test
            after the scale-free rescale, so the mask does not depend on depth's scale.
        max_angle_deg: largest angle between a surface normal and N.
        max_gamma: largest |gamma| of a road pixel.
        normal_offset: neighbour offset of the surface normals.
        trapezoid: road region, normalised (see :func:`monopp.geometry.normals.trapezoid_mask`).
        min_pixels: fewer flat pixels than this fall back to the trapezoid.

    Returns:
        (mask [B,1,H,W] bool, fallback [B] bool).
    """
    flat = flat_area_mask(
        depth,
        K,
        normal,
        camera_height,
        n=normal_offset,
        max_angle_deg=max_angle_deg,
        max_gamma=max_gamma,
        trapezoid=trapezoid,
        rescale_to_height=True,
    )
    region = trapezoid_mask(*depth.shape[-2:], trapezoid, depth.device) & (depth > 0)
    fallback = flat.flatten(1).sum(1) < min_pixels
    mask = torch.where(fallback[:, None, None, None], region, flat)
    return mask, fallback


def recover_scale(
    depth: Tensor,
    K: Tensor,
    normal: Tensor,
    camera_height: float | Tensor,
    method: str = "median",
    max_angle_deg: float = 3.0,
    max_gamma: float = 0.05,
    normal_offset: int = 1,
    trapezoid: tuple[float, float, float, float, float, float] = DEFAULT_TRAPEZOID,
    min_pixels: int = 20,
    ransac_iterations: int = 200,
    inlier_threshold: float = 0.01,
    height_band: float = 0.05,
    generator: torch.Generator | None = None,
) -> ScaleRecovery:
    """The factor that rescales a scale-less depth map to the known camera height.

    Args:
        depth: [B,1,H,W] depth (any scale, > 0).
        K: [B,3,3] intrinsics at (H, W).
        normal: [B,3] road normal in the camera frame (camera towards road).
        camera_height: known camera height in metres, float or [B].
        method: "median" (appendix method 2) or "ransac" (method 1).
        max_angle_deg: flat mask: largest normal angle.
        max_gamma: flat mask: largest |gamma|.
        normal_offset: flat mask: neighbour offset of the surface normals.
        trapezoid: flat mask: the road region.
        min_pixels: fewer flat pixels fall back to the trapezoid.
        ransac_iterations: RANSAC hypotheses (method "ransac").
        inlier_threshold: RANSAC inlier distance as a fraction of the median depth.
        height_band: RANSAC input: flat pixels whose implied height is within this fraction
            of the median implied height.
        generator: random generator of the RANSAC sampling (default: seeded with 0, so the
            result is reproducible).

    Returns:
        The :class:`ScaleRecovery`; ``depth * scale`` is metric.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    depth = depth.detach()
    batch = depth.shape[0]
    known = torch.as_tensor(camera_height, dtype=depth.dtype, device=depth.device)
    known = known.expand(batch).clone() if known.ndim == 0 else known.reshape(batch)
    with torch.no_grad():
        mask, fallback = road_mask(
            depth,
            K,
            normal,
            known,
            max_angle_deg=max_angle_deg,
            max_gamma=max_gamma,
            normal_offset=normal_offset,
            trapezoid=trapezoid,
            min_pixels=min_pixels,
        )
        if method == "median":
            estimate = camera_height_from_depth(depth, K, normal, mask)
            used_normal = normal.to(depth.dtype)
        else:
            if generator is None:
                generator = torch.Generator(device=depth.device)
                generator.manual_seed(0)
            median = camera_height_from_depth(depth, K, normal, mask)
            implied = _implied_heights(depth, K, normal)
            band = (implied / median[:, None, None, None] - 1).abs() < height_band
            estimate, used_normal = camera_height_ransac(
                depth,
                K,
                mask & band,
                normal_prior=normal.to(depth.dtype),
                iterations=ransac_iterations,
                inlier_threshold=inlier_threshold,
                generator=generator,
            )
        ok = torch.isfinite(estimate) & (estimate > 0)
        nan = torch.full_like(estimate, float("nan"))
        scale = torch.where(ok, known / torch.where(ok, estimate, torch.ones_like(estimate)), nan)
    return ScaleRecovery(
        scale=scale,
        estimated_height=estimate,
        known_height=known,
        num_pixels=mask.flatten(1).sum(1),
        fallback=fallback,
        normal=used_normal,
    )


def scale_by_camera_height(
    depth: Tensor, K: Tensor, normal: Tensor, camera_height: float | Tensor, **kwargs
) -> tuple[Tensor, ScaleRecovery]:
    """Rescale a scale-less depth map to metres with :func:`recover_scale`.

    Items without an estimate (NaN scale) are returned unscaled.

    Args:
        depth: [B,1,H,W] depth (any scale).
        K: [B,3,3] intrinsics.
        normal: [B,3] road normal.
        camera_height: known camera height (m), float or [B].
        **kwargs: settings of :func:`recover_scale` (method, mask thresholds, ...).

    Returns:
        (metric depth [B,1,H,W], the recovery).
    """
    recovery = recover_scale(depth, K, normal, camera_height, **kwargs)
    factor = torch.where(
        torch.isfinite(recovery.scale), recovery.scale, torch.ones_like(recovery.scale)
    )
    return depth * factor[:, None, None, None], recovery
