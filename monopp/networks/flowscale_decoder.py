"""The teacher's Flowscale decoder: signed residual-flow magnitude from paired features."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from monopp.networks.depth_decoder import UNetDecoder

__all__ = ["FlowscaleDecoder"]


class FlowscaleDecoder(nn.Module):
    """Predict the signed flow magnitude m (pixels along v / |v|) at scales 0-3.

    The input at each level is the concatenation of the mono encoder's features of the target
    image and the warping encoder's features of the homography-warped source. A sigmoid s is
    mapped to m = (W / 640) (f_min + (f_max - f_min) s) pixels, W the image width; the last
    layers start at zero so s = 0.5 everywhere, which is m = 0 (the road plane) for the
    default symmetric range.

    Args:
        num_ch_mono: the mono encoder's five feature widths.
        num_ch_warp: the warping encoder's five feature widths.
        flow_min: smallest m in pixels at 640 px width (paper: -100).
        flow_max: largest m in pixels at 640 px width (paper: 100).
        scales: output scales.
    """

    def __init__(
        self,
        num_ch_mono: Sequence[int],
        num_ch_warp: Sequence[int],
        flow_min: float = -100.0,
        flow_max: float = 100.0,
        scales: Sequence[int] = (0, 1, 2, 3),
    ):
        super().__init__()
        if not flow_min < flow_max:
            raise ValueError(f"need flow_min < flow_max, got {flow_min}, {flow_max}")
        self.flow_min, self.flow_max = float(flow_min), float(flow_max)
        channels = [a + b for a, b in zip(num_ch_mono, num_ch_warp, strict=True)]
        self.decoder = UNetDecoder(channels, scales, num_out=1)
        for head in self.decoder.heads.values():
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)

    @property
    def scales(self) -> tuple[int, ...]:
        """Scales with an output head."""
        return self.decoder.scales

    def forward(
        self, mono_features: Sequence[Tensor], warp_features: Sequence[Tensor], image_width: int
    ) -> list[Tensor | None]:
        """Signed flow magnitude [B,1,H_s,W_s] per scale, in pixels of the FULL-resolution image."""
        paired = [
            torch.cat([a, b], dim=1) for a, b in zip(mono_features, warp_features, strict=True)
        ]
        sigmoids = self.decoder(paired)
        factor = image_width / 640.0
        return [
            None if s is None else factor * (self.flow_min + (self.flow_max - self.flow_min) * s)
            for s in sigmoids
        ]
