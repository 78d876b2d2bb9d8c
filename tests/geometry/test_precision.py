"""Geometry stays float32 under fp16/bf16 autocast; the exact helpers match the torch ops.

The functions run in float32 with autocast off whatever the caller's context, half-precision
arguments are cast up, small matrix products are explicit sums (no TF32), the closed-form
3x3 inverse and the batched masked median match torch.linalg.inv and torch.median.
"""

from __future__ import annotations

import math

import pytest
import torch

from monopp.geometry import (
    Intrinsics,
    axis_angle_to_matrix,
    backproject,
    camera_rays,
    epipole,
    flat_area_mask,
    gamma_to_depth,
    homography,
    inverse_3x3,
    make_pose,
    pixel_grid,
    project,
    road_normal,
    sample,
    signed_flow_to_gamma,
    signed_flow_to_residual_flow,
    surface_normals,
    transform_points,
    warp_with_depth,
    warp_with_homography,
)
from monopp.geometry.normals import _masked_median
from monopp.geometry.precision import apply_matrix, matmul
from monopp.losses import edge_aware_smoothness, mono_loss, photometric_error
from monopp.networks import PoseNet

HALF = [torch.bfloat16, torch.float16]
H_, W_ = 48, 640  # wide: u reaches 639, where bf16 rounds to multiples of 4


def _scene():
    g = torch.Generator().manual_seed(0)
    B = 2
    K = Intrinsics.from_normalized(0.58, 1.92, 0.5, 0.5, H_, W_, batch_size=B).K
    aa = torch.tensor([[0.01, -0.02, 0.005], [-0.003, 0.01, 0.0]])
    T = make_pose(axis_angle_to_matrix(aa), torch.tensor([[0.05, -0.02, -1.1], [0.0, 0.01, 0.9]]))
    normal = road_normal(torch.tensor([0.02, -0.01]))
    height = torch.tensor([1.65, 1.5])
    depth = 2 + 60 * torch.rand(B, 1, H_, W_, generator=g)
    source = torch.rand(B, 3, H_, W_, generator=g)
    target = torch.rand(B, 3, H_, W_, generator=g)
    m = 20 * (torch.rand(B, 1, H_, W_, generator=g) - 0.5)
    pixels = pixel_grid(H_, W_).expand(B, -1, -1, -1)
    shifted = pixels + 3 * (torch.rand(B, 2, H_, W_, generator=g) - 0.5)
    return dict(K=K, K_inv=Intrinsics(K, H_, W_).inverse, T=T, normal=normal, height=height,
                depth=depth, source=source, target=target, m=m, pixels=pixels,
                shifted=shifted)  # fmt: skip


def _calls(s):
    """Every geometry entry point of a training step, as (name, thunk) pairs."""
    K, K_inv, T, n, h = s["K"], s["K_inv"], s["T"], s["normal"], s["height"]
    H = homography(K, T, n, h)
    gamma, _ = signed_flow_to_gamma(s["m"], s["pixels"], K, T, n, h)
    return [
        ("homography", lambda: homography(K, T, n, h)),
        ("warp_with_homography", lambda: warp_with_homography(s["source"], H)),
        ("warp_with_depth", lambda: warp_with_depth(s["source"], s["depth"], T, K)),
        ("sample", lambda: sample(s["source"], s["shifted"])),
        ("project", lambda: project(transform_points(T, backproject(s["depth"], K_inv)), K)),
        ("camera_rays", lambda: camera_rays(K_inv, H_, W_)),
        ("epipole", lambda: epipole(K, T)),
        ("u_res", lambda: signed_flow_to_residual_flow(s["m"], s["pixels"], K, T)),
        ("gamma", lambda: signed_flow_to_gamma(s["m"], s["pixels"], K, T, n, h)),
        ("depth_pp", lambda: gamma_to_depth(gamma, s["pixels"], K, n, h, return_valid=True)),
        ("normals", lambda: surface_normals(s["depth"], K)),
        ("flat", lambda: flat_area_mask(s["depth"], K, n, h, prior_fallback=0.1)),
        ("pe", lambda: photometric_error(s["source"], s["target"])),
        ("mono", lambda: mono_loss(s["target"], [s["source"]], [s["target"].flip(-1)])),
        ("smooth", lambda: edge_aware_smoothness(s["depth"], s["target"])),
    ]


