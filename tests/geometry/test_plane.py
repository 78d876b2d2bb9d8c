import math

import pytest
import torch
from closed_form import BOX_SIDE, BOX_TOP, CITYSCAPES, KITTI, ROAD, ROLLED, TOL, kitti_K, make_scene

from monopp.geometry import (
    Intrinsics,
    backproject,
    depth_to_gamma,
    epipolar_vector,
    epipole,
    gamma_to_depth,
    gamma_to_residual_flow,
    homography,
    make_pose,
    match_to_residual_flow,
    pixel_grid,
    project,
    residual_flow_to_scale,
    residual_flow_to_signed_flow,
    road_normal,
    sample,
    scale_to_gamma,
    signed_flow_to_gamma,
    signed_flow_to_residual_flow,
    source_camera_centre,
    source_height,
    transform_points,
    warp_with_homography,
)

CAMERAS = {"kitti": KITTI, "cityscapes": CITYSCAPES, "rolled": ROLLED}
PREV = dict(source_centre=(0.03, 0.0, -1.0), yaw_deg=1.0)
NEXT = dict(source_centre=(-0.02, 0.0, 1.0), yaw_deg=-0.8)
# The car pitches on its suspension: the source camera sits 4 cm higher (h_s != h_t).
BUMP = dict(source_centre=(0.05, -0.04, -0.9), yaw_deg=0.5)
MOTIONS = {"prev": PREV, "next": NEXT, "bump": BUMP}


def scene(camera="kitti", motion="prev", **kw):
    return make_scene(**CAMERAS[camera], **MOTIONS[motion], **kw)


def grid_like(s):
    return pixel_grid(*s.depth.shape[-2:], dtype=s.depth.dtype)


def apply_h(H, pixels):
    q = torch.einsum("brc,bchw->brhw", H, torch.cat([pixels, torch.ones_like(pixels[:, :1])], 1))
    return q[:, :2] / q[:, 2:]


def test_road_normal_values():
    assert torch.equal(
        road_normal(0.0, dtype=torch.float64), torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64)
    )
    t, r = math.radians(2.18), math.radians(1.0)
    n = road_normal(torch.tensor([t, 0.0]), torch.tensor([r, 0.0]))
    assert n.shape == (2, 3)
    expected = torch.tensor([math.cos(t) * math.sin(r), math.cos(t) * math.cos(r), math.sin(t)])
    assert torch.allclose(n[0], expected, atol=1e-7)
    assert torch.allclose(n.norm(dim=-1), torch.ones(2), atol=1e-7)


@pytest.mark.parametrize("camera", list(CAMERAS))
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gamma_is_height_over_depth(camera, dtype):
    s = scene(camera)
    pix = grid_like(s).to(dtype)
    gamma = depth_to_gamma(s.depth.to(dtype), pix, s.K.to(dtype), s.normal.to(dtype), s.height)
    known = s.label > 0
    truth = torch.where(
        known, s.height_above_road / s.depth.clamp(min=1e-12), torch.zeros_like(s.depth)
    )
    assert (gamma.double() - truth)[known].abs().max().item() < 100 * TOL[dtype]
    assert gamma[s.label == ROAD].abs().max().item() < 100 * TOL[dtype]
    box = ((s.label == BOX_SIDE) | (s.label == BOX_TOP)) & (s.height_above_road > 0.05)
    assert box.sum() > 100 and (gamma[box] > 0).all()
    assert (gamma[~known] == 0).all()  # sky (depth 0) is invalid, not inf
    back = gamma_to_depth(gamma, pix, s.K.to(dtype), s.normal.to(dtype), s.height)
    assert torch.allclose(back.double()[known], s.depth[known], rtol=1e3 * TOL[dtype])


def exact_parallax(camera, motion):
    """A rendered scene, its pixel grid, road homography, exact gamma and residual flow."""
    s = scene(camera, motion)
    pix = grid_like(s)
    H = homography(s.K, s.T_src_tgt, s.normal, s.height)
    gamma = s.height_above_road / s.depth.clamp(min=1e-12)
    u_res, ok = gamma_to_residual_flow(
        gamma, pix, s.K, s.T_src_tgt, s.normal, s.height, return_valid=True
    )
    return s, pix, H, gamma, u_res, ok


