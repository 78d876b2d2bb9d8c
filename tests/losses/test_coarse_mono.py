"""loss.mono_coarse: L_mono once more on area-averaged images and depth.

Rendered scenes of the synthetic world (exact depth and pose) check that the coarse loss is a
photometric loss of the true geometry (lowest at the true depth), that its gradient reaches
every full-size pixel under a coarse one equally, and that the step adds exactly
``mono_coarse_weight`` times it to L_mono.
"""

from __future__ import annotations

import pytest
import torch
from conftest import TINY_CONFIG

from monopp.batch import collate
from monopp.config import ConfigError, load_config
from monopp.data.synthetic import make_scene
from monopp.geometry.camera import Intrinsics
from monopp.losses import coarse_mono_loss


def rendered(seed: int, width: int = 192, height: int = 64):
    s = make_scene(width=width, height=height, num_frames=3, seed=seed)

    def img(k):
        return torch.as_tensor(s.images[k]).permute(2, 0, 1).float()[None]

    depth = torch.as_tensor(s.depths[1]).float()[None, None]
    depth = torch.where(depth > 0, depth, torch.full_like(depth, 100.0))  # the sky, as a student
    poses = [torch.as_tensor(s.relative_pose(k, 1)).float()[None] for k in (0, 2)]
    cam = Intrinsics(torch.as_tensor(s.K).float()[None], height, width)
    return img(1), [img(0), img(2)], depth, poses, cam


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_coarse_loss_is_lowest_at_the_true_depth(seed):
    target, sources, depth, poses, cam = rendered(seed)
    at = {k: coarse_mono_loss(target, sources, depth * k, poses, cam, 4).item()
          for k in (0.7, 1.0, 1.4)}
    # measured margins 1.3-2.1x (seed 0: 0.098 / 0.050 / 0.070)
    assert at[0.7] > 1.2 * at[1.0] and at[1.4] > 1.2 * at[1.0], at


def test_the_gradient_reaches_every_pixel_under_a_coarse_pixel_equally_in_inverse_depth():
    target, sources, depth, poses, cam = rendered(0)
    disp = (1.0 / (depth * 1.3)).requires_grad_(True)
    coarse_mono_loss(target, sources, 1.0 / disp, poses, cam, 4).backward()
    g = disp.grad[0, 0]
    blocks = g.reshape(16, 4, 48, 4)
    same = blocks[:, :1, :, :1].expand_as(blocks)
    assert torch.allclose(blocks, same, rtol=1e-5, atol=1e-6 * float(g.abs().max()))
    assert (g != 0).float().mean() > 0.3  # the case has gradient to spread


def test_a_plane_keeps_its_depth_at_the_coarse_size():
    """A plane's inverse depth is affine in the pixel, so the coarse depth (1 / the block's
    mean of 1 / D) is the plane's depth at the coarse pixel's centre; the mean of D itself
    would lie beyond it (the road's, rows under the horizon)."""
    import torch.nn.functional as F

    from monopp.geometry.projection import camera_rays

    _, _, _, _, cam = rendered(0)
    normal = torch.tensor([[0.0, -1.0, 0.0]])  # camera y down: the road below at height h
    h = 1.65
    rays = camera_rays(cam.inverse, 64, 192)  # [1,3,H,W], z = 1
    n_dot = (normal[:, :, None, None] * rays).sum(1, keepdim=True)
    below = -n_dot > 1e-3  # rows under the horizon
    depth = torch.where(below, h / (-n_dot).clamp(min=1e-3), torch.full_like(n_dot, 80.0))
    small = cam.scaled(16, 48)
    rays_c = camera_rays(small.inverse, 16, 48)
    n_dot_c = (normal[:, :, None, None] * rays_c).sum(1, keepdim=True)
    block_below = F.max_pool2d((~below).float(), 4) == 0
    exact = h / (-n_dot_c)
    coarse = 1.0 / F.avg_pool2d(1.0 / depth, 4)
    assert torch.allclose(coarse[block_below], exact[block_below], rtol=1e-5)
    plain = F.avg_pool2d(depth, 4)
    assert (plain[block_below] / exact[block_below]).max() > 1.04  # 1.044: the first full block


def test_a_masked_pixel_masks_its_whole_coarse_pixel():
    target, sources, depth, poses, cam = rendered(0)
    grads, values = [], []
    for block in (False, True):
        d = (depth * 1.3).requires_grad_(True)
        mask = torch.ones_like(depth, dtype=torch.bool)
        if block:
            mask[..., 8:12, 20:24] = False  # the coarse pixel (2, 5)
        else:
            mask[..., 9, 21] = False  # one full-size pixel of it
        value = coarse_mono_loss(target, sources, d, poses, cam, 4, mask=mask)
        value.backward()
        grads.append(d.grad)
        values.append(value)
    assert torch.equal(values[0], values[1]) and torch.equal(grads[0], grads[1])
    whole = coarse_mono_loss(target, sources, depth * 1.3, poses, cam, 4)
    assert values[0] != whole  # the pixel counted without the mask


def test_a_size_the_factor_does_not_divide_is_refused():
    target, sources, depth, poses, cam = rendered(0)
    with pytest.raises(ValueError, match="factor 5 must be >= 2 and divide 64x192"):
        coarse_mono_loss(target, sources, depth, poses, cam, 5)


@pytest.mark.parametrize("num_scales", [1, 4])
def test_the_step_adds_the_weighted_coarse_loss_to_l_mono(num_scales):
    """Once per step from the full-size depth, at its weight, whatever the decoder scales."""
    from synthetic_samples import scene_sample

    from monopp.method import MonoPP

    batch = collate([scene_sample(0), scene_sample(1)])
    outs = {}
    coarse_on = ["loss.mono_coarse=[4]", "loss.mono_coarse_weight=0.5"]
    for name, extra in (("off", []), ("on", coarse_on)):
        cfg = load_config(
            [TINY_CONFIG],
            [f"model.num_scales={num_scales}", "model.initial_depth=10.0", *extra],
        )
        torch.manual_seed(0)
        model = MonoPP(cfg).eval()
        with torch.no_grad():
            outs[name] = model(batch, cfg.schedule.warmup)
    off, on = outs["off"], outs["on"]
    assert torch.equal(off.depth, on.depth)
    poses = [on.poses[o] for o in sorted(batch.sources)]
    coarse = coarse_mono_loss(
        batch.target, [batch.sources[o] for o in sorted(batch.sources)], on.depth, poses,
        batch.intrinsics, 4,
    )
    assert coarse.item() > 0
    assert on.terms["mono"].item() == pytest.approx(
        off.terms["mono"].item() + 0.5 * coarse.item(), rel=1e-6
    )


@pytest.mark.parametrize(
    "value, expected",
    [
        ("[3]", "powers of two >= 2 that divide the image size"),
        ("[1]", "powers of two >= 2"),
        ("[4,4]", "unique factors"),
    ],
)
def test_a_bad_factor_names_the_key(value, expected):
    with pytest.raises(ConfigError) as err:
        load_config([TINY_CONFIG], [f"loss.mono_coarse={value}"])
    assert "loss.mono_coarse" in str(err.value) and expected in str(err.value)
