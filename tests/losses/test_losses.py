import math

import pytest
import torch
from scene_utils import make_triplet

from monopp.geometry import (
    depth_to_gamma,
    flat_area_mask,
    gamma_to_depth,
    gamma_to_residual_flow,
    homography,
    residual_flow_to_signed_flow,
    sample,
    signed_flow_to_gamma,
    signed_flow_to_residual_flow,
    warp_with_depth,
    warp_with_homography,
)
from monopp.losses import (
    automask,
    certainty_mask,
    consistency_loss,
    edge_aware_smoothness,
    homography_loss,
    masked_mean,
    mono_loss,
    photometric_error,
    pp_loss,
    residual_loss,
    ssim_error,
    static_mask,
)


@pytest.fixture(scope="module")
def tri():
    return make_triplet()


def scaled_pose(T, factor):
    T = T.clone()
    T[:, :3, 3] *= factor
    return T


def test_photometric_error_closed_form():
    x = torch.rand(1, 3, 8, 8, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert photometric_error(x, x).abs().max().item() < 1e-12
    # Two constant images a, b: SSIM = (2ab + C1) / (a^2 + b^2 + C1) (no variance).
    a, b = 0.3, 0.5
    A, B = (
        torch.full((1, 1, 5, 5), a, dtype=torch.float64),
        torch.full((1, 1, 5, 5), b, dtype=torch.float64),
    )
    c1 = 0.01**2
    ssim = (2 * a * b + c1) / (a * a + b * b + c1)
    assert torch.allclose(ssim_error(A, B), torch.full_like(A, (1 - ssim) / 2), atol=1e-12)
    pe = photometric_error(A, B, alpha=0.85)
    assert torch.allclose(pe, torch.full_like(A, 0.85 * (1 - ssim) / 2 + 0.15 * 0.2), atol=1e-12)


def test_mono_loss_near_zero_with_gt_and_larger_with_wrong_pose(tri):
    def loss(scale):
        warped = [
            warp_with_depth(tri.sources[o], tri.depth, scaled_pose(tri.T[o], scale), tri.K)[0]
            for o in (-1, 1)
        ]
        static = (~tri.dynamic) & (tri.depth > 0)
        value, mask = mono_loss(tri.target, warped, list(tri.sources.values()), mask=static)
        return value.item(), mask

    exact, mask = loss(1.0)
    assert mask.float().mean() > 0.3
    assert exact < 0.03
    assert loss(1.1)[0] > 1.3 * exact and loss(0.8)[0] > 2 * exact


def test_automask_masks_standstill_and_keeps_moving_texture(tri):
    target = tri.target
    pe = photometric_error
    # Standstill: the source equals the target; warped == identity -> nothing is kept.
    m = automask([pe(target, target)], [pe(target, target)])
    assert not m.any()
    warped = warp_with_depth(tri.sources[1], tri.depth, tri.T[1], tri.K)[0]
    m = automask([pe(warped, target)], [pe(tri.sources[1], target)])
    assert m[(tri.depth > 0) & (tri.depth < 20) & ~tri.dynamic].float().mean() > 0.5


def test_homography_loss_small_with_gt_pose_and_worse_with_scaled_translation(tri):
    flat = flat_area_mask(tri.depth, tri.K, tri.normal, tri.height)
    assert flat.sum() > 500

    def loss(scale):
        warped, valid = [], []
        for o in (-1, 1):
            H = homography(tri.K, scaled_pose(tri.T[o], scale), tri.normal, tri.height)
            w, v = warp_with_homography(tri.sources[o], H)
            warped.append(w)
            valid.append(v)
        return homography_loss(tri.target, warped, valid, [flat, flat]).item()

    exact = loss(1.0)
    assert exact < 0.05
    # The signal that makes the pose metric: a 10% wrong translation is measurably worse.
    assert loss(1.1) > 1.05 * exact and loss(0.9) > 1.1 * exact and loss(0.5) > 2 * exact


def residual_terms(tri, m_factor=1.0):
    synthesized, valid, gammas = [], [], []
    for o in (-1, 1):
        H = homography(tri.K, tri.T[o], tri.normal, tri.height)
        Iw, _ = warp_with_homography(tri.sources[o], H)
        gamma = depth_to_gamma(tri.depth, tri.pixels, tri.K, tri.normal, tri.height)
        u = gamma_to_residual_flow(gamma, tri.pixels, tri.K, tri.T[o], tri.normal, tri.height)
        m = m_factor * residual_flow_to_signed_flow(u, tri.pixels, tri.K, tri.T[o])
        s, v = sample(Iw, tri.pixels + signed_flow_to_residual_flow(m, tri.pixels, tri.K, tri.T[o]))
        synthesized.append(s)
        valid.append(v & (tri.depth > 0) & ~tri.dynamic)
        gammas.append(gamma)
    return residual_loss(tri.target, synthesized, valid)


def test_residual_loss_near_zero_with_gt_flow(tri):
    exact, index, any_valid = residual_terms(tri)
    assert any_valid.float().mean() > 0.3 and index.shape == tri.depth.shape
    assert exact.item() < 0.05
    assert residual_terms(tri, 1.5)[0].item() > 2 * exact.item()
    assert residual_terms(tri, -1.0)[0].item() > 2 * exact.item()


def test_pp_loss_with_gt_depth_reprojects_every_source(tri):
    def loss(depth):
        warped, valid = [], []
        for _pair in (-1, 1):
            ws, vs = zip(
                *(warp_with_depth(tri.sources[o], depth, tri.T[o], tri.K) for o in (-1, 1)),
                strict=True,
            )
            warped.append(list(ws))
            valid.append([v & (tri.depth > 0) for v in vs])
        static = ~tri.dynamic
        return pp_loss(tri.target, warped, valid, [static, static]).item()

    exact = loss(tri.depth)
    assert exact < 0.03
    assert loss(1.15 * tri.depth) > 1.3 * exact


def planar_parallax_from_observed_motion(tri, o):
    """The D_pp a perfect teacher would give: it explains the OBSERVED motion (cars move)."""
    H = homography(tri.K, tri.T[o], tri.normal, tri.height)
    q = torch.cat([tri.observed[o], torch.ones_like(tri.observed[o][:, :1])], 1)
    back = torch.einsum("brc,bchw->brhw", torch.linalg.inv(H), q)
    u = back[:, :2] / back[:, 2:] - tri.pixels
    m = residual_flow_to_signed_flow(u, tri.pixels, tri.K, tri.T[o])
    gamma, valid = signed_flow_to_gamma(m, tri.pixels, tri.K, tri.T[o], tri.normal, tri.height)
    depth, ok = gamma_to_depth(gamma, tri.pixels, tri.K, tri.normal, tri.height, return_valid=True)
    return (
        depth * (valid & ok),
        signed_flow_to_residual_flow(m, tri.pixels, tri.K, tri.T[o]),
        H,
        valid,
    )


def test_static_mask_flags_the_moving_cars(tri):
    d_pp, _, _, _ = planar_parallax_from_observed_motion(tri, -1)
    mask = static_mask(tri.depth, d_pp, delta=0.2)
    static = (tri.depth > 0) & (tri.depth < 80) & ~tri.dynamic & (d_pp > 0)
    assert mask[static].float().mean() > 0.98
    # Cars driving with their own velocity get a planar-parallax depth that disagrees.
    moving = tri.dynamic & (tri.depth > 0)
    assert moving.sum() > 200
    assert mask[moving].float().mean() < 0.5
    assert not static_mask(tri.depth, torch.zeros_like(tri.depth)).any()


def test_certainty_mask_all_true_for_consistent_inputs(tri):
    for o in (-1, 1):
        d_pp, u, H, valid = planar_parallax_from_observed_motion(tri, o)
        cert = certainty_mask(
            u, d_pp, tri.pixels, tri.K, tri.T[o], H, eps_px=5 * 192 / 640, valid=valid
        )
        _, inside = warp_with_depth(tri.target, d_pp, tri.T[o], tri.K)  # D_pp's source pixel
        usable = (d_pp > 0) & inside & valid
        assert usable.sum() > 2000
        assert cert[usable].all()
        # A pose with the wrong translation scale breaks the agreement off the road.
        bad = certainty_mask(
            u, d_pp, tri.pixels, tri.K, scaled_pose(tri.T[o], 1.5), H, 5 * 192 / 640
        )
        assert bad[usable].float().mean() < cert[usable].float().mean()


def test_consistency_loss_is_scale_free_and_zero_when_equal(tri):
    mask = tri.depth > 0
    assert consistency_loss(tri.depth, 3.0 * tri.depth, mask).item() < 1e-12
    assert consistency_loss(tri.depth, tri.depth + 5.0, mask).item() > 0.05
    empty = torch.zeros_like(mask)
    d = tri.depth.clone().requires_grad_(True)
    value = consistency_loss(d, tri.depth, empty)
    value.backward()
    assert value.item() == 0 and torch.isfinite(d.grad).all()


def test_smoothness_zero_for_constant_and_edge_aware():
    image = torch.zeros(1, 3, 8, 8)
    assert edge_aware_smoothness(torch.full((1, 1, 8, 8), 0.3), image).item() == 0
    disp = torch.zeros(1, 1, 8, 8)
    disp[..., 4:] = 1.0
    flat = edge_aware_smoothness(disp, image, normalise=False)
    image[..., 4:] = 1.0  # an image edge at the same place permits the jump
    assert edge_aware_smoothness(disp, image, normalise=False).item() == pytest.approx(
        flat.item() * math.exp(-1)
    )


def test_all_masked_terms_are_zero_with_finite_gradients():
    value = torch.full((1, 1, 4, 4), float("nan"))
    assert masked_mean(value, torch.zeros(1, 1, 4, 4, dtype=torch.bool)).item() == 0
    x = torch.rand(1, 3, 8, 8, requires_grad=True)
    none = torch.zeros(1, 1, 8, 8, dtype=torch.bool)
    total = (
        homography_loss(x, [x * 0.5], [none], [none])
        + residual_loss(x, [x * 0.5], [none])[0]
        + pp_loss(x, [[x * 0.5]], [[none]], [none])
        + mono_loss(x, [x * 0.5], [x], mask=none)[0]
    )
    total.backward()
    assert total.item() == 0 and torch.isfinite(x.grad).all()