@pytest.mark.parametrize("camera", list(CAMERAS))
@pytest.mark.parametrize("motion", list(MOTIONS))
def test_residual_flow_lands_where_the_source_sees_the_point(camera, motion):
    s, pix, H, gamma, u_res, ok = exact_parallax(camera, motion)
    static = s.covisible & ok & (s.depth < 80)
    assert static.sum() > 1000
    # I_w(q) = I_s(H q): the point reached by p + u_res in I_w sits at H (p + u_res) in I_s.
    hit = apply_h(H, pix + u_res)
    err = (hit - s.source_pixels).abs().amax(dim=1, keepdim=True)[static]
    assert err.max().item() < 1e-8
    wrong = apply_h(H, pix - u_res)
    moving = static & (u_res.norm(dim=1, keepdim=True) > 0.1)
    assert moving.sum() > 100
    assert (wrong - s.source_pixels).abs().amax(dim=1, keepdim=True)[moving].min().item() > 0.05
    above = static & (gamma > 0.02)
    # Formula 2 (the k/(1-k) form) agrees with the T_z-free form 6.
    e, _ = epipole(s.K, s.T_src_tgt)
    tz = source_camera_centre(s.T_src_tgt)[:, 2]
    h_s = source_height(s.normal, s.height, s.T_src_tgt)
    k = gamma * tz[:, None, None, None] / h_s[:, None, None, None]
    form2 = k / (1 - k) * (pix - e[:, :, None, None])
    assert (form2 - u_res)[static.expand_as(u_res)].abs().max().item() < 1e-9
    # Positive signed flow above the road for the previous and the next frame alike.
    m = residual_flow_to_signed_flow(u_res, pix, s.K, s.T_src_tgt)
    assert (m[above] > 0).all()
    assert m[static & (s.label == ROAD)].abs().max().item() < 1e-9


@pytest.mark.parametrize("camera", list(CAMERAS))
@pytest.mark.parametrize("motion", list(MOTIONS))
def test_match_to_residual_flow_inverts_the_parallax(camera, motion):
    # The rendered source pixel of every covisible point, brought back through H^-1, is the
    # residual flow that formula 2 gives from the point's gamma; along v it is the signed
    # flow, and nothing is left across v (the pose is the true one).
    s, pix, H, gamma, u_res, ok = exact_parallax(camera, motion)
    u_match, valid = match_to_residual_flow(s.source_pixels, pix, H)
    static = s.covisible & ok & valid & (s.depth < 80)
    assert static.sum() > 1000
    assert (u_match - u_res).abs().amax(dim=1, keepdim=True)[static].max().item() < 1e-7
    m = residual_flow_to_signed_flow(u_match, pix, s.K, s.T_src_tgt)
    across = u_match - signed_flow_to_residual_flow(m, pix, s.K, s.T_src_tgt)
    assert across.abs().amax(dim=1, keepdim=True)[static].max().item() < 1e-7
    depth, good = gamma_to_depth(
        signed_flow_to_gamma(m, pix, s.K, s.T_src_tgt, s.normal, s.height)[0],
        pix, s.K, s.normal, s.height, return_valid=True,
    )  # fmt: skip
    far_from_epipole = static & good & (u_res.norm(dim=1, keepdim=True) > 0.05)
    assert far_from_epipole.sum() > 500
    rel = ((depth - s.depth).abs() / s.depth)[far_from_epipole]
    assert rel.max().item() < 1e-5


def test_match_to_residual_flow_marks_points_at_infinity():
    # H = diag(1, 1, 0) sends every match to w = 0: invalid, 0, no inf or NaN.
    H = torch.diag(torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64))[None]
    match = torch.rand(1, 2, 4, 5, dtype=torch.float64) * 10
    pix = pixel_grid(4, 5, dtype=torch.float64)
    u, valid = match_to_residual_flow(match, pix, H)
    assert not valid.any()
    assert torch.equal(u, torch.zeros_like(u))


def test_source_height_with_vertical_motion():
    s = scene("cityscapes", "bump")
    assert source_height(s.normal, s.height, s.T_src_tgt).item() == pytest.approx(
        s.source_height, abs=1e-12
    )
    assert s.source_height != pytest.approx(s.height)


