"""Float32 geometry under mixed precision, and exact small-matrix arithmetic.

Under fp16/bf16 autocast the geometry must not follow the networks into half precision: a
pixel coordinate near u = 600 rounds to 0.5 px in fp16 and to 4 px in bf16, ``K X`` overflows
fp16 beyond about 655 px at 100 m, and ``torch.linalg.inv`` refuses half tensors. With
``torch.backends.cuda.matmul.allow_tf32`` on, CUDA matmuls and einsums may also round their
float32 inputs to TF32's 10-bit mantissa. So:

* :func:`float32_geometry` makes a function run with autocast off and its float16/bfloat16
  tensor arguments cast up to float32 (float64 stays float64);
* :func:`matmul` and :func:`apply_matrix` multiply small matrices as explicit sums of
  elementwise products, which never take a TF32 or reduced-precision path;
* :func:`inverse_3x3` inverts a batch of 3x3 matrices in closed form (no solver, no host
  synchronisation, works for any float dtype).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable
from typing import Any, TypeVar

import torch
from torch import Tensor

from monopp.geometry.camera import Intrinsics

__all__ = ["HALF_DTYPES", "apply_matrix", "float32_geometry", "inverse_3x3", "matmul", "up"]

HALF_DTYPES = (torch.float16, torch.bfloat16)
_AUTOCAST_DEVICES = ("cpu", "cuda")

_Fn = TypeVar("_Fn", bound=Callable[..., Any])


def up(value: Any) -> Any:
    """``value`` with float16/bfloat16 tensors cast to float32.

    Also inside lists, tuples and :class:`~monopp.geometry.camera.Intrinsics`; everything else
    is returned unchanged.
    """
    if isinstance(value, Tensor):
        return value.float() if value.dtype in HALF_DTYPES else value
    if type(value) in (list, tuple):
        return type(value)(up(v) for v in value)
    if isinstance(value, Intrinsics) and value.K.dtype in HALF_DTYPES:
        return value.to(dtype=torch.float32)
    return value


def float32_geometry(fn: _Fn) -> _Fn:
    """Decorator: run ``fn`` with autocast off and half-precision tensor arguments in float32.

    Results are then float32 (or float64 for float64 inputs) whatever autocast context the
    caller is in; gradients flow back to the half-precision inputs through the casts.
    """

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        args = tuple(up(a) for a in args)
        kwargs = {k: up(v) for k, v in kwargs.items()}
        active = [d for d in _AUTOCAST_DEVICES if torch.is_autocast_enabled(d)]
        if not active:
            return fn(*args, **kwargs)
        with contextlib.ExitStack() as stack:
            for device_type in active:
                stack.enter_context(torch.autocast(device_type, enabled=False))
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def matmul(A: Tensor, B: Tensor) -> Tensor:
    """A @ B for small matrices [..., n, k] x [..., k, m] as a sum of k elementwise products.

    Batch dimensions broadcast as in :func:`torch.matmul`. Float32 stays float32 on every
    device (no TF32, no reduced-precision reduction).
    """
    if A.dim() < 2 or B.dim() < 2 or A.shape[-1] != B.shape[-2]:
        raise ValueError(f"matmul needs [..., n, k] and [..., k, m], got {A.shape}, {B.shape}")
    out = A[..., :, 0:1] * B[..., 0:1, :]
    for i in range(1, A.shape[-1]):
        out = out + A[..., :, i : i + 1] * B[..., i : i + 1, :]
    return out


def apply_matrix(M: Tensor, x: Tensor) -> Tensor:
    """[B,R,C] matrices times a [B,C,H,W] map of vectors -> [B,R,H,W] (batch 1 broadcasts).

    Computed as a sum over C of elementwise products (see the module docstring).
    """
    if M.dim() != 3 or x.dim() != 4 or M.shape[2] != x.shape[1]:
        raise ValueError(f"apply_matrix needs [B,R,C] and [B,C,H,W], got {M.shape}, {x.shape}")
    out = M[:, :, 0, None, None] * x[:, None, 0]
    for c in range(1, M.shape[2]):
        out = out + M[:, :, c, None, None] * x[:, None, c]
    return out


def inverse_3x3(M: Tensor, return_valid: bool = False) -> Tensor | tuple[Tensor, Tensor]:
    """Inverse of a batch of 3x3 matrices [..., 3, 3] in closed form: adjugate / determinant.

    Args:
        M: [..., 3, 3] floating matrices.
        return_valid: also return where the determinant is non-zero ([...] bool).

    Returns:
        The inverses [..., 3, 3]; where the determinant is exactly 0 the adjugate is returned
        instead (finite, but not an inverse; ``valid`` says where).
    """
    if M.dim() < 2 or M.shape[-2:] != (3, 3):
        raise ValueError(f"inverse_3x3 needs [..., 3, 3] matrices, got shape {tuple(M.shape)}")
    a, b, c = M[..., 0, 0], M[..., 0, 1], M[..., 0, 2]
    d, e, f = M[..., 1, 0], M[..., 1, 1], M[..., 1, 2]
    g, h, i = M[..., 2, 0], M[..., 2, 1], M[..., 2, 2]
    # cofactors C_rc; the inverse is C^T / det
    c00, c01, c02 = e * i - f * h, f * g - d * i, d * h - e * g
    c10, c11, c12 = c * h - b * i, a * i - c * g, b * g - a * h
    c20, c21, c22 = b * f - c * e, c * d - a * f, a * e - b * d
    det = a * c00 + b * c01 + c * c02
    valid = det != 0
    det = torch.where(valid, det, torch.ones_like(det))[..., None, None]
    adjugate = torch.stack(
        [
            torch.stack([c00, c10, c20], dim=-1),
            torch.stack([c01, c11, c21], dim=-1),
            torch.stack([c02, c12, c22], dim=-1),
        ],
        dim=-2,
    )
    inverse = adjugate / det
    return (inverse, valid) if return_valid else inverse
