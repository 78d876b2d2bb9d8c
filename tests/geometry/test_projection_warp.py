import pytest
import torch
from closed_form import ROAD, TOL, make_scene

from monopp.geometry import (
    Intrinsics,
    axis_angle_to_matrix,
    backproject,
    homography,
    make_pose,
    pixel_grid,
    project,
    road_normal,
    sample,
    transform_points,
    warp_with_depth,
    warp_with_homography,
)

DTYPES = [torch.float32, torch.float64]


def kitti_intrinsics(height=24, width=40, batch=1, dtype=torch.float64):
    return Intrinsics.from_normalized(
        0.58, 1.92, 0.5, 0.5, height, width, batch_size=batch, dtype=dtype
    )


def test_pixel_grid_convention():
    grid = pixel_grid(3, 4, dtype=torch.float64)
    assert grid.shape == (1, 2, 3, 4)
    # Array pixel (i, j) sits at p = (u, v) = (j, i).
    assert grid[0, 0, 2, 3].item() == 3 and grid[0, 1, 2, 3].item() == 2


@pytest.mark.parametrize("batch", [1, 2])
@pytest.mark.parametrize("dtype", DTYPES)
def test_project_backproject_round_trip(batch, dtype):
    intr = kitti_intrinsics(batch=batch, dtype=dtype)
    g = torch.Generator().manual_seed(0)
    depth = (1 + 50 * torch.rand(batch, 1, 24, 40, generator=g, dtype=torch.float64)).to(dtype)
    points = backproject(depth, intr.inverse)
    assert points.shape == (batch, 3, 24, 40)
    assert torch.allclose(points[:, 2:3], depth, rtol=TOL[dtype])
    pixels, z = project(points, intr.K)
    grid = pixel_grid(24, 40, dtype=dtype).expand(batch, -1, -1, -1)
    assert torch.allclose(pixels, grid, atol=TOL[dtype] * 40)
    assert torch.allclose(z, depth, rtol=TOL[dtype])


@pytest.mark.parametrize("dtype", DTYPES)
def test_transform_points_matches_matrix_product(dtype):
    T = make_pose(
        axis_angle_to_matrix(torch.tensor([[0.1, 0.2, -0.3]])), torch.tensor([[1.0, -2.0, 0.5]])
    ).to(dtype)
    pts = torch.randn(1, 3, 2, 3, dtype=dtype, generator=torch.Generator().manual_seed(2))
    out = transform_points(T, pts)
    flat = pts.flatten(2)
    expected = (T[0, :3, :3] @ flat[0] + T[0, :3, 3:]).reshape(1, 3, 2, 3)
    assert torch.allclose(out, expected, atol=TOL[dtype])


def test_project_behind_camera_is_finite_and_outside():
    K = kitti_intrinsics().K
    pts = (
        torch.tensor([0.5, 0.1, -3.0], dtype=torch.float64)
        .reshape(1, 3, 1, 1)
        .expand(1, 3, 2, 2)
        .clone()
    )
    pts[0, 2, 0, 0] = 0.0
    pixels, z = project(pts, K)
    assert torch.isfinite(pixels).all()
    _, valid = sample(torch.ones(1, 1, 24, 40, dtype=torch.float64), pixels)
    assert not valid.any()


@pytest.mark.parametrize("dtype", DTYPES)
def test_identity_warp_returns_image_exactly(dtype):
    g = torch.Generator().manual_seed(3)
    image = torch.rand(2, 3, 24, 40, generator=g, dtype=torch.float64).to(dtype)
    depth = (2 + 10 * torch.rand(2, 1, 24, 40, generator=g, dtype=torch.float64)).to(dtype)
    eye = torch.eye(4, dtype=dtype).expand(2, 4, 4)
    warped, valid = warp_with_depth(image, depth, eye, kitti_intrinsics(batch=2, dtype=dtype))
    assert valid.all()
    assert torch.allclose(warped, image, atol=TOL[dtype])
    warped_h, valid_h = warp_with_homography(image, torch.eye(3, dtype=dtype).expand(2, 3, 3))
    assert valid_h.all() and torch.allclose(warped_h, image, atol=TOL[dtype])


@pytest.mark.parametrize("dtype", DTYPES)
def test_one_pixel_translation(dtype):
    # A fronto-parallel wall at depth D moved by t_x = D / fx appears one pixel further right
    # in the source: the warped image at u is the source at u + 1.
    intr = kitti_intrinsics(dtype=dtype)
    D = 7.0
    image = torch.rand(
        1, 2, 24, 40, generator=torch.Generator().manual_seed(4), dtype=torch.float64
    ).to(dtype)
    depth = torch.full((1, 1, 24, 40), D, dtype=dtype)
    fx = intr.K[0, 0, 0].item()
    T = torch.eye(4, dtype=dtype)[None].clone()
    T[0, 0, 3] = D / fx
    warped, valid = warp_with_depth(image, depth, T, intr)
    assert torch.allclose(warped[..., :-1], image[..., 1:], atol=TOL[dtype] * 10)
    assert valid[..., :-1].all() and not valid[..., -1].any()
    # sample() directly: half a pixel is the bilinear average.
    pixels = pixel_grid(24, 40, dtype=dtype) + torch.tensor([0.5, 0.0], dtype=dtype).reshape(
        1, 2, 1, 1
    )
    half, _ = sample(image, pixels)
    assert torch.allclose(
        half[..., :-1], (image[..., :-1] + image[..., 1:]) / 2, atol=TOL[dtype] * 10
    )