@pytest.mark.parametrize("motion", ["prev", "next"])
def test_sampling_warped_source_at_p_plus_u_res_reproduces_target(motion):
    s = make_scene(width=384, height_px=128, **KITTI, **MOTIONS[motion])
    pix = grid_like(s)
    H = homography(s.K, s.T_src_tgt, s.normal, s.height)
    warped, valid_w = warp_with_homography(s.image_source, H)
    gamma = depth_to_gamma(s.depth, pix, s.K, s.normal, s.height)
    u_res = gamma_to_residual_flow(gamma, pix, s.K, s.T_src_tgt, s.normal, s.height)
    good, valid = sample(warped, pix + u_res)
    bad, valid_bad = sample(warped, pix - u_res)
    # Co-visible, near (texture well resolved), and not next to an occlusion edge in I_w.
    region = s.covisible & valid & valid_bad & (s.depth < 25)
    err = (good - s.image_target).abs()[region]
    err_bad = (bad - s.image_target).abs()[region & (gamma > 0.05)]
    assert region.sum() > 2000
    assert err.median().item() < 2e-3
    assert err_bad.median().item() > 5 * err.median().item()
    # On the road u_res = 0 and the homography alone aligns the images.
    road = region & (s.label == ROAD) & valid_w
    assert (warped - s.image_target).abs()[road].median().item() < 2e-3


@pytest.mark.parametrize("camera", list(CAMERAS))
@pytest.mark.parametrize("motion", list(MOTIONS))
def test_round_trips_gamma_flow_depth(camera, motion):
    s = scene(camera, motion)
    pix = grid_like(s)
    known = (s.label > 0) & (s.depth < 100)
    gamma = depth_to_gamma(s.depth, pix, s.K, s.normal, s.height)
    u_res = gamma_to_residual_flow(gamma, pix, s.K, s.T_src_tgt, s.normal, s.height)
    m = residual_flow_to_signed_flow(u_res, pix, s.K, s.T_src_tgt)
    assert torch.allclose(signed_flow_to_residual_flow(m, pix, s.K, s.T_src_tgt), u_res, atol=1e-9)
    gamma_m, valid_m = signed_flow_to_gamma(m, pix, s.K, s.T_src_tgt, s.normal, s.height)
    ok = known & valid_m
    assert ok.sum() > 0.99 * known.sum()
    assert (gamma_m - gamma)[ok].abs().max().item() < 1e-9
    depth_pp = gamma_to_depth(gamma_m, pix, s.K, s.normal, s.height)
    assert ((depth_pp - s.depth)[ok] / s.depth[ok]).abs().max().item() < 1e-9
    # The paper's S-form (eq. 3 + 4) equals the v-form wherever both are defined.
    S, valid_s = residual_flow_to_scale(u_res, pix, s.K, s.T_src_tgt)
    gamma_s, valid_g = scale_to_gamma(S, s.K, s.T_src_tgt, s.normal, s.height)
    both = ok & valid_s & valid_g
    assert both.sum() > 0.99 * known.sum()
    assert (gamma_s - gamma)[both].abs().max().item() < 1e-9
    # And S = m T_z / |v|.
    v = epipolar_vector(pix, s.K, s.T_src_tgt)
    tz = source_camera_centre(s.T_src_tgt)[:, 2]
    assert (S - m * tz / v.norm(dim=1, keepdim=True))[both].abs().max().item() < 1e-9


def test_pure_forward_motion_epipole_at_principal_point():
    K = torch.tensor(kitti_K(640, 192))[None]
    for tz in (-1.0, 1.0, 0.3):
        T = make_pose(
            torch.eye(3, dtype=torch.float64)[None],
            torch.tensor([[0.0, 0.0, -tz]], dtype=torch.float64),
        )
        e, valid = epipole(K, T)
        assert valid.all() and torch.allclose(e[0], K[0, :2, 2], atol=1e-12)
    s = make_scene(**KITTI, source_centre=(0.0, 0.0, -1.0), yaw_deg=0.0)
    pix = grid_like(s)
    road = s.label == ROAD
    H = homography(s.K, s.T_src_tgt, s.normal, s.height)
    gamma = depth_to_gamma(s.depth, pix, s.K, s.normal, s.height)
    u_res = gamma_to_residual_flow(gamma, pix, s.K, s.T_src_tgt, s.normal, s.height)
    S, _ = residual_flow_to_scale(u_res, pix, s.K, s.T_src_tgt)
    assert gamma[road].abs().max() < 1e-12 and S[road].abs().max() < 1e-12
    assert u_res.abs().amax(dim=1, keepdim=True)[road].max() < 1e-9
    assert (apply_h(H, pix) - s.source_pixels).abs().amax(1, keepdim=True)[
        road & (s.depth < 80)
    ].max() < 1e-9


