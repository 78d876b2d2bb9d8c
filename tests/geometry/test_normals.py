import math

import numpy as np
import pytest
import torch
from closed_form import BOX_SIDE, BOX_TOP, CITYSCAPES, KITTI, ROAD, ROLLED, make_scene

from monopp.geometry import (
    DEFAULT_TRAPEZOID,
    Intrinsics,
    camera_height_from_depth,
    camera_height_ransac,
    flat_area_mask,
    gamma_to_depth,
    in_trapezoid,
    pixel_grid,
    surface_normals,
    trapezoid_mask,
)

CAMERAS = {"kitti": KITTI, "cityscapes": CITYSCAPES, "rolled": ROLLED}


def interior(mask, n=1):
    """Drop pixels whose neighbourhood crosses a label edge (normals mix surfaces there)."""
    m = torch.nn.functional.pad(mask.to(torch.float64), (n, n, n, n))  # the border is an edge too
    pooled = -torch.nn.functional.max_pool2d(-m, 2 * n + 1, stride=1)
    return pooled > 0.5


@pytest.mark.parametrize("camera", list(CAMERAS))
@pytest.mark.parametrize("n", [1, 2])
def test_surface_normals_of_road_and_box_faces(camera, n):
    s = make_scene(width=256, height_px=96, **CAMERAS[camera])
    normals = surface_normals(s.depth, s.K, n=n)
    assert normals.shape == (1, 3, 96, 256)
    road = interior(s.label == ROAD, n)
    cos = (normals * s.normal[:, :, None, None]).sum(1, keepdim=True)
    # Exact planes: the averaged normal is the plane normal, pointing away from the camera.
    assert (cos[road] - 1).abs().max().item() < 1e-9
    top = interior(s.label == BOX_TOP, n)
    if top.any():
        assert (cos[top] - 1).abs().max().item() < 1e-9
    side = torch.zeros_like(road)
    for face in s.face[s.label == BOX_SIDE].unique():
        side |= interior(s.face == face, n)
    assert side.sum() > 50 and cos[side].abs().max().item() < 1e-9  # vertical faces
    unit = normals.norm(dim=1, keepdim=True)
    assert ((unit - 1).abs() < 1e-9)[interior(s.depth > 0, n)].all()
    # Pixels without depth (sky) and the image border get no normal.
    assert (normals.abs().sum(1) == 0)[0][(s.depth[0, 0] == 0)].all()
    assert (normals[..., :n, :] == 0).all() and (normals[..., -n:] == 0).all()


def test_normals_are_scale_invariant_and_differentiable():
    s = make_scene(width=48, height_px=24, **KITTI)
    a = surface_normals(s.depth, s.K)
    b = surface_normals(3.7 * s.depth, s.K)
    assert torch.allclose(a, b, atol=1e-12)
    d = (
        s.depth[..., 14:20, 10:18] + 0.1 * torch.rand(1, 1, 6, 8, dtype=torch.float64)
    ).requires_grad_(True)
    K = Intrinsics(s.K, 24, 48).cropped(14, 10, 6, 8).K
    assert torch.autograd.gradcheck(lambda x: surface_normals(x, K), (d,))


def test_trapezoid_mask_shape():
    mask = trapezoid_mask(10, 20, (0.5, 0.4, 0.6, 1.0, 0.0, 1.0))
    assert mask.shape == (1, 1, 10, 20) and mask.dtype == torch.bool
    assert not mask[0, 0, :5].any()  # above y_top
    assert mask[0, 0, 9].sum() >= 18  # the bottom row spans (nearly) the whole width
    row = mask[0, 0, 5]  # just below the top: about the top edge's width
    assert row.sum().item() == pytest.approx(0.2 * 20 + 0.1 * 20 * 2, abs=2)
    with pytest.raises(ValueError, match="trapezoid"):
        trapezoid_mask(10, 20, (0.5, 0.6, 0.4, 1.0, 0.0, 1.0))


