"""Multi-scale U-Net decoder with skip connections (the Monodepth2 decoder shape)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["DepthDecoder", "UNetDecoder", "disp_to_depth"]

DECODER_CHANNELS = (16, 32, 64, 128, 256)


class ConvBlock(nn.Module):
    """3x3 convolution (reflection padded) followed by ELU."""

    def __init__(self, in_ch: int, out_ch: int):
        super().__init__()
        self.conv = nn.Conv2d(in_ch, out_ch, 3, padding=1, padding_mode="reflect")
        self.act = nn.ELU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:  # noqa: D102
        return self.act(self.conv(x))


class UNetDecoder(nn.Module):
    """Five upsampling stages from the 1/32 features to full resolution, sigmoid heads.

    Stage i (4 down to 0) convolves, upsamples by 2 (nearest), concatenates the encoder
    skip at that resolution (none at full resolution) and convolves again. Heads at the
    requested scales (0 = full resolution, s = 1/2^s) output ``num_out`` sigmoid channels.

    Args:
        num_ch_enc: channels of the five encoder features (stem, stages 1-4).
        scales: scales that get an output head.
        num_out: channels per head.
    """

    def __init__(
        self, num_ch_enc: Sequence[int], scales: Sequence[int] = (0, 1, 2, 3), num_out: int = 1
    ):
        super().__init__()
        if len(num_ch_enc) != 5:
            raise ValueError(f"num_ch_enc must list 5 feature widths, got {list(num_ch_enc)}")
        if not scales or any(s not in range(4) for s in scales):
            raise ValueError(f"scales must be a non-empty subset of 0..3, got {list(scales)}")
        self.scales = tuple(sorted(scales))
        self.num_ch_enc = tuple(num_ch_enc)
        self.up_a = nn.ModuleList()
        self.up_b = nn.ModuleList()
        for i in range(4, -1, -1):
            in_a = num_ch_enc[-1] if i == 4 else DECODER_CHANNELS[i + 1]
            self.up_a.append(ConvBlock(in_a, DECODER_CHANNELS[i]))
            in_b = DECODER_CHANNELS[i] + (num_ch_enc[i - 1] if i > 0 else 0)
            self.up_b.append(ConvBlock(in_b, DECODER_CHANNELS[i]))
        self.heads = nn.ModuleDict(
            {
                str(s): nn.Conv2d(
                    DECODER_CHANNELS[s], num_out, 3, padding=1, padding_mode="reflect"
                )
                for s in self.scales
            }
        )

    def forward(
        self, features: Sequence[Tensor], scales: Sequence[int] | None = None
    ) -> list[Tensor | None]:
        """Return [out_scale0, out_scale1, ...] (None for scales not asked for).

        Args:
            features: the five encoder feature maps.
            scales: which heads to evaluate (default: all of this decoder's); the others are
                skipped, so inference can compute only the full-resolution output.
        """
        wanted = self.scales if scales is None else tuple(scales)
        outputs: list[Tensor | None] = [None] * 4
        x = features[-1]
        for step, i in enumerate(range(4, -1, -1)):
            x = self.up_a[step](x)
            x = F.interpolate(x, scale_factor=2.0, mode="nearest")
            if i > 0:
                x = torch.cat([x, features[i - 1]], dim=1)
            x = self.up_b[step](x)
            if i in wanted and str(i) in self.heads:
                outputs[i] = torch.sigmoid(self.heads[str(i)](x))
        return outputs


class DepthDecoder(UNetDecoder):
    """Sigmoid disparity at scales 0-3 (see :func:`disp_to_depth`)."""

    def __init__(self, num_ch_enc: Sequence[int], scales: Sequence[int] = (0, 1, 2, 3)):
        super().__init__(num_ch_enc, scales, num_out=1)

    def start_at_depth(self, depth: float, min_depth: float, max_depth: float) -> None:
        """Bias the heads so that the untrained decoder predicts about ``depth`` everywhere.

        The sigmoid s with 1/depth = 1/max + (1/min - 1/max) s is solved for and its logit put
        in the head biases (weights shrunk 10x so the bias dominates at the start).
        """
        s = (1.0 / depth - 1.0 / max_depth) / (1.0 / min_depth - 1.0 / max_depth)
        logit = math.log(s / (1.0 - s))
        with torch.no_grad():
            for head in self.heads.values():
                head.weight.mul_(0.1)
                head.bias.fill_(logit)


def disp_to_depth(disp: Tensor, min_depth: float, max_depth: float) -> Tensor:
    """Map a sigmoid disparity in [0, 1] to depth in [min_depth, max_depth] (metres).

    Linear in inverse depth: 1/D = 1/max + (1/min - 1/max) disp.
    """
    if not 0 < min_depth < max_depth:
        raise ValueError(f"need 0 < min_depth < max_depth, got {min_depth}, {max_depth}")
    inv = 1.0 / max_depth + (1.0 / min_depth - 1.0 / max_depth) * disp
    return 1.0 / inv