def _flat(out):
    return list(out) if isinstance(out, (tuple, list)) else [out]


@pytest.mark.parametrize("dtype", HALF)
def test_geometry_under_autocast_equals_float32(dtype):
    s = _scene()
    for name, call in _calls(s):
        ref = _flat(call())
        with torch.autocast("cpu", dtype=dtype):
            got = _flat(call())
        for a, b in zip(got, ref, strict=True):
            assert a.dtype == b.dtype, (name, a.dtype)
            assert torch.equal(a, b), (name, float((a.float() - b.float()).abs().max()))


def test_the_scene_is_one_half_precision_would_break():
    """The check above is not vacuous: bf16 matmuls would move these pixels by pixels."""
    s = _scene()
    X = transform_points(s["T"], backproject(s["depth"], s["K_inv"]))
    exact, _ = project(X, s["K"])
    rounded = torch.einsum("brc,bchw->brhw", s["K"].bfloat16(), X.bfloat16()).float()
    rounded = rounded[:, :2] / rounded[:, 2:3]
    assert float((rounded - exact).abs().max()) > 1.0


@pytest.mark.parametrize("dtype", HALF)
def test_half_inputs_are_computed_in_float32(dtype):
    s = _scene()
    half = {k: v.to(dtype) for k, v in s.items()}
    cast = {k: v.float() for k, v in half.items()}
    for (name, call_h), (_, call_f) in zip(_calls(half), _calls(cast), strict=True):
        for a, b in zip(_flat(call_h()), _flat(call_f()), strict=True):
            assert a.dtype == b.dtype, (name, a.dtype)
            assert torch.equal(a, b), name


def test_pixel_grid_in_half_precision_is_float32_and_exact():
    grid = pixel_grid(4, 640, dtype=torch.bfloat16)
    assert grid.dtype == torch.float32
    assert torch.equal(grid[0, 0, 0], torch.arange(640, dtype=torch.float32))


@pytest.mark.parametrize("dtype", HALF)
def test_pose_net_pose_is_float32_under_autocast(dtype):
    torch.manual_seed(0)
    net = PoseNet(18).eval()
    a, b = torch.rand(2, 3, 64, 128), torch.rand(2, 3, 64, 128)
    with torch.no_grad(), torch.autocast("cpu", dtype=dtype):
        T = net(a, b, -1)
        axis_angle, translation = net.motion(b, a)
    assert axis_angle.dtype == dtype  # the network itself did run in half precision
    assert T.dtype == torch.float32
    from monopp.geometry import invert_pose

    expected = invert_pose(make_pose(axis_angle_to_matrix(axis_angle.float()), translation.float()))
    assert torch.equal(T, expected)