def forward_pose(tz: float, dtype=torch.float64, lateral: float = 0.02):
    """Source centre at (lateral, 0, tz) in the target frame, no rotation."""
    return make_pose(
        torch.eye(3, dtype=dtype)[None], -torch.tensor([[lateral, 0.0, tz]], dtype=dtype)
    )


def test_published_ranges_of_S_and_flow():
    # GEOMETRY.md, KITTI K at 640x192, h = 1.65, points at depths 1.5-80 m and heights
    # -0.2..5 m that both cameras see: T_z = -1 m gives S in about [-0.45, 0.02] and
    # |u_res| <= 100 px beyond about 3.8 m; T_z = +1 m gives S in about [-0.01, 2.6].
    K = torch.tensor(kitti_K(640, 192))[None]
    N = road_normal(0.0, dtype=torch.float64)
    pix = pixel_grid(192, 640, dtype=torch.float64)
    blank = torch.zeros(1, 1, 192, 640, dtype=torch.float64)
    for tz, lo, hi in ((-1.0, -0.46, 0.02), (1.0, -0.012, 2.6)):
        T = forward_pose(tz, lateral=0.0)
        S_all = []
        for depth in (1.5, 2.0, 3.0, 3.8, 10.0, 30.0, 80.0):
            D = torch.full((1, 1, 192, 640), depth, dtype=torch.float64)
            gamma = depth_to_gamma(D, pix, K, N, 1.65)
            height = gamma * depth
            source_pix, z = project(
                transform_points(T, backproject(D, Intrinsics(K, 192, 640).inverse)), K
            )
            _, seen = sample(blank, source_pix)
            keep = (height >= -0.2) & (height <= 5.0) & seen & (z > 0)
            u_res, ok = gamma_to_residual_flow(gamma, pix, K, T, N, 1.65, return_valid=True)
            S, vs = residual_flow_to_scale(u_res, pix, K, T)
            S_all.append(S[keep & ok & vs])
            if tz < 0 and depth >= 3.8:
                assert u_res.norm(dim=1, keepdim=True)[keep & ok].max().item() <= 100.0
        S_all = torch.cat(S_all)
        assert lo <= S_all.min().item() <= lo + 0.02 and hi - 0.1 <= S_all.max().item() <= hi


def test_tz_to_zero_stays_finite_and_float32_matches_float64():
    K = torch.tensor(kitti_K(64, 24))[None]
    N = road_normal(math.radians(2.18), dtype=torch.float64)
    pix = pixel_grid(24, 64, dtype=torch.float64)
    gamma = torch.linspace(0.0, 0.3, 24 * 64, dtype=torch.float64).reshape(1, 1, 24, 64)
    for tz in (1.0, -1.0, 1e-2, -1e-3, 1e-6, -1e-6):
        T = forward_pose(tz, lateral=0.3 * abs(tz))
        u64 = gamma_to_residual_flow(gamma, pix, K, T, N, 1.22)
        u32 = gamma_to_residual_flow(
            gamma.float(), pix.float(), K.float(), T.float(), N.float(), 1.22
        )
        scale = u64.abs().max().item()
        assert torch.isfinite(u32).all() and scale > 0
        assert (u32.double() - u64).abs().max().item() <= 1e-5 * scale
        m64 = residual_flow_to_signed_flow(u64, pix, K, T)
        g64, valid = signed_flow_to_gamma(m64, pix, K, T, N, 1.22, v_min=0.0)
        assert torch.isfinite(g64).all() and valid.float().mean() > 0.99
        assert (g64 - gamma)[valid].abs().max().item() < 1e-6
    # Standstill: no motion, no parallax, nothing valid, nothing non-finite (values or grads).
    T0 = torch.eye(4, dtype=torch.float64)[None]
    g = gamma.clone().requires_grad_(True)
    u0 = gamma_to_residual_flow(g, pix, K, T0, N, 1.22)
    assert torch.equal(u0, torch.zeros_like(u0))
    m = torch.full_like(gamma, 3.0, requires_grad=True)
    g0, valid0 = signed_flow_to_gamma(m, pix, K, T0, N, 1.22)
    S0, valid_s = residual_flow_to_scale(u0, pix, K, T0)
    gs, valid_g = scale_to_gamma(S0, K, T0, N, 1.22)
    assert not valid0.any() and not valid_s.any() and not valid_g.any()
    (u0.sum() + g0.sum() + gs.sum()).backward()
    assert torch.isfinite(g.grad).all() and torch.isfinite(m.grad).all()


