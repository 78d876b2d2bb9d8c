"""The masks of MonoPP: auto-mask, certainty, static scene (flat area is in geometry)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from monopp.geometry import (
    Intrinsics,
    backproject,
    gamma_to_depth,
    inverse_3x3,
    project,
    residual_flow_to_signed_flow,
    signed_flow_to_gamma,
    transform_points,
)
from monopp.geometry.precision import apply_matrix
from monopp.geometry.warp import EDGE_TOLERANCE

__all__ = ["automask", "certainty_mask", "parallax_certainty", "static_mask"]


def automask(reprojection_errors: Sequence[Tensor], identity_errors: Sequence[Tensor]) -> Tensor:
    """M_auto: the best warped source beats the best unwarped source (Monodepth2).

    Pixels where leaving the source unwarped explains the target at least as well (static
    camera, objects moving with the camera, textureless regions) are masked out. Ties count
    as masked, so a standing-still pair is masked everywhere.

    Returns:
        [B,1,H,W] bool.
    """
    best = torch.cat(list(reprojection_errors), dim=1).amin(dim=1, keepdim=True)
    identity = torch.cat(list(identity_errors), dim=1).amin(dim=1, keepdim=True)
    return best < identity


def parallax_certainty(
    m: Tensor,
    pixels: Tensor,
    K: Tensor,
    T_src_tgt: Tensor,
    normal: Tensor,
    height: float | Tensor,
    flow_px: float,
    delta: float,
) -> Tensor:
    """Whether the signed flow determines D_pp to within ``delta`` despite a flow error.

    D_pp is recomputed from m + flow_px and m - flow_px; the pixel is certain when both are
    valid and each agrees with D_pp(m) as M_static compares depths:
    max((D' - D) / D, (D - D') / D') < delta. The depth's sensitivity to the flow is
    |d log D / d m| = D h_s (1 - k)^2 / (|T_z| |p - e| h_t) per pixel: it grows without bound
    at the epipole (|p - e| -> 0), for small T_z and for distant points, which is where a
    flow error of a fraction of a pixel makes D_pp meaningless. (A reprojection check cannot
    see this: there every depth lands on nearly the same source pixel.)

    Args:
        m: [B,1,H,W] signed flow magnitude in pixels (the teacher's output).
        pixels: [B,2,H,W] target pixels.
        K: [B,3,3] intrinsics.
        T_src_tgt: [B,4,4] pose.
        normal: [B,3] target-frame road normal.
        height: camera height h_t, float or [B].
        flow_px: the flow error assumed, in pixels at this resolution (>= 0).
        delta: largest relative depth change that still counts as certain (> 0).

    Returns:
        [B,1,H,W] bool (False wherever D_pp(m) itself is invalid).
    """
    if flow_px < 0 or delta <= 0:
        raise ValueError(f"need flow_px >= 0 and delta > 0, got flow_px={flow_px}, delta={delta}")
    with torch.no_grad():

        def depth(flow: Tensor) -> Tensor:
            gamma, valid = signed_flow_to_gamma(flow, pixels, K, T_src_tgt, normal, height)
            d, positive = gamma_to_depth(gamma, pixels, K, normal, height, return_valid=True)
            return torch.where(valid & positive, d, torch.zeros_like(d))

        m = m.detach()
        d0 = depth(m)
        if flow_px == 0:
            return d0 > 0
        return static_mask(depth(m + flow_px), d0, delta) & static_mask(
            depth(m - flow_px), d0, delta
        )


def certainty_mask(
    u_res: Tensor,
    depth_pp: Tensor,
    pixels: Tensor,
    K: Tensor,
    T_src_tgt: Tensor,
    H_src_tgt: Tensor,
    eps_px: float,
    valid: Tensor | None = None,
    *,
    normal: Tensor | None = None,
    height: float | Tensor | None = None,
    flow_px: float = 0.0,
    delta: float = 0.2,
) -> Tensor:
    """M_cert: the teacher's depth is consistent with its flow and determined by it.

    Two tests (docs/masks.md):

    * Agreement (GEOMETRY.md): p + u_res is the pixel's position in the homography-warped
      source I_w; lifting p to D_pp and projecting with (R_ts, t_ts) gives its source pixel
      q, which sits in I_w at H_ts^-1 q. With consistent formulas the two agree for any flow,
      so this removes only broken pixels (tiny T_z, 1 + S <= 0, D_pp <= 0, clamped depths,
      q outside the source).
    * Parallax (with ``flow_px > 0``; :func:`parallax_certainty`): a flow error of
      ``flow_px`` changes D_pp by less than ``delta``. This is what removes the pixels around
      the epipole, where the paper's eq. 10 means to (and where the agreement test passes,
      since every depth projects to nearly the same pixel there).

    Args:
        u_res: [B,2,H,W] residual flow.
        depth_pp: [B,1,H,W] planar-parallax depth (<= 0 = invalid).
        pixels: [B,2,H,W] target pixels.
        K: [B,3,3] intrinsics.
        T_src_tgt: [B,4,4] pose.
        H_src_tgt: [B,3,3] road homography.
        eps_px: agreement threshold in pixels (paper: 5 at 640 px width; scale with W / 640).
        valid: optional [B,1,H,W] bool to combine with (e.g. the gamma validity).
        normal: [B,3] road normal; needed when ``flow_px > 0``.
        height: camera height, float or [B]; needed when ``flow_px > 0``.
        flow_px: flow error for the parallax test, pixels at this resolution (scale with
            W / 640); 0 = agreement test only.
        delta: largest relative change of D_pp under that flow error.

    Returns:
        [B,1,H,W] bool.
    """
    height_px, width = depth_pp.shape[-2:]
    positive = depth_pp > 0
    depth = torch.where(positive, depth_pp, torch.ones_like(depth_pp))
    X = transform_points(T_src_tgt, backproject(depth, Intrinsics(K, height_px, width).inverse))
    q, z = project(X, K)
    q_h = torch.cat([q, torch.ones_like(q[:, :1])], dim=1)
    back = apply_matrix(inverse_3x3(H_src_tgt), q_h)  # float32, closed form, no TF32
    w = back[:, 2:3]
    front = w > 1e-9
    p_w = back[:, :2] / torch.where(front, w, torch.ones_like(w))
    dist = (p_w - (pixels + u_res)).norm(dim=1, keepdim=True)
    inside = (
        (q[:, :1] >= -EDGE_TOLERANCE)
        & (q[:, :1] <= width - 1 + EDGE_TOLERANCE)
        & (q[:, 1:] >= -EDGE_TOLERANCE)
        & (q[:, 1:] <= height_px - 1 + EDGE_TOLERANCE)
    )
    mask = positive & (z > 0) & front & inside & (dist < eps_px)
    if flow_px > 0:
        if normal is None or height is None:
            raise ValueError("certainty_mask: flow_px > 0 needs the road normal and height")
        m = residual_flow_to_signed_flow(u_res, pixels, K, T_src_tgt)
        mask = mask & parallax_certainty(m, pixels, K, T_src_tgt, normal, height, flow_px, delta)
    return mask if valid is None else mask & valid


def static_mask(depth_mono: Tensor, depth_pp: Tensor, delta: float = 0.2) -> Tensor:
    """M_static: the student and planar-parallax depths agree within ``delta`` (relative).

    max((D_mono - D_pp) / D_pp, (D_pp - D_mono) / D_mono) < delta; False where either is <= 0.

    Returns:
        [B,1,H,W] bool.
    """
    ok = (depth_mono > 0) & (depth_pp > 0)
    dm = torch.where(ok, depth_mono, torch.ones_like(depth_mono))
    dp = torch.where(ok, depth_pp, torch.ones_like(depth_pp))
    rel = torch.maximum((dm - dp) / dp, (dp - dm) / dm)
    return ok & (rel < delta)
