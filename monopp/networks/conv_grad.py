"""A faster weight gradient for convolutions with a tiny output, on the CPU in float32.

Why: at the demo's 192x64 input a ResNet's last stage runs its 512-channel 3x3 convolutions on
a 2x6 map. For that shape the CPU's default (oneDNN) weight gradient took 14-25 ms a call
on the 2-core AMD EPYC with AVX2 only (torch 2.14), 10x its forward; the same gradient as one
matrix product of the output gradient with the unfolded input takes 2.7 ms. Fifteen such
calls a training step (three encoders, five passes) were a fifth of the demo's step time
(docs/experiments.md "Fewer, larger passes and a cheaper weight gradient").

What: :func:`use_gemm_weight_grad` turns the ``nn.Conv2d`` modules of a network into
:class:`GemmGradConv2d` (the same parameters and state dict). Where the convolution's output
has at most ``max_area`` positions, grouping 1, zero padding, a CPU tensor, gradients on and
no autocast, its forward is the usual ``F.conv2d`` and its backward computes

- the input gradient with the default convolution backward (fast for these shapes),
- the weight gradient as ``sum_b dY_b (O x L) @ unfold(X_b)^T (L x C k k)``,
- the bias gradient as the sum of ``dY`` over batch and positions;

the same quantities as the default backward up to float32 round-off (tests/networks). Any
other call (a large output, CUDA, bf16 autocast, ``torch.no_grad`` as in inference and the
ONNX export) is the plain ``nn.Conv2d``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import once_differentiable

__all__ = ["GemmGradConv2d", "use_gemm_weight_grad", "DEFAULT_MAX_AREA"]

# the output positions up to which the GEMM weight gradient is used: measured faster at 12
# (the 2x6 maps) and slower at 48 (4x12) for 256 channels (docs/experiments.md)
DEFAULT_MAX_AREA = 16


def _pair(v) -> tuple[int, int]:
    return (v, v) if isinstance(v, int) else (int(v[0]), int(v[1]))


class _GemmGradConv2dFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias, stride, padding, dilation):
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None
        ctx.conv = (stride, padding, dilation)
        return F.conv2d(x, weight, bias, stride, padding, dilation, 1)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        x, weight = ctx.saved_tensors
        stride, padding, dilation = ctx.conv
        need_x, need_w, need_b = ctx.needs_input_grad[:3]
        grad_x = grad_w = grad_b = None
        if need_x:
            grad_x = torch.ops.aten.convolution_backward(
                grad_out,
                x,
                weight,
                None,
                list(stride),
                list(padding),
                list(dilation),
                False,
                [0, 0],
                1,
                [True, False, False],
            )[0]
        if need_w:
            out_c, in_c, kh, kw = weight.shape
            cols = F.unfold(x, (kh, kw), dilation=dilation, padding=padding, stride=stride)
            # one product over batch and positions: O x (B L) @ (B L) x (C kh kw)
            dy = grad_out.reshape(grad_out.shape[0], out_c, -1).transpose(0, 1)
            dy = dy.reshape(out_c, -1)
            cols = cols.transpose(1, 2).reshape(-1, in_c * kh * kw)
            grad_w = torch.mm(dy, cols).reshape(out_c, in_c, kh, kw)
        if need_b and ctx.has_bias:
            grad_b = grad_out.sum((0, 2, 3))
        return grad_x, grad_w, grad_b, None, None, None


class GemmGradConv2d(nn.Conv2d):
    """``nn.Conv2d`` whose weight gradient is one matrix product where its output is tiny.

    ``max_area``: the largest output (height x width) the GEMM gradient is used for.
    """

    max_area: int = DEFAULT_MAX_AREA

    def _gemm_applies(self, x: torch.Tensor) -> bool:
        if not torch.is_grad_enabled() or x.device.type != "cpu" or x.dim() != 4:
            return False
        if self.groups != 1 or self.padding_mode != "zeros" or isinstance(self.padding, str):
            return False
        if x.dtype != torch.float32 or torch.is_autocast_enabled("cpu"):
            return False
        if not (self.weight.requires_grad or x.requires_grad):
            return False
        (kh, kw), (sh, sw) = self.kernel_size, self.stride
        (ph, pw), (dh, dw) = self.padding, self.dilation
        out_h = (x.shape[2] + 2 * ph - dh * (kh - 1) - 1) // sh + 1
        out_w = (x.shape[3] + 2 * pw - dw * (kw - 1) - 1) // sw + 1
        return out_h * out_w <= self.max_area

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``nn.Conv2d.forward``, with the GEMM weight gradient where it applies."""
        if self._gemm_applies(x):
            return _GemmGradConv2dFn.apply(
                x,
                self.weight,
                self.bias,
                _pair(self.stride),
                _pair(self.padding),
                _pair(self.dilation),
            )
        return super().forward(x)


def use_gemm_weight_grad(module: nn.Module, max_area: int = DEFAULT_MAX_AREA) -> int:
    """Turn every plain ``nn.Conv2d`` under ``module`` into :class:`GemmGradConv2d`.

    The modules keep their parameters (the state dict is unchanged); returns how many were
    turned. ``max_area`` must be a positive number of output positions.
    """
    if int(max_area) < 1:
        raise ValueError(f"max_area must be a positive number of output positions, got {max_area}")
    turned = 0
    for sub in module.modules():
        if type(sub) is nn.Conv2d:
            sub.__class__ = GemmGradConv2d
            turned += 1
        if isinstance(sub, GemmGradConv2d):
            sub.max_area = int(max_area)
    return turned
