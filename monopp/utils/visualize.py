"""Colour maps for logging and reports (no plotting library needed)."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["colorize"]

# Anchor colours of a perceptually ordered dark-to-bright map (black, purple, orange, yellow).
_ANCHORS = torch.tensor(
    [
        [0.0, 0.0, 0.02],
        [0.23, 0.06, 0.44],
        [0.55, 0.16, 0.51],
        [0.87, 0.32, 0.39],
        [0.99, 0.62, 0.27],
        [0.99, 0.99, 0.75],
    ]
)


def colorize(value: Tensor, lo: float | None = None, hi: float | None = None) -> Tensor:
    """[H,W] values -> [3,H,W] RGB in [0, 1]; range from the 5th-95th percentile by default."""
    v = value.detach().float().cpu()
    finite = v[torch.isfinite(v)]
    if lo is None:
        lo = float(finite.quantile(0.05)) if finite.numel() else 0.0
    if hi is None:
        hi = float(finite.quantile(0.95)) if finite.numel() else 1.0
    t = ((v - lo) / max(hi - lo, 1e-12)).clamp(0, 1).nan_to_num(0.0)
    pos = t * (len(_ANCHORS) - 1)
    i = pos.floor().long().clamp(max=len(_ANCHORS) - 2)
    f = (pos - i)[..., None]
    rgb = _ANCHORS[i] * (1 - f) + _ANCHORS[i + 1] * f
    return rgb.permute(2, 0, 1)
