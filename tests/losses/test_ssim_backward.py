"""ssim_error's closed-form backward and the shared target statistics against plain autograd."""

import torch
import torch.nn.functional as F

from monopp.losses import photometric
from monopp.losses.photometric import photometric_error, shared_target_statistics, ssim_error


def reference_ssim(x, y):
    """(1 - SSIM) / 2 written out op by op, differentiated by autograd."""
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    var_x = F.avg_pool2d(x * x, 3, 1) - mu_x**2
    var_y = F.avg_pool2d(y * y, 3, 1) - mu_y**2
    cov = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + 0.01**2) * (2 * cov + 0.03**2)
    den = (mu_x**2 + mu_y**2 + 0.01**2) * (var_x + var_y + 0.03**2)
    return ((1 - num / den) / 2).clamp(0, 1)


def images(dtype=torch.float32, shape=(2, 3, 9, 13), seed=0):
    g = torch.Generator().manual_seed(seed)
    y = torch.rand(shape, generator=g, dtype=dtype)
    x = (y + 0.2 * torch.randn(shape, generator=g, dtype=dtype)).clamp(0, 1)
    return x, y


def test_values_are_those_of_the_op_by_op_formula():
    x, y = images()
    expected = reference_ssim(x, y)
    # outside the context: plain autograd, bitwise the formula
    assert torch.equal(ssim_error(x, y), expected)
    assert torch.equal(ssim_error(x.requires_grad_(True), y).detach(), expected)
    with shared_target_statistics():  # the closed-form backward: the same forward values
        assert torch.equal(ssim_error(x, y).detach(), expected)
        assert torch.equal(ssim_error(x, y).detach(), expected)  # the cached statistics
        assert torch.equal(ssim_error(x.detach(), y), expected)


def test_box_sums_are_avg_pool():
    x = torch.rand(2, 3, 11, 17)
    assert torch.allclose(photometric._box(x), F.avg_pool2d(x, 3, 1), rtol=0, atol=1e-6)


def test_closed_form_gradient_matches_autograd_and_passes_gradcheck():
    x, y = images(torch.float64)
    x.requires_grad_(True)
    with shared_target_statistics():
        assert torch.autograd.gradcheck(lambda t: ssim_error(t, y), (x,))
        assert ssim_error(x, y).grad_fn.name().endswith("_SSIMErrorBackward")
    assert ssim_error(x, y).grad_fn.name() == "ClampBackward1"  # plain autograd outside
    w = torch.rand_like(y)
    with shared_target_statistics():
        (grad,) = torch.autograd.grad((ssim_error(x, y) * w).sum(), x)
    (expected,) = torch.autograd.grad((reference_ssim(x, y) * w).sum(), x)
    assert torch.allclose(grad, expected, rtol=1e-10, atol=1e-12)
    # float32, through the photometric error: float32 round-off only
    x32, y32 = images(torch.float32, (1, 3, 24, 40), seed=1)
    x32.requires_grad_(True)
    with shared_target_statistics():
        (g32,) = torch.autograd.grad(photometric_error(x32, y32).sum(), x32)
    ref = 0.85 * reference_ssim(x32, y32).mean(1, keepdim=True)
    ref = ref + 0.15 * (x32 - y32).abs().mean(1, keepdim=True)
    (r32,) = torch.autograd.grad(ref.sum(), x32)
    assert torch.allclose(g32, r32, rtol=1e-4, atol=1e-6)


def test_clamped_pixels_get_no_gradient():
    y = torch.zeros(1, 1, 5, 5)
    y[..., 2, 2] = 1.0
    x = (1 - y).requires_grad_(True)  # anti-correlated: (1 - SSIM) / 2 > 1 before the clamp
    with shared_target_statistics():
        out = ssim_error(x, y)
    ref = reference_ssim(x, y)
    assert torch.equal(out.detach(), ref.detach())
    (g,) = torch.autograd.grad(out.sum(), x)
    (r,) = torch.autograd.grad(ref.sum(), x)
    assert torch.allclose(g, r, atol=1e-6)


def test_a_target_that_needs_gradient_goes_through_autograd():
    x, y = images(torch.float64)
    x.requires_grad_(True)
    y.requires_grad_(True)
    with shared_target_statistics():
        gx, gy = torch.autograd.grad(ssim_error(x, y).sum(), (x, y))
    rx, ry = torch.autograd.grad(reference_ssim(x, y).sum(), (x, y))
    assert torch.allclose(gx, rx) and torch.allclose(gy, ry)


def test_shared_statistics_follow_in_place_changes_and_end_with_the_context():
    x, y = images()
    with shared_target_statistics():
        first = ssim_error(x, y)
        y.mul_(0.5)  # bumps the version counter: the cached statistics are stale
        assert torch.equal(ssim_error(x, y), reference_ssim(x, y))
        assert not torch.equal(first, ssim_error(x, y))
        assert len(photometric._SHARED) == 2
    assert photometric._SHARED is None
