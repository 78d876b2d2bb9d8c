"""The pose prior: the pose net's rotation and direction of travel against a two-view estimate.

Not a term of the paper. The two-view estimate (:mod:`monopp.geometry.two_view`) is
scale-free: it constrains the rotation and the translation's direction, never its length,
so the metric scale still comes from L_homo and the camera height alone. Per pair

    e_R = |vee(R_prior^T R - R^T R_prior) / 2|      ~ the angle between the two rotations
    e_t = |t / |t| - t_prior|                      ~ the angle between the two directions

both in radians for small errors (sin of the angle, exactly, for e_R; 2 sin(angle / 2) for
e_t), each made smooth at zero by a Charbonnier ``sqrt(e^2 + eps^2) - eps``, and the term is
their sum averaged over the pairs whose estimate exists (NaN rows of the prior are skipped;
no pair: exactly 0 with a zero gradient).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor

from monopp.geometry.precision import float32_geometry

__all__ = ["pose_prior_errors", "pose_prior_loss"]

_EPS = 1e-4  # radians: the Charbonnier's smooth core, far below any error that matters
_LENGTH_EPS = 1e-3  # metres: a zero translation has no direction (error ~1 there)


def _vee(M: Tensor) -> Tensor:
    return torch.stack([M[..., 2, 1], M[..., 0, 2], M[..., 1, 0]], dim=-1)


@float32_geometry
def pose_prior_errors(pose: Tensor, prior: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Per-pair rotation and direction errors of ``pose`` against ``prior`` (both [B,4,4]).

    Returns:
        (e_R [B], e_t [B], valid [B] bool): the errors as in the module's docstring (0 where
        the prior is missing) and which pairs have a prior.
    """
    valid = torch.isfinite(prior.flatten(1)).all(dim=1)
    prior = torch.where(valid[:, None, None], prior, torch.eye(4, dtype=prior.dtype,
                                                               device=prior.device))
    R, R0 = pose[:, :3, :3], prior[:, :3, :3]
    M = R0.transpose(1, 2) @ R
    e_rot = _vee((M - M.transpose(1, 2)) / 2).norm(dim=-1)
    t, t0 = pose[:, :3, 3], prior[:, :3, 3]
    direction = t / (t.square().sum(dim=-1, keepdim=True) + _LENGTH_EPS**2).sqrt()
    e_dir = (direction - t0).norm(dim=-1)
    zero = torch.zeros_like(e_rot)
    return torch.where(valid, e_rot, zero), torch.where(valid, e_dir, zero), valid


def pose_prior_loss(poses: Mapping[int, Tensor], priors: Mapping[int, Tensor]) -> Tensor:
    """The pose prior term: mean over pairs with a prior of Charbonnier(e_R) + Charbonnier(e_t).

    Args:
        poses: {offset: [B,4,4]} predicted T_src_tgt (metric translation).
        priors: {offset: [B,4,4]} two-view T_src_tgt (unit translation; NaN where none).
    """
    total, count = None, None
    for offset, pose in poses.items():
        e_rot, e_dir, valid = pose_prior_errors(pose, priors[offset].to(pose))
        smooth = ((e_rot.square() + _EPS**2).sqrt() - _EPS) + (
            (e_dir.square() + _EPS**2).sqrt() - _EPS
        )
        value = (smooth * valid).sum()
        n = valid.sum()
        total = value if total is None else total + value
        count = n if count is None else count + n
    if total is None:
        raise ValueError("pose_prior_loss needs at least one source")
    return total / count.clamp(min=1)