def test_degenerate_depth_and_rays_are_invalid_not_inf():
    K = torch.tensor(kitti_K(64, 24))[None]
    N = road_normal(0.0, dtype=torch.float64)
    pix = pixel_grid(24, 64, dtype=torch.float64)
    depth = torch.zeros(1, 1, 24, 64, dtype=torch.float64)
    depth[..., ::2] = -1.0
    gamma, valid = depth_to_gamma(depth, pix, K, N, 1.65, return_valid=True)
    assert not valid.any() and torch.equal(gamma, torch.zeros_like(gamma))
    # Above the horizon with gamma = 0 the ray never meets the plane: depth 0, invalid.
    D, valid_d = gamma_to_depth(torch.zeros_like(depth), pix, K, N, 1.65, return_valid=True)
    horizon = 24 / 2
    assert not valid_d[..., : int(horizon), :].any() and valid_d[..., int(horizon) + 1 :, :].all()
    assert torch.isfinite(D).all()


def test_plane_gradcheck():
    s = make_scene(width=8, height_px=6, **CITYSCAPES, **BUMP)
    pix = grid_like(s)
    gamma = (0.05 + 0.1 * torch.rand(1, 1, 6, 8, dtype=torch.float64)).requires_grad_(True)
    T = s.T_src_tgt.clone().requires_grad_(True)
    N = s.normal.clone().requires_grad_(True)
    h = torch.tensor([1.22], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda T, N, h: homography(s.K, T, N, h), (T, N, h))
    assert torch.autograd.gradcheck(
        lambda g, T, N, h: gamma_to_residual_flow(g, pix, s.K, T, N, h), (gamma, T, N, h)
    )
    m = (2 + torch.rand(1, 1, 6, 8, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda m, T: signed_flow_to_gamma(m, pix, s.K, T, s.normal, 1.22)[0], (m, T)
    )
    assert torch.autograd.gradcheck(
        lambda g, N, h: gamma_to_depth(g, pix, s.K, N, h), (gamma, N, h)
    )
    depth = (s.depth + 1).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda d, N: depth_to_gamma(d, pix, s.K, N, 1.22), (depth, N))
    assert torch.autograd.gradcheck(
        lambda m, T: signed_flow_to_residual_flow(m, pix, s.K, T), (m, T)
    )


def test_plane_shape_errors_name_the_argument():
    K, T, N = torch.eye(3)[None], torch.eye(4)[None], torch.tensor([[0.0, 1.0, 0.0]])
    pix = pixel_grid(4, 5)
    with pytest.raises(ValueError, match="'normal'"):
        homography(K, T, torch.zeros(3), 1.65)
    with pytest.raises(ValueError, match="'height'"):
        homography(K, T, N, "tall")
    with pytest.raises(ValueError, match="'gamma'"):
        gamma_to_residual_flow(torch.zeros(1, 2, 4, 5), pix, K, T, N, 1.65)
    with pytest.raises(ValueError, match="'m'"):
        signed_flow_to_gamma(torch.zeros(1, 4, 5), pix, K, T, N, 1.65)
    with pytest.raises(ValueError, match="'pixels'"):
        epipolar_vector(torch.zeros(1, 3, 4, 5), K, T)
    with pytest.raises(ValueError, match="'T_src_tgt'"):
        epipole(K, torch.eye(3)[None])
