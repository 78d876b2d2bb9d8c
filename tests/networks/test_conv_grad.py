"""GemmGradConv2d: the same gradients as nn.Conv2d, only computed as one matrix product."""

import copy

import pytest
import torch
import torchvision
from torch import nn

from monopp.networks.conv_grad import GemmGradConv2d, _GemmGradConv2dFn, use_gemm_weight_grad


def _grads(conv: nn.Module, x: torch.Tensor, seed: int = 0):
    x = x.clone().requires_grad_(True)
    y = conv(x)
    g = torch.Generator().manual_seed(seed)
    y.backward(torch.randn(y.shape, generator=g, dtype=y.dtype))
    bias = None if conv.bias is None else conv.bias.grad.clone()
    return y.detach(), x.grad.clone(), conv.weight.grad.clone(), bias


# (in, out, kernel, stride, padding, dilation, bias, input H x W): every output <= 16 positions
CASES = [
    (16, 8, 3, 1, 1, 1, False, (2, 6)),  # a ResNet's last stage at 192x64
    (8, 12, 3, 2, 1, 1, True, (4, 12)),  # the stride-2 entry of that stage
    (6, 5, 1, 1, 0, 1, True, (3, 4)),  # a 1x1 projection
    (4, 7, 3, 1, 2, 2, False, (4, 4)),  # dilation
    (5, 3, (3, 1), (1, 2), (1, 0), 1, True, (3, 8)),  # non-square kernel, stride, padding
]


@pytest.mark.parametrize("case", CASES)
def test_gradients_equal_the_default_backward(case):
    c_in, c_out, k, s, p, d, bias, (h, w) = case
    torch.manual_seed(0)
    ref = nn.Conv2d(c_in, c_out, k, stride=s, padding=p, dilation=d, bias=bias).double()
    gemm = copy.deepcopy(ref)
    assert use_gemm_weight_grad(gemm) == 1 and type(gemm) is GemmGradConv2d
    x = torch.randn(3, c_in, h, w, dtype=torch.float64)
    y_ref, gx_ref, gw_ref, gb_ref = _grads(ref, x)
    # float64 here, so the path must be forced (it engages on float32 only): call the function
    x2 = x.clone().requires_grad_(True)
    y = _GemmGradConv2dFn.apply(
        x2, gemm.weight, gemm.bias, gemm.stride, gemm.padding, gemm.dilation
    )
    y.backward(torch.randn(y.shape, generator=torch.Generator().manual_seed(0), dtype=y.dtype))
    assert torch.allclose(y, y_ref, atol=1e-12)
    assert torch.allclose(x2.grad, gx_ref, atol=1e-12)
    assert torch.allclose(gemm.weight.grad, gw_ref, atol=1e-12)
    if bias:
        assert torch.allclose(gemm.bias.grad, gb_ref, atol=1e-12)


@pytest.mark.parametrize("channels_last", [False, True])
def test_float32_module_takes_the_gemm_path_and_matches(channels_last):
    torch.manual_seed(1)
    ref = nn.Conv2d(64, 64, 3, padding=1)
    gemm = copy.deepcopy(ref)
    use_gemm_weight_grad(gemm)
    x = torch.randn(4, 64, 2, 6)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
        ref, gemm = (m.to(memory_format=torch.channels_last) for m in (ref, gemm))
    assert gemm._gemm_applies(x)
    out_ref, out = _grads(ref, x), _grads(gemm, x)
    for a, b in zip(out_ref, out, strict=True):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-5)
    assert out[2].abs().max() > 1  # a gradient with something in it


def test_plain_path_where_the_gemm_gradient_does_not_apply():
    conv = nn.Conv2d(4, 4, 3, padding=1)
    use_gemm_weight_grad(conv, max_area=16)
    small, large = torch.randn(1, 4, 4, 4), torch.randn(1, 4, 4, 5)  # 16 / 20 positions
    assert conv._gemm_applies(small) and not conv._gemm_applies(large)
    with torch.no_grad():  # inference and the ONNX export: the plain convolution
        assert not conv._gemm_applies(small)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert not conv._gemm_applies(small)
    assert not conv._gemm_applies(small.double())
    grouped = nn.Conv2d(4, 4, 3, padding=1, groups=2)
    use_gemm_weight_grad(grouped)
    assert not grouped._gemm_applies(small)
    reflect = nn.Conv2d(4, 4, 3, padding=1, padding_mode="reflect")
    use_gemm_weight_grad(reflect)
    assert not reflect._gemm_applies(small)


def test_a_resnet_keeps_its_state_dict_and_its_gradients():
    torch.manual_seed(2)
    ref = torchvision.models.resnet18(weights=None)
    gemm = copy.deepcopy(ref)
    n = use_gemm_weight_grad(gemm)
    assert n == sum(isinstance(m, nn.Conv2d) for m in ref.modules()) == 20
    assert ref.state_dict().keys() == gemm.state_dict().keys()
    x = torch.rand(2, 3, 64, 192)  # the last stage runs on 2x6: the gemm path engages there
    assert any(
        m._gemm_applies(torch.zeros(2, 512, 2, 6))
        for m in gemm.layer4.modules()
        if isinstance(m, GemmGradConv2d)
    )
    ref(x).square().mean().backward()
    gemm(x).square().mean().backward()
    for (name, a), b in zip(ref.named_parameters(), gemm.parameters(), strict=True):
        scale = a.grad.abs().max().clamp_min(1e-12)
        assert ((a.grad - b.grad).abs().max() / scale) < 1e-4, name


def test_bad_max_area_is_named():
    with pytest.raises(ValueError, match="max_area"):
        use_gemm_weight_grad(nn.Conv2d(1, 1, 1), max_area=0)
