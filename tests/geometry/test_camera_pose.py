import math

import pytest
import torch
from closed_form import TOL

from monopp.geometry import Intrinsics, axis_angle_to_matrix, invert_pose, make_pose

DTYPES = [torch.float32, torch.float64]


def random_pose(batch: int, dtype: torch.dtype, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    aa = torch.randn(batch, 3, generator=g, dtype=torch.float64) * 0.3
    t = torch.randn(batch, 3, generator=g, dtype=torch.float64)
    return make_pose(axis_angle_to_matrix(aa), t).to(dtype)


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("dtype", DTYPES)
def test_from_normalized_and_inverse(batch, dtype):
    intr = Intrinsics.from_normalized(0.58, 1.92, 0.5, 0.5, 192, 640, batch_size=batch, dtype=dtype)
    assert intr.K.shape == (batch, 3, 3) and intr.K.dtype == dtype
    # fx = 0.58 W; the principal point 0.5 (image centre, edge to edge) is pixel (W - 1) / 2.
    assert intr.K[0, 0, 0].item() == pytest.approx(371.2, rel=1e-6)
    assert intr.K[0, 1, 1].item() == pytest.approx(368.64, rel=1e-6)
    assert intr.K[0, 0, 2].item() == pytest.approx(319.5) and intr.K[
        0, 1, 2
    ].item() == pytest.approx(95.5)
    exact = torch.linalg.inv(intr.K.double())
    assert torch.allclose(intr.inverse.double(), exact, rtol=TOL[dtype], atol=TOL[dtype] * 1e-3)
    norm = intr.normalized()[0]
    assert torch.allclose(norm, torch.tensor([0.58, 1.92, 0.5, 0.5], dtype=dtype), atol=TOL[dtype])


def test_inverse_with_skew_matches_linalg():
    K = torch.tensor(
        [[[500.0, 3.0, 310.0], [0.0, 480.0, 100.0], [0.0, 0.0, 1.0]]], dtype=torch.float64
    )
    assert torch.allclose(Intrinsics(K, 200, 600).inverse, torch.linalg.inv(K), atol=1e-12)


def test_scaled_follows_pixel_centre_convention():
    # The centre of the image must stay the centre: (W-1)/2 -> (W'-1)/2.
    intr = Intrinsics.from_normalized(0.58, 1.92, 0.5, 0.5, 375, 1242, dtype=torch.float64)
    small = intr.scaled(192, 640)
    assert small.K[0, 0, 2].item() == pytest.approx((640 - 1) / 2, abs=1e-9)
    assert small.K[0, 1, 2].item() == pytest.approx((192 - 1) / 2, abs=1e-9)
    assert small.K[0, 0, 0].item() == pytest.approx(0.58 * 640, abs=1e-9)
    # A scene point seen at u in the big image is seen at (u + 0.5) s - 0.5 in the small one.
    X = torch.tensor([1.3, -0.4, 7.0], dtype=torch.float64)
    p_big = intr.K[0] @ X / X[2]
    p_small = small.K[0] @ X / X[2]
    assert p_small[0].item() == pytest.approx((p_big[0].item() + 0.5) * 640 / 1242 - 0.5, abs=1e-9)
    assert p_small[1].item() == pytest.approx((p_big[1].item() + 0.5) * 192 / 375 - 0.5, abs=1e-9)
    back = small.scaled(375, 1242)
    assert torch.allclose(back.K, intr.K, atol=1e-9)


def test_cropped_and_flipped():
    intr = Intrinsics.from_normalized(0.58, 1.92, 0.5, 0.5, 192, 640, dtype=torch.float64)
    crop = intr.cropped(10, 20, 100, 300)
    assert (crop.height, crop.width) == (100, 300)
    X = torch.tensor([0.7, 0.2, 5.0], dtype=torch.float64)
    p = intr.K[0] @ X / X[2]
    q = crop.K[0] @ X / X[2]
    assert torch.allclose(
        q[:2], p[:2] - torch.tensor([20.0, 10.0], dtype=torch.float64), atol=1e-12
    )
    with pytest.raises(ValueError, match="crop"):
        intr.cropped(100, 0, 100, 640)
    # Flipping the image = mirroring x: the point (-X, Y, Z) appears at u' = W - 1 - u.
    flip = intr.flipped()
    Xm = X * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    pf = flip.K[0] @ Xm / Xm[2]
    assert pf[0].item() == pytest.approx(640 - 1 - p[0].item(), abs=1e-9)
    assert pf[1].item() == pytest.approx(p[1].item(), abs=1e-12)
    assert torch.equal(flip.flipped().K, intr.K)


def test_intrinsics_rejects_bad_input():
    with pytest.raises(ValueError, match="'K'"):
        Intrinsics(torch.eye(3), 10, 10)
    with pytest.raises(ValueError, match="'height'"):
        Intrinsics(torch.eye(3)[None], 0, 10)


@pytest.mark.parametrize("dtype", DTYPES)
def test_axis_angle_closed_form(dtype):
    angle = 0.7
    R = axis_angle_to_matrix(torch.tensor([[0.0, angle, 0.0]], dtype=dtype))[0]
    expected = torch.tensor(
        [[math.cos(angle), 0, math.sin(angle)], [0, 1, 0], [-math.sin(angle), 0, math.cos(angle)]],
        dtype=dtype,
    )
    assert torch.allclose(R, expected, atol=TOL[dtype])
    # Orthonormal with determinant 1 for random axes, identity at zero.
    aa = torch.randn(5, 3, dtype=dtype, generator=torch.Generator().manual_seed(1))
    Rs = axis_angle_to_matrix(aa)
    eye = torch.eye(3, dtype=dtype).expand(5, 3, 3)
    assert torch.allclose(Rs @ Rs.transpose(1, 2), eye, atol=10 * TOL[dtype])
    assert torch.allclose(torch.linalg.det(Rs), torch.ones(5, dtype=dtype), atol=10 * TOL[dtype])
    assert torch.equal(
        axis_angle_to_matrix(torch.zeros(1, 3, dtype=dtype))[0], torch.eye(3, dtype=dtype)
    )
    # The axis is the rotation's fixed vector.
    assert torch.allclose((Rs @ aa[..., None])[..., 0], aa, atol=10 * TOL[dtype])


@pytest.mark.parametrize("batch", [1, 4])
@pytest.mark.parametrize("dtype", DTYPES)
def test_invert_pose_round_trip(batch, dtype):
    T = random_pose(batch, dtype)
    eye = torch.eye(4, dtype=dtype).expand(batch, 4, 4)
    assert torch.allclose(T @ invert_pose(T), eye, atol=10 * TOL[dtype])
    assert torch.allclose(invert_pose(invert_pose(T)), T, atol=10 * TOL[dtype])


def test_pose_gradcheck():
    aa = torch.tensor(
        [[0.1, -0.2, 0.3], [1e-6, 0.0, 2e-6], [0.0, 0.0, 0.0]],
        dtype=torch.float64,
        requires_grad=True,
    )
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (aa,))
    T = random_pose(2, torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(invert_pose, (T,))


def test_pose_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="'axis_angle'"):
        axis_angle_to_matrix(torch.zeros(3))
    with pytest.raises(ValueError, match="'t'"):
        make_pose(torch.eye(3)[None], torch.zeros(1, 4))
    with pytest.raises(ValueError, match="batch sizes disagree"):
        make_pose(torch.eye(3).expand(2, 3, 3), torch.zeros(3, 3))
    with pytest.raises(ValueError, match="'T'"):
        invert_pose(torch.eye(4, dtype=torch.int64)[None])
