"""The auto-mask of L_pp: the teacher's own rule and the loss.pp_automask switch."""

from __future__ import annotations

import pytest
import torch
from conftest import TINY_CONFIG
from synthetic_samples import scene_sample
from torch import nn

from monopp.batch import collate
from monopp.config import load_config
from monopp.geometry import make_pose
from monopp.losses import photometric_error, pp_loss
from monopp.method import TERM_NAMES, MonoPP

F64 = torch.float64


def test_teacher_automask_keeps_only_pixels_its_reprojection_explains():
    """pp_loss with identity errors keeps a pixel only where D_pp's best VALID warp beats the
    best unwarped source; a tie drops it. Pure L1 (alpha 0), so every error is hand-known."""
    g = torch.Generator().manual_seed(0)
    target = torch.rand(1, 3, 8, 12, generator=g, dtype=F64)
    small = 0.001 + 0.014 * torch.rand(1, 1, 8, 12, generator=g, dtype=F64)  # < 0.02
    warp_a = target + 0.3  # source a through D_pp: error 0.3 ...
    warp_a[..., :6] = (target + small)[..., :6]  # ... but only `small` on columns 0-5
    warp_b = target + 0.3
    warp_b[..., 9:] = target[..., 9:]  # source b through D_pp: exact on columns 9-11
    valid_a = torch.ones(1, 1, 8, 12, dtype=torch.bool)
    valid_a[..., 0, :] = False  # row 0 of warp a is invalid, however good it looks
    valid_b = torch.ones_like(valid_a)
    unwarped_a = target + 0.02  # the unwarped sources: 0.02 off ...
    unwarped_b = target + 0.02
    unwarped_b[..., 9:] = target[..., 9:]  # ... except a standing-still patch, columns 9-11
    identity = [photometric_error(x, target, 0.0) for x in (unwarped_a, unwarped_b)]
    warped, valid, masks = [[warp_a, warp_b]], [[valid_a, valid_b]], [valid_a | True]

    value = pp_loss(target, warped, valid, masks, 0.0, identity_errors=identity)
    # Kept: rows 1-7 of columns 0-5 (small < 0.02). Dropped: row 0 (warp a invalid, warp b
    # 0.3), columns 6-8 (0.3 > 0.02) and columns 9-11 (0 = 0, a tie).
    assert value.item() == pytest.approx(small[..., 1:, :6].mean().item(), rel=1e-9)
    # Without the teacher's auto-mask every pixel counts with its best valid error.
    best = torch.full_like(small, 0.3)
    best[..., 1:, :6] = small[..., 1:, :6]
    best[..., 9:] = 0.0
    plain = pp_loss(target, warped, valid, masks, 0.0)
    assert plain.item() == pytest.approx(best.mean().item(), rel=1e-9)


class _Forward(nn.Module):
    """Stands in for the pose net: every source 1 m along the optical axis."""

    def forward(self, target, source, offset):
        t = torch.tensor([[0.0, 0.0, -float(offset)]]).expand(target.shape[0], 3)
        return make_pose(torch.eye(3).expand(target.shape[0], 3, 3), t)


def _tiny_model_and_batch(*overrides):
    cfg = load_config([TINY_CONFIG], ["model.num_scales=1", *overrides])
    torch.manual_seed(0)
    model = MonoPP(cfg)
    model.pose_net = _Forward()
    with torch.no_grad():  # a varied teacher flow (the heads start at m = 0)
        for head in model.flowscale.decoder.heads.values():
            head.weight.normal_(0.0, 0.02)
    return model, collate([scene_sample(0, moving_objects=2)])


def test_pp_automask_teacher_changes_l_pp_and_nothing_else():
    outs = {}
    for choice in ("student", "teacher"):
        model, batch = _tiny_model_and_batch(f"loss.pp_automask={choice}")
        with torch.no_grad():
            outs[choice] = model(batch, model.cfg.schedule.warmup)
    a, b = outs["student"].terms, outs["teacher"].terms
    assert torch.isfinite(b["pp"]) and b["pp"].item() > 0
    assert a["pp"].item() != pytest.approx(b["pp"].item(), rel=1e-6)
    for name in TERM_NAMES:
        if name != "pp":
            assert a[name].item() == pytest.approx(b[name].item(), rel=1e-6, abs=1e-9), name