def test_sample_validity_edges():
    image = torch.arange(12, dtype=torch.float64).reshape(1, 1, 3, 4)
    pixels = torch.tensor(
        [[0.0, 3.0, 3.01, -0.01, float("nan")], [0.0, 2.0, 1.0, 1.0, 1.0]], dtype=torch.float64
    )
    out, valid = sample(image, pixels.reshape(1, 2, 1, 5))
    assert valid[0, 0, 0].tolist() == [True, True, False, False, False]
    assert out[0, 0, 0, 0].item() == 0.0 and out[0, 0, 0, 1].item() == 11.0
    assert torch.isfinite(out).all()


@pytest.mark.parametrize("camera", ["kitti", "cityscapes", "rolled"])
@pytest.mark.parametrize("dtype", DTYPES)
def test_homography_maps_road_pixels_exactly(camera, dtype):
    from closed_form import CITYSCAPES, KITTI, ROLLED

    params = {"kitti": KITTI, "cityscapes": CITYSCAPES, "rolled": ROLLED}[camera]
    s = make_scene(dtype=torch.float64, **params)
    H = homography(s.K, s.T_src_tgt, s.normal, s.height)
    grid = pixel_grid(*s.depth.shape[-2:], dtype=torch.float64)
    q = torch.einsum("rc,chw->rhw", H[0], torch.cat([grid[0], torch.ones_like(grid[0, :1])]))
    mapped = q[:2] / q[2:]
    road = (s.label[0, 0] == ROAD) & (s.depth[0, 0] < 60)
    err = (mapped - s.source_pixels[0]).abs().amax(dim=0)[road]
    assert err.max().item() < 1e-9 * 1e3  # pixel coordinates ~1e2: relative 1e-11
    # The homography warp equals the depth warp on road pixels, in both dtypes.
    src = s.image_source.to(dtype)
    w_h, v_h = warp_with_homography(src, H.to(dtype))
    w_d, v_d = warp_with_depth(src, s.depth.to(dtype), s.T_src_tgt.to(dtype), s.K.to(dtype))
    both = v_h & v_d & road[None, None]
    assert both.sum() > 500
    assert (w_h - w_d)[both].abs().max().item() < 10 * TOL[dtype] * 10
    # Off the road (box faces) the two warps disagree: the homography knows only the plane.
    boxes = v_h & v_d & (s.label >= 2) & s.covisible
    assert (w_h - w_d)[boxes].abs().mean().item() > 1e-3


def test_normal_from_pitch_matches_scene_mount():
    from closed_form import CITYSCAPES, ROLLED

    for params in (CITYSCAPES, ROLLED):
        s = make_scene(**params)
        n = road_normal(
            torch.tensor([params["pitch_deg"]], dtype=torch.float64).deg2rad(),
            float(torch.tensor(params["roll_deg"]).deg2rad()),
        )
        assert torch.allclose(n, s.normal, atol=1e-12)


def test_warp_gradcheck():
    g = torch.Generator().manual_seed(5)
    image = torch.rand(1, 1, 6, 7, generator=g, dtype=torch.float64, requires_grad=True)
    pixels = (torch.rand(1, 2, 3, 4, generator=g, dtype=torch.float64) * 5 + 0.3).requires_grad_(
        True
    )
    assert torch.autograd.gradcheck(lambda im, p: sample(im, p)[0], (image, pixels))
    K = kitti_intrinsics(6, 7).K
    depth = (3 + torch.rand(1, 1, 6, 7, generator=g, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda d: project(backproject(d, Intrinsics(K, 6, 7).inverse), K)[0], (depth,)
    )


def test_warp_shape_errors_name_the_argument():
    img = torch.zeros(1, 3, 4, 5)
    with pytest.raises(ValueError, match="'depth'"):
        warp_with_depth(img, torch.zeros(1, 4, 5), torch.eye(4)[None], torch.eye(3)[None])
    with pytest.raises(ValueError, match="'H_src_tgt'"):
        warp_with_homography(img, torch.eye(4)[None])
    with pytest.raises(ValueError, match="'pixels'"):
        sample(img, torch.zeros(1, 3, 4, 5))
    with pytest.raises(ValueError, match="batch sizes disagree"):
        warp_with_depth(
            torch.zeros(2, 3, 4, 5), torch.ones(3, 1, 4, 5), torch.eye(4)[None], torch.eye(3)[None]
        )
