"""Multi-scale U-Net decoder with skip connections (the Monodepth2 decoder shape)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["DepthDecoder", "UNetDecoder", "disp_to_depth", "live_sigmoid"]

DECODER_CHANNELS = (16, 32, 64, 128, 256)


class _LiveSigmoid(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: Tensor, floor: float) -> Tensor:  # noqa: D102
        s = torch.sigmoid(x)
        ctx.save_for_backward(s)
        ctx.floor = floor
        return s

    @staticmethod
    def backward(ctx, grad: Tensor):  # noqa: D102
        (s,) = ctx.saved_tensors
        return grad * (s * (1.0 - s)).clamp_min(ctx.floor), None


def live_sigmoid(x: Tensor, floor: float = 1e-6) -> Tensor:
    """torch.sigmoid whose backward uses a slope of at least ``floor``.

    The forward is the sigmoid, bit for bit. Its slope s (1 - s) is exactly 0 in float32 once
    the sigmoid rounds to 0 or 1, and below Adam's epsilon long before: a depth head whose
    logits all got there (every pixel at model.max_depth or model.min_depth, measured after
    large early steps) has no gradient left and never moves again. With the slope floored the
    loss still reaches the logits, and Adam's normalised steps bring them back. At 1e-6 the
    floor acts only for |logit| > 13.8. ``floor`` 0, or no grad mode (inference, export):
    plain torch.sigmoid.
    """
    if floor > 0 and torch.is_grad_enabled() and x.requires_grad:
        return _LiveSigmoid.apply(x, floor)
    return torch.sigmoid(x)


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

    activation = staticmethod(torch.sigmoid)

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
                outputs[i] = self.activation(self.heads[str(i)](x))
        return outputs


class DepthDecoder(UNetDecoder):
    """Sigmoid disparity at scales 0-3 (see :func:`disp_to_depth`).

    Args:
        num_ch_enc: channels of the five encoder features.
        scales: scales that get an output head.
        slope_floor: the heads' backward slope floor (:func:`live_sigmoid`; 0 = the plain
            sigmoid, ``model.depth_slope_floor``).
    """

    def __init__(
        self,
        num_ch_enc: Sequence[int],
        scales: Sequence[int] = (0, 1, 2, 3),
        slope_floor: float = 0.0,
    ):
        super().__init__(num_ch_enc, scales, num_out=1)
        if not 0 <= slope_floor < 0.25:
            raise ValueError(f"slope_floor must be in [0, 0.25), got {slope_floor}")
        self.slope_floor = float(slope_floor)

    def activation(self, x: Tensor) -> Tensor:  # noqa: D102
        return live_sigmoid(x, self.slope_floor)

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
