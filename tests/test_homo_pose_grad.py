"""loss.homo_pose_grad: which part of the pose the road homography trains."""

from pathlib import Path

import pytest
import torch
from synthetic_samples import scene_sample

from monopp.batch import collate
from monopp.config import StageConfig, load_config
from monopp.method import MonoPP

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "synthetic_tiny.yaml")


def _pose_head_grads(mode: str) -> tuple[float, float]:
    """|grad| of the pose head's rotation and translation outputs under L_homo alone."""
    # the trapezoid as M_flat: an untrained student's depth has no road of its own
    overrides = ["model.num_scales=1", "loss.flat.prior_fallback=1"]
    cfg = load_config([TINY], [*overrides, f"loss.homo_pose_grad={mode}"])
    torch.manual_seed(0)
    model = MonoPP(cfg)
    batch = collate([scene_sample(0), scene_sample(1)])
    out = model(batch, StageConfig(mono=0.0, homo=1.0))
    out.loss.backward()
    head = model.pose_net.decoder[-1]
    grad = head.weight.grad.flatten(1).abs().sum(1) + head.bias.grad.abs()
    return float(grad[:3].sum()), float(grad[3:].sum())


def test_translation_mode_leaves_the_rotation_to_the_other_terms():
    rotation, translation = _pose_head_grads("translation")
    assert rotation == 0.0 and translation > 0
    rotation_full, translation_full = _pose_head_grads("full")
    assert rotation_full > 0
    assert translation_full == pytest.approx(translation, rel=1e-5)


def _stage_grads(loss_mode: str, stage_mode: str) -> tuple[float, float]:
    cfg = load_config(
        [TINY],
        ["model.num_scales=1", "loss.flat.prior_fallback=1", f"loss.homo_pose_grad={loss_mode}"],
    )
    torch.manual_seed(0)
    model = MonoPP(cfg)
    batch = collate([scene_sample(0), scene_sample(1)])
    model(batch, StageConfig(mono=0.0, homo=1.0, homo_pose_grad=stage_mode)).loss.backward()
    head = model.pose_net.decoder[-1]
    grad = head.weight.grad.flatten(1).abs().sum(1) + head.bias.grad.abs()
    return float(grad[:3].sum()), float(grad[3:].sum())


def test_a_stage_overrides_the_loss_setting():
    # the stage's own setting wins over loss.homo_pose_grad, both ways; "default" defers
    assert _stage_grads("full", "translation")[0] == 0.0
    assert _stage_grads("translation", "full")[0] > 0
    assert _stage_grads("translation", "default")[0] == 0.0
    assert _stage_grads("full", "default")[0] > 0
    assert _stage_grads("full", "translation")[1] == pytest.approx(
        _stage_grads("translation", "default")[1], rel=1e-5
    )


def test_the_stage_setting_is_checked():
    with pytest.raises(Exception, match="homo_pose_grad"):
        load_config([TINY], ["schedule.homography.homo_pose_grad=rotation"])