def test_matmul_and_apply_matrix_equal_the_torch_products():
    g = torch.Generator().manual_seed(1)
    A = torch.randn(5, 3, 4, dtype=torch.float64, generator=g)
    B = torch.randn(5, 4, 2, dtype=torch.float64, generator=g)
    torch.testing.assert_close(matmul(A, B), A @ B, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(matmul(A[:1], B), A[:1] @ B, rtol=1e-12, atol=1e-12)
    x = torch.randn(5, 4, 6, 7, dtype=torch.float64, generator=g)
    ref = torch.einsum("brc,bchw->brhw", A, x)
    torch.testing.assert_close(apply_matrix(A, x), ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(apply_matrix(A[:1], x), ref[:1] * 0 + torch.einsum(
        "rc,bchw->brhw", A[0], x), rtol=1e-12, atol=1e-12)  # fmt: skip
    with pytest.raises(ValueError, match="matmul needs"):
        matmul(A, A)
    with pytest.raises(ValueError, match="apply_matrix needs"):
        apply_matrix(A, x[:, :3])


def test_inverse_3x3_matches_linalg_inv():
    g = torch.Generator().manual_seed(2)
    # well-conditioned: identity plus a perturbation of spectral norm < 0.5
    M = torch.eye(3) + 0.5 * torch.nn.functional.normalize(
        torch.randn(4096, 3, 3, generator=g).flatten(1), dim=1
    ).reshape(-1, 3, 3)
    M = M * (10 ** (4 * torch.rand(4096, 1, 1, generator=g) - 2))  # overall scale 1e-2..1e2
    ref = torch.linalg.inv(M)
    got = inverse_3x3(M)
    assert got.dtype == torch.float32
    rel = (got - ref).abs().amax(dim=(1, 2)) / ref.abs().amax(dim=(1, 2))
    assert float(rel.max()) <= 1e-6, float(rel.max())
    exact = torch.linalg.inv(M.double())
    assert torch.allclose(inverse_3x3(M.double()), exact, rtol=1e-12, atol=0)


def test_inverse_3x3_of_road_homographies_maps_pixels_back():
    s = _scene()
    H = homography(s["K"], s["T"], s["normal"], s["height"])
    p = torch.cat([s["pixels"], torch.ones_like(s["pixels"][:, :1])], dim=1)
    q = apply_matrix(H.double(), p.double())
    exact = apply_matrix(torch.linalg.inv(H.double()), q)
    for inv in (inverse_3x3(H), torch.linalg.inv(H)):
        back = apply_matrix(inv.double(), q)
        back = back[:, :2] / back[:, 2:3]
        err = float((back - exact[:, :2] / exact[:, 2:3]).abs().max())
        assert err < 2e-3, err  # pixels at 640 px width
    # singular: the adjugate comes back, flagged invalid, nothing non-finite
    S = torch.tensor([[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]]])
    inv, valid = inverse_3x3(torch.cat([S, H[:1]]), return_valid=True)
    assert valid.tolist() == [False, True] and torch.isfinite(inv).all()
    with pytest.raises(ValueError, match="3, 3"):
        inverse_3x3(torch.eye(4))


def _per_image_median(values, mask):
    """The former implementation: boolean indexing and torch.median per image."""
    out = []
    for v, m in zip(values.flatten(1), mask.flatten(1), strict=True):
        sel = v[m]
        out.append(sel.median() if sel.numel() else torch.tensor(math.nan, dtype=v.dtype))
    return torch.stack(out)


@pytest.mark.parametrize("density", [0.0, 0.001, 0.3, 1.0])
def test_batched_masked_median_equals_per_image_median(density):
    g = torch.Generator().manual_seed(3)
    values = torch.randn(16, 1, 9, 11, generator=g)
    values[3, 0, 0, :4] = values[3, 0, 1, :4]  # ties
    mask = torch.rand(16, 1, 9, 11, generator=g) < density
    mask[0] = False  # an empty image
    mask[1] = False
    mask[1, 0, 0, :4] = True  # an even count: the lower middle value
    mask[2] = False
    mask[2, 0, 0, 0] = True  # a single value
    got, ref = _masked_median(values, mask), _per_image_median(values, mask)
    assert torch.equal(torch.isnan(got), torch.isnan(ref))
    assert torch.equal(got.nan_to_num(7.0), ref.nan_to_num(7.0))
    assert float(got[1]) == float(values[1, 0, 0, :4].sort().values[1])


def test_batched_masked_median_keeps_nan_and_inf_like_torch_median():
    values = torch.tensor([[1.0, math.nan, 3.0, 4.0], [1.0, math.inf, 2.0, 5.0]])
    mask = torch.tensor([[True, True, True, False], [True, True, True, True]])
    got, ref = _masked_median(values, mask), _per_image_median(values, mask)
    assert math.isnan(float(got[0])) and math.isnan(float(ref[0]))
    assert float(got[1]) == float(ref[1]) == 2.0
    masked_out_nan = torch.tensor([[math.nan, 1.0, 2.0]])
    keep = torch.tensor([[False, True, True]])
    assert float(_masked_median(masked_out_nan, keep)[0]) == 1.0
    # the gradient reaches the median element, as torch.median's does
    v = torch.tensor([[3.0, 1.0, 2.0, 9.0]], requires_grad=True)
    _masked_median(v, torch.tensor([[True, True, True, False]])).sum().backward()
    assert v.grad.tolist() == [[0.0, 0.0, 1.0, 0.0]]
