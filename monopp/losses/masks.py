"""The masks of MonoPP: auto-mask, certainty, static scene (flat area is in geometry)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from monopp.geometry import Intrinsics, backproject, project, transform_points
from monopp.geometry.warp import EDGE_TOLERANCE

__all__ = ["automask", "certainty_mask", "static_mask"]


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


def certainty_mask(
    u_res: Tensor,
    depth_pp: Tensor,
    pixels: Tensor,
    K: Tensor,
    T_src_tgt: Tensor,
    H_src_tgt: Tensor,
    eps_px: float,
    valid: Tensor | None = None,
) -> Tensor:
    """M_cert: the residual flow and the planar-parallax depth agree on where a pixel goes.

    p + u_res is the pixel's position in the homography-warped source I_w. Lifting p to
    D_pp and projecting with (R_ts, t_ts) gives its source pixel q, which sits in I_w at
    H_ts^-1 q. With consistent formulas the two agree for any flow, so the mask removes only
    broken pixels (near the epipole, tiny T_z, 1 + S <= 0, D_pp <= 0, clamped depths).

    Args:
        u_res: [B,2,H,W] residual flow.
        depth_pp: [B,1,H,W] planar-parallax depth (<= 0 = invalid).
        pixels: [B,2,H,W] target pixels.
        K: [B,3,3] intrinsics.
        T_src_tgt: [B,4,4] pose.
        H_src_tgt: [B,3,3] road homography.
        eps_px: agreement threshold in pixels (paper: 5 at 640 px width; scale with W / 640).
        valid: optional [B,1,H,W] bool to combine with (e.g. the gamma validity).

    Returns:
        [B,1,H,W] bool.
    """
    height, width = depth_pp.shape[-2:]
    positive = depth_pp > 0
    depth = torch.where(positive, depth_pp, torch.ones_like(depth_pp))
    X = transform_points(T_src_tgt, backproject(depth, Intrinsics(K, height, width).inverse))
    q, z = project(X, K)
    q_h = torch.cat([q, torch.ones_like(q[:, :1])], dim=1)
    back = torch.einsum("brc,bchw->brhw", torch.linalg.inv(H_src_tgt), q_h)
    w = back[:, 2:3]
    front = w > 1e-9
    p_w = back[:, :2] / torch.where(front, w, torch.ones_like(w))
    dist = (p_w - (pixels + u_res)).norm(dim=1, keepdim=True)
    inside = (
        (q[:, :1] >= -EDGE_TOLERANCE)
        & (q[:, :1] <= width - 1 + EDGE_TOLERANCE)
        & (q[:, 1:] >= -EDGE_TOLERANCE)
        & (q[:, 1:] <= height - 1 + EDGE_TOLERANCE)
    )
    mask = positive & (z > 0) & front & inside & (dist < eps_px)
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