def test_in_trapezoid_points_by_hand_and_against_the_mask():
    trap = (0.5, 0.4, 0.6, 1.0, 0.0, 1.0)
    # at y = 0.6 (a fifth of the way down) the edges are at x = 0.32 and 0.68
    x = np.array([0.5, 0.31, 0.33, 0.67, 0.69, 0.5, 0.0, 1.0, 0.5])
    y = np.array([0.75, 0.6, 0.6, 0.6, 0.6, 0.49, 1.0, 1.0, 1.01])
    expected = [True, False, True, True, False, False, True, True, False]
    assert in_trapezoid(x, y, trap).tolist() == expected
    # numpy points at the pixel centres give the torch mask, pixel for pixel
    ys, xs = np.mgrid[0:10, 0:20]
    points = in_trapezoid((xs + 0.5) / 20, (ys + 0.5) / 10, trap)
    assert np.array_equal(points, trapezoid_mask(10, 20, trap)[0, 0].numpy())
    with pytest.raises(ValueError, match="6 values"):
        in_trapezoid(x, y, trap[:5])


@pytest.mark.parametrize("camera", list(CAMERAS))
@pytest.mark.parametrize("scale", [1.0, 0.05, 13.0])
def test_flat_area_mask_flags_road_not_boxes(camera, scale):
    s = make_scene(width=256, height_px=96, **CAMERAS[camera])
    depth = scale * s.depth  # any scale: the gamma test rescales to the camera height
    mask = flat_area_mask(depth, s.K, s.normal, s.height, trapezoid=None)
    assert mask.dtype == torch.bool and mask.shape == s.depth.shape
    road = interior(s.label == ROAD)
    assert mask[road].float().mean().item() > 0.99
    assert not mask[s.label == BOX_SIDE].any()
    tops = s.label == BOX_TOP
    assert tops.sum() > 20 and not mask[tops].any()  # flat, but 1.1 m above the road
    assert not mask[s.label == 0].any()
    # Without rescaling a wrongly scaled depth no longer looks like the road.
    if scale != 1.0:
        raw = flat_area_mask(
            depth, s.K, s.normal, s.height, trapezoid=None, rescale_to_height=False
        )
        assert raw[road].float().mean().item() < 0.5


def test_flat_area_mask_trapezoid_and_pitch_matter():
    s = make_scene(width=256, height_px=96, **CITYSCAPES)
    full = flat_area_mask(s.depth, s.K, s.normal, s.height, trapezoid=None)
    trap = flat_area_mask(s.depth, s.K, s.normal, s.height, trapezoid=DEFAULT_TRAPEZOID)
    inside = trapezoid_mask(96, 256, DEFAULT_TRAPEZOID)
    assert torch.equal(trap, full & inside)
    # GEOMETRY.md "Pitch matters": a zero-pitch normal on a camera pitched 2.18 deg still
    # passes the flat mask (2.18 < 3 deg) but puts eq. 5 road depths far off.
    flat_normal = torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64)
    wrong = flat_area_mask(
        s.depth, s.K, flat_normal, s.height, trapezoid=None, rescale_to_height=False
    )
    assert (wrong & full).sum() > 0.95 * full.sum()
    pixels = pixel_grid(96, 256, dtype=torch.float64)
    road_depth = gamma_to_depth(torch.zeros_like(s.depth), pixels, s.K, flat_normal, s.height)
    rel = ((road_depth - s.depth) / s.depth).abs()[full]
    assert rel.median().item() > 0.15 and rel.max().item() > 0.4
    right = gamma_to_depth(torch.zeros_like(s.depth), pixels, s.K, s.normal, s.height)
    assert ((right - s.depth) / s.depth).abs()[full].max().item() < 1e-9


