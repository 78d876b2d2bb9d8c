"""Argument checks shared by the geometry functions (shapes, dtypes, batch sizes)."""

from __future__ import annotations

import torch
from torch import Tensor


def check_tensor(name: str, x: object, shape: tuple[int | str | None, ...]) -> Tensor:
    """Check that ``x`` is a floating tensor whose shape matches ``shape``.

    Args:
        name: argument name used in the error message.
        x: the value to check.
        shape: expected shape; an int fixes a dimension, a string or None accepts any size
            (strings only name the dimension in the message).

    Returns:
        ``x`` unchanged.

    Raises:
        ValueError: if ``x`` is not a floating-point tensor of that shape.
    """
    spec = "[" + ",".join(str(s) if s is not None else "*" for s in shape) + "]"
    if not isinstance(x, Tensor):
        raise ValueError(
            f"argument '{name}' must be a torch.Tensor of shape {spec}, got {type(x).__name__}"
        )
    if not x.is_floating_point():
        raise ValueError(f"argument '{name}' must be a floating-point tensor, got dtype {x.dtype}")
    if x.dim() != len(shape) or any(
        isinstance(s, int) and x.shape[i] != s for i, s in enumerate(shape)
    ):
        raise ValueError(f"argument '{name}' must have shape {spec}, got {tuple(x.shape)}")
    return x


def check_batch(**tensors: Tensor) -> int:
    """Check that the leading (batch) dimensions agree, allowing 1 to broadcast.

    Returns:
        The common batch size.

    Raises:
        ValueError: naming the arguments whose batch sizes disagree.
    """
    sizes = {name: t.shape[0] for name, t in tensors.items()}
    big = {s for s in sizes.values() if s != 1}
    if len(big) > 1:
        listing = ", ".join(f"{n}={s}" for n, s in sizes.items())
        raise ValueError(f"batch sizes disagree ({listing}); each must be B or 1")
    return big.pop() if big else 1


def as_batch_vector(name: str, value: float | Tensor, like: Tensor) -> Tensor:
    """Return a scalar or a [B] tensor as a [B] tensor with ``like``'s dtype and device."""
    if isinstance(value, Tensor):
        if value.dim() == 0:
            value = value.reshape(1)
        if value.dim() != 1:
            raise ValueError(
                f"argument '{name}' must be a float or a [B] tensor, got shape {tuple(value.shape)}"
            )
        return value.to(dtype=like.dtype, device=like.device)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(
            f"argument '{name}' must be a float or a [B] tensor, got {type(value).__name__}"
        )
    return torch.tensor([float(value)], dtype=like.dtype, device=like.device)


def safe_divide(num: Tensor, den: Tensor, eps: float) -> tuple[Tensor, Tensor]:
    """Divide where ``den > eps`` and return 0 elsewhere, computing no inf or NaN anywhere.

    The denominator is replaced by 1 before dividing where it is too small, so neither the
    value nor the gradient of the unselected branch can be non-finite.

    Returns:
        (quotient, valid) with valid = den > eps.
    """
    valid = den > eps
    den_safe = torch.where(valid, den, torch.ones_like(den))
    return torch.where(valid, num / den_safe, torch.zeros_like(num / den_safe)), valid
