import math

import numpy as np
import pytest
import torch
from PIL import Image

from monopp.data.transforms import (
    Augmentation,
    ColorJitterParams,
    flip_normal,
    flip_pose,
    hflip,
    make_sample,
    resize,
    to_tensor,
)
from monopp.geometry import Intrinsics, axis_angle_to_matrix, make_pose, road_normal


def random_image(seed, size=(62, 30)):
    rng = np.random.default_rng(seed)
    return Image.fromarray(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8))


def native_k(width=62, height=30):
    K = torch.tensor([[[40.0, 0.0, 25.0], [0.0, 41.0, 12.0], [0.0, 0.0, 1.0]]])
    return Intrinsics(K, height, width)


def test_to_tensor_range_shape_and_values():
    img = Image.fromarray(np.array([[[0, 128, 255], [10, 20, 30]]], dtype=np.uint8))
    t = to_tensor(img)
    assert t.shape == (3, 1, 2) and t.dtype == torch.float32
    assert torch.allclose(t[:, 0, 0], torch.tensor([0.0, 128 / 255, 1.0]))
    assert torch.allclose(t[:, 0, 1], torch.tensor([10, 20, 30]) / 255)


def test_resize_is_lanczos_and_flip_is_an_involution():
    img = random_image(0)
    assert np.array_equal(
        np.asarray(resize(img, 16, 32)), np.asarray(img.resize((32, 16), Image.Resampling.LANCZOS))
    )
    assert resize(img, 30, 62) is img
    assert np.array_equal(np.asarray(hflip(hflip(img))), np.asarray(img))
    assert np.array_equal(np.asarray(hflip(img)), np.asarray(img)[:, ::-1])


def test_jitter_draws_stay_in_range_with_a_permuted_order():
    g = torch.Generator().manual_seed(0)
    draws = [ColorJitterParams.draw(0.2, 0.2, 0.2, 0.1, generator=g) for _ in range(300)]
    for name, low, high in (
        ("brightness", 0.8, 1.2),
        ("contrast", 0.8, 1.2),
        ("saturation", 0.8, 1.2),
        ("hue", -0.1, 0.1),
    ):
        values = np.array([getattr(d, name) for d in draws])
        assert values.min() >= low and values.max() <= high
        assert values.min() < low + 0.02 and values.max() > high - 0.02  # the range is used
    assert all(sorted(d.order) == [0, 1, 2, 3] for d in draws)
    assert len({d.order for d in draws}) > 12  # orders really vary


def test_jitter_identity_and_a_brightness_only_draw():
    img = random_image(1)
    assert np.array_equal(np.asarray(ColorJitterParams().apply(img)), np.asarray(img))
    brighter = ColorJitterParams(brightness=1.1).apply(img)
    expected = np.clip(np.asarray(img).astype(np.float64) * 1.1, 0, 255)
    assert np.abs(np.asarray(brighter).astype(np.float64) - expected).max() <= 1.0


@pytest.mark.parametrize("prob", [0.0, 1.0])
def test_augmentation_probabilities(prob):
    g = torch.Generator().manual_seed(1)
    draws = [
        Augmentation.draw(flip_prob=prob, color_jitter_prob=prob, generator=g) for _ in range(20)
    ]
    assert all(d.flip == bool(prob) for d in draws)
    assert all((d.jitter is not None) == bool(prob) for d in draws)


def test_augmentation_half_probability_is_roughly_half():
    g = torch.Generator().manual_seed(2)
    draws = [Augmentation.draw(generator=g) for _ in range(2000)]
    assert 0.45 < np.mean([d.flip for d in draws]) < 0.55
    assert 0.45 < np.mean([d.jitter is not None for d in draws]) < 0.55


def test_one_jitter_draw_is_shared_by_every_frame(monkeypatch):
    # identical frames must come out identical after jitter: one draw for all of them
    img = random_image(2)
    params = ColorJitterParams(1.15, 0.85, 1.2, 0.07, (3, 1, 0, 2))
    calls = []
    original = ColorJitterParams.apply

    def spy(self, image):
        calls.append(self)
        return original(self, image)

    monkeypatch.setattr(ColorJitterParams, "apply", spy)
    sample = make_sample(
        {0: img, -1: img.copy(), 1: img.copy()},
        native_k(),
        16,
        32,
        1.65,
        augmentation=Augmentation(jitter=params),
    )
    assert len(calls) == 3 and all(c is params for c in calls)
    assert torch.equal(sample.sources_aug[-1], sample.target_aug)
    assert torch.equal(sample.sources_aug[1], sample.target_aug)
    assert (sample.target_aug - sample.target).abs().max() > 0.05  # jitter did something
    expected = to_tensor(original(params, resize(img, 16, 32)))
    assert torch.equal(sample.target_aug, expected)
    assert torch.equal(sample.target, to_tensor(resize(img, 16, 32)))  # losses: un-jittered


