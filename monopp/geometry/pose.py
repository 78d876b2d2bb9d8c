"""Rotations and rigid transforms in closed form.

A pose T_a_b [B,4,4] maps points of frame b into frame a: X_a = R X_b + t.
"""

from __future__ import annotations

import torch
from torch import Tensor

from monopp.geometry._checks import check_batch, check_tensor
from monopp.geometry.precision import float32_geometry, matmul

__all__ = ["axis_angle_to_matrix", "make_pose", "invert_pose"]

# Below this angle (radians) the Rodrigues coefficients come from their Taylor series.
_SMALL_ANGLE = 1e-4


@float32_geometry
def axis_angle_to_matrix(axis_angle: Tensor) -> Tensor:
    """Rotation matrices from axis-angle vectors (Rodrigues' formula).

    R = I + a [w]x + b [w]x^2 with a = sin(t)/t, b = (1 - cos t)/t^2, t = |w|. Near t = 0 the
    coefficients come from their series, so values and gradients stay finite at zero.

    Args:
        axis_angle: [B,3] rotation axis times angle in radians.

    Returns:
        [B,3,3] rotation matrices.
    """
    check_tensor("axis_angle", axis_angle, ("B", 3))
    theta2 = (axis_angle * axis_angle).sum(dim=-1)
    small = theta2 < _SMALL_ANGLE**2
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = theta2_safe.sqrt()
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2_safe)
    wx, wy, wz = axis_angle.unbind(dim=-1)
    zero = torch.zeros_like(wx)
    skew = torch.stack(
        [
            torch.stack([zero, -wz, wy], dim=-1),
            torch.stack([wz, zero, -wx], dim=-1),
            torch.stack([-wy, wx, zero], dim=-1),
        ],
        dim=-2,
    )
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device).expand_as(skew)
    return eye + a[:, None, None] * skew + b[:, None, None] * matmul(skew, skew)


@float32_geometry
def make_pose(R: Tensor, t: Tensor) -> Tensor:
    """Stack a rotation [B,3,3] and a translation [B,3] into a [B,4,4] rigid transform."""
    check_tensor("R", R, ("B", 3, 3))
    check_tensor("t", t, ("B", 3))
    batch = check_batch(R=R, t=t)
    T = torch.zeros(batch, 4, 4, dtype=R.dtype, device=R.device)
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    T[:, 3, 3] = 1
    return T


@float32_geometry
def invert_pose(T: Tensor) -> Tensor:
    """Inverse of a rigid transform in closed form: (R, t) -> (R^T, -R^T t)."""
    check_tensor("T", T, ("B", 4, 4))
    R_inv = T[:, :3, :3].transpose(1, 2)
    t_inv = -matmul(R_inv, T[:, :3, 3:4])[..., 0]
    return make_pose(R_inv, t_inv)