@pytest.mark.parametrize("camera", list(CAMERAS))
def test_camera_height_from_scaled_depth_gives_the_scale(camera):
    s = make_scene(width=256, height_px=96, **CAMERAS[camera])
    road = interior(s.label == ROAD)
    assert camera_height_from_depth(s.depth, s.K, s.normal, road).item() == pytest.approx(
        s.height, rel=1e-9
    )
    for scale in (0.1, 2.5):
        depth = torch.cat([s.depth, scale * s.depth])
        mask = flat_area_mask(depth, s.K.expand(2, 3, 3), s.normal.expand(2, 3), s.height)
        est = camera_height_from_depth(depth, s.K.expand(2, 3, 3), s.normal.expand(2, 3), mask)
        assert est[0].item() == pytest.approx(s.height, rel=1e-6)
        assert (est[1] / est[0]).item() == pytest.approx(scale, rel=1e-6)
    empty = torch.zeros_like(road)
    assert math.isnan(camera_height_from_depth(s.depth, s.K, s.normal, empty).item())


@pytest.mark.parametrize("camera", list(CAMERAS))
def test_camera_height_ransac_ignores_box_tops(camera):
    s = make_scene(width=256, height_px=96, **CAMERAS[camera])
    # Candidate pixels: every upward-facing surface, road AND box tops (outliers).
    cand = interior(s.label == ROAD) | (s.label == BOX_TOP)
    gen = torch.Generator().manual_seed(0)
    h, n = camera_height_ransac(2.0 * s.depth, s.K, cand, normal_prior=s.normal, generator=gen)
    assert h.item() == pytest.approx(2.0 * s.height, rel=1e-6)
    assert torch.allclose(n, s.normal, atol=1e-6)
    h0, _ = camera_height_ransac(s.depth, s.K, torch.zeros_like(cand))
    assert math.isnan(h0.item())


def test_normals_shape_errors_name_the_argument():
    K = torch.eye(3)[None]
    with pytest.raises(ValueError, match="'depth'"):
        surface_normals(torch.ones(1, 4, 4), K)
    with pytest.raises(ValueError, match="'n'"):
        surface_normals(torch.ones(1, 1, 4, 4), K, n=0)
    with pytest.raises(ValueError, match="'mask'"):
        camera_height_from_depth(
            torch.ones(1, 1, 4, 4), K, torch.tensor([[0.0, 1, 0]]), torch.ones(1, 1, 4, 4)
        )


def test_flat_area_mask_prior_fallback_per_image():
    # Image 0: the exact scene depth (the detector finds the road); image 1: a constant depth,
    # as an untrained network predicts (fronto-parallel: no pixel passes the normal test).
    s = make_scene(width=256, height_px=96, **KITTI)
    depth = torch.cat([s.depth, torch.full_like(s.depth, 10.0)])
    K, normal = s.K.expand(2, 3, 3), s.normal.expand(2, 3)
    inside = trapezoid_mask(96, 256, DEFAULT_TRAPEZOID)[0]
    plain = flat_area_mask(depth, K, normal, s.height)
    assert plain[1].sum() == 0 and plain[0].sum() > 0.5 * (inside & (s.depth[0] > 0)).sum()
    mask = flat_area_mask(depth, K, normal, s.height, prior_fallback=0.3)
    assert torch.equal(mask[0], plain[0])  # enough road found: the detector's mask stays
    assert torch.equal(mask[1], inside)  # nothing found: the trapezoid prior
    # A threshold above what the detector finds switches image 0 to the prior as well.
    found = (plain[0].sum() / inside.sum()).item()
    high = flat_area_mask(depth, K, normal, s.height, prior_fallback=min(1.0, found + 0.01))
    assert torch.equal(high[0], inside & (s.depth[0] > 0))
    # return_fallback says which images took the prior, with the same mask
    again, fell_back = flat_area_mask(depth, K, normal, s.height, prior_fallback=0.3,
                                      return_fallback=True)  # fmt: skip
    assert torch.equal(again, mask) and fell_back.tolist() == [False, True]
    _, none = flat_area_mask(depth, K, normal, s.height, return_fallback=True)
    assert none.tolist() == [False, False]  # prior_fallback 0: never
    with pytest.raises(ValueError, match="prior_fallback"):
        flat_area_mask(depth, K, normal, s.height, prior_fallback=1.5)
    with pytest.raises(ValueError, match="needs a trapezoid"):
        flat_area_mask(depth, K, normal, s.height, trapezoid=None, prior_fallback=0.3)