def test_k_after_resize_is_hand_computed():
    sample = make_sample({0: random_image(0)}, native_k(), 15, 31, 1.65)
    sx, sy = 31 / 62, 15 / 30
    expected = torch.tensor(
        [[40 * sx, 0, (25 + 0.5) * sx - 0.5], [0, 41 * sy, (12 + 0.5) * sy - 0.5], [0, 0, 1]]
    )
    assert torch.allclose(sample.K, expected, atol=1e-5)
    assert expected[0, 2] == pytest.approx(12.25) and expected[1, 2] == pytest.approx(5.75)


def test_flip_mirrors_images_k_normal_depth_mask_and_poses():
    frames = {0: random_image(6), -1: random_image(7), 1: random_image(8)}
    depth = np.arange(30 * 62, dtype=np.float32).reshape(30, 62)
    mask = np.zeros((30, 62), bool)
    mask[:, :10] = True
    R = axis_angle_to_matrix(torch.tensor([[0.01, 0.05, 0.02]], dtype=torch.float64))
    T = make_pose(R, torch.tensor([[0.3, -0.05, 1.0]], dtype=torch.float64))[0].numpy()
    kwargs = dict(
        pitch_deg=2.0,
        roll_deg=1.5,
        depth_gt=depth,
        dynamic_mask=mask,
        poses_gt={-1: T, 1: np.linalg.inv(T)},
        pose_prior={-1: T, 1: np.full((4, 4), np.nan)},  # a two-view estimate, one missing
    )
    plain = make_sample(frames, native_k(), 16, 32, 1.5, **kwargs)
    flipped = make_sample(
        frames, native_k(), 16, 32, 1.5, augmentation=Augmentation(flip=True), **kwargs
    )
    assert flipped.flipped and not plain.flipped
    # images: mirror-then-resize equals resize-then-mirror up to rounding of the 8-bit values
    assert (flipped.target - plain.target.flip(-1)).abs().max() <= 1 / 255 + 1e-6
    assert (flipped.sources[-1] - plain.sources[-1].flip(-1)).abs().max() <= 1 / 255 + 1e-6
    # K: cx' = W - 1 - cx, the rest unchanged
    assert flipped.K[0, 2].item() == pytest.approx(31 - plain.K[0, 2].item())
    assert torch.equal(flipped.K[1], plain.K[1]) and flipped.K[0, 0] == plain.K[0, 0]
    # normal: x negated = the roll negated
    assert torch.allclose(flipped.normal, plain.normal * torch.tensor([-1.0, 1, 1]))
    expected = road_normal(math.radians(2.0), math.radians(-1.5), dtype=torch.float32)[0]
    assert torch.allclose(flipped.normal, expected, atol=1e-7)
    assert plain.normal[0] > 0
    # depth and mask mirrored, depth kept at its own size, mask at the training size
    assert torch.equal(flipped.depth_gt[0], torch.from_numpy(depth[:, ::-1].copy()))
    assert plain.dynamic_mask.shape == (1, 16, 32)
    assert plain.dynamic_mask[0, :, :5].all() and not plain.dynamic_mask[0, :, 6:].any()
    assert torch.equal(flipped.dynamic_mask, plain.dynamic_mask.flip(-1))
    # poses: a mirrored point maps to the mirrored image of its source point
    X = torch.tensor([1.0, -0.4, 7.0, 1.0], dtype=torch.float64)
    M = torch.diag(torch.tensor([-1.0, 1, 1, 1], dtype=torch.float64))
    Tf = flipped.poses_gt[-1].double()
    assert torch.allclose(Tf @ (M @ X), M @ (torch.from_numpy(T) @ X), atol=1e-5)
    assert Tf[0, 3] == pytest.approx(-0.3) and Tf[2, 3] == pytest.approx(1.0)
    # the pose prior is mirrored like the GT poses, and a missing one stays missing
    assert torch.allclose(flipped.pose_prior[-1], flipped.poses_gt[-1])
    assert torch.allclose(plain.pose_prior[-1], plain.poses_gt[-1])
    assert torch.isnan(flipped.pose_prior[1]).all()


def test_flip_helpers_are_involutions():
    T = make_pose(
        axis_angle_to_matrix(torch.tensor([[0.1, -0.2, 0.3]])), torch.tensor([[1.0, 2.0, 3.0]])
    )[0]
    assert torch.allclose(flip_pose(flip_pose(T)), T)
    n = road_normal(0.1, 0.2)[0]
    assert torch.equal(flip_normal(flip_normal(n)), n)
    K = native_k()
    assert torch.allclose(K.flipped().flipped().K, K.K)


def test_mismatched_frame_sizes_are_refused():
    with pytest.raises(ValueError, match="frame -1 has size 20x10"):
        make_sample(
            {0: random_image(0), -1: random_image(1, (20, 10))}, native_k(), 16, 32, 1.65, name="x"
        )
    with pytest.raises(ValueError, match="intrinsics refer to 31x30"):
        make_sample({0: random_image(0)}, native_k(width=31), 16, 32, 1.65)
