"""M_cert: the agreement test and the parallax test (docs/masks.md)."""

from __future__ import annotations

import pytest
import torch
from scene_utils import make_triplet

from monopp.geometry import (
    depth_to_gamma,
    epipole,
    gamma_to_residual_flow,
    homography,
    make_pose,
    pixel_grid,
    residual_flow_to_signed_flow,
)
from monopp.losses import certainty_mask, parallax_certainty

F64 = torch.float64


def _exact_teacher(depth, pixels, K, T, normal, height):
    """u_res and the signed flow m that a perfect teacher outputs for a rigid scene."""
    gamma = depth_to_gamma(depth, pixels, K, normal, height)
    u_res = gamma_to_residual_flow(gamma, pixels, K, T, normal, height)
    return u_res, residual_flow_to_signed_flow(u_res, pixels, K, T)


def test_parallax_test_matches_the_closed_form_on_a_wall():
    """A wall 10 m ahead, the source 1 m behind: on the epipole's row, D(m) = b r / m - b.

    With zero pitch the row v = c_y has N . K^-1 p = 0, gamma = h / D, |v| = b r and
    m = b r / (D + b), so m +- sigma gives D' = b r / (m +- sigma) - b in closed form: the
    mask must be exactly "both relative changes below delta", which fails near the epipole
    (r small) and holds far from it.
    """
    H, W, fx, fy, cx, cy = 96, 320, 185.6, 184.3, 160.0, 48.0
    K = torch.tensor([[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]], dtype=F64)
    b, D, h, sigma, delta = 1.0, 10.0, 1.65, 0.25, 0.2
    T = make_pose(torch.eye(3, dtype=F64)[None], torch.tensor([[0.0, 0.0, b]], dtype=F64))
    normal = torch.tensor([[0.0, 1.0, 0.0]], dtype=F64)
    pixels = pixel_grid(H, W, dtype=F64)
    depth = torch.full((1, 1, H, W), D, dtype=F64)
    u_res, m = _exact_teacher(depth, pixels, K, T, normal, h)

    row = int(cy)
    r = (torch.arange(W, dtype=F64) - cx).abs()
    assert torch.allclose(m[0, 0, row], b * r / (D + b), atol=1e-9)

    mask = parallax_certainty(m, pixels, K, T, normal, h, sigma, delta)[0, 0, row]
    m_row = b * r / (D + b)
    expected = torch.ones(W, dtype=torch.bool)
    closeness = torch.full((W,), float("inf"), dtype=F64)
    for s in (sigma, -sigma):
        d = b * r / (m_row + s) - b
        ok = (m_row + s > 0) & (d > 0)
        rel = torch.maximum((d - D) / D, (D - d) / d.clamp(min=1e-12))
        expected &= ok & (rel < delta)
        closeness = torch.minimum(closeness, torch.where(ok, (rel - delta).abs(), closeness))
    decided = closeness > 1e-6  # not on the threshold itself
    assert torch.equal(mask[decided], expected[decided])
    # First order, dD/D = sigma (D + b)^2 / (b r D): uncertain out to r = 15.1 px.
    assert not mask[r < 14].any() and mask[(r > 20) & (r < 150)].all()

    # The agreement test alone keeps the whole row (every depth lands where u_res says);
    # M_cert with the parallax test drops the same pixels as parallax_certainty.
    Hm = homography(K, T, normal, h)
    agree = certainty_mask(u_res, depth, pixels, K, T, Hm, 5 * W / 640)[0, 0, row]
    assert agree[(r > 0.5) & (r < 150)].all()
    cert = certainty_mask(u_res, depth, pixels, K, T, Hm, 5 * W / 640, normal=normal,
                          height=h, flow_px=sigma, delta=delta)[0, 0, row]  # fmt: skip
    assert torch.equal(cert[(r < 150)], (agree & mask)[(r < 150)])


def test_parallax_test_removes_the_epipole_of_a_rendered_lead_car_scene():
    tri = make_triplet()  # 192x64, a lead car in the ego lane and three other moving cars
    W = tri.pixels.shape[-1]
    near_lead_seen = 0
    for o in (-1, 1):
        u_res, m = _exact_teacher(tri.depth, tri.pixels, tri.K, tri.T[o], tri.normal, tri.height)
        cert = parallax_certainty(
            m, tri.pixels, tri.K, tri.T[o], tri.normal, tri.height, 0.5 * W / 640, 0.2
        )
        e, _ = epipole(tri.K, tri.T[o])
        dist = (tri.pixels - e[:, :, None, None]).norm(dim=1, keepdim=True)
        seen = (tri.depth > 0) & (tri.depth <= 80)
        near = seen & (dist < 20 * W / 640)
        lead_near = near & tri.dynamic
        near_lead_seen += int(lead_near.sum())
        # Within 20 px (at 640 width) of the epipole nothing is certain, the lead car included.
        assert near.sum() > 10 and not cert[near].any()
        # Near objects away from it are: the road and the walls within 15 m, 60+ px out.
        far = seen & (dist > 60 * W / 640) & (tri.depth < 15)
        assert far.sum() > 3000 and cert[far].float().mean() > 0.97
        # The agreement test keeps the epipole's pixels: it cannot see the ill-conditioning.
        Hm = homography(tri.K, tri.T[o], tri.normal, tri.height)
        agree = certainty_mask(u_res, tri.depth, tri.pixels, tri.K, tri.T[o], Hm, 5 * W / 640)
        assert agree[near].float().mean() > 0.9
    assert near_lead_seen > 0, "the lead car sits within 20 px of the epipole"


def test_certainty_mask_needs_the_plane_for_the_parallax_test():
    tri = make_triplet(width=64, height=32, moving_objects=0, lead_car=False)
    u_res, _ = _exact_teacher(tri.depth, tri.pixels, tri.K, tri.T[-1], tri.normal, tri.height)
    Hm = homography(tri.K, tri.T[-1], tri.normal, tri.height)
    with pytest.raises(ValueError, match="normal and height"):
        certainty_mask(u_res, tri.depth, tri.pixels, tri.K, tri.T[-1], Hm, 1.0, flow_px=0.5)
    with pytest.raises(ValueError, match="delta"):
        parallax_certainty(u_res[:, :1], tri.pixels, tri.K, tri.T[-1], tri.normal, 1.65, 0.5, 0)
