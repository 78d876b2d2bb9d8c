"""Mixed-precision helpers for the networks."""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["Float32"]


class Float32(nn.Module):
    """Runs the wrapped module in float32 with autocast off (its input cast up).

    Used for the sigmoid heads of a network that otherwise runs in bfloat16: their outputs
    become depths and flows through affine maps that a bf16 logit would round visibly.
    """

    def __init__(self, module: nn.Module):
        super().__init__()
        self.module = module

    def forward(self, x: Tensor) -> Tensor:  # noqa: D102
        with torch.autocast(x.device.type, enabled=False):
            return self.module(x.float())
