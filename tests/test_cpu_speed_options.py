"""model.stack_sources and train.conv_weight_grad: the same training, fewer or cheaper kernels.

- ``model.stack_sources``: the pose net and the training teacher's warping encoder run once
  over all source offsets stacked along the batch. In eval mode (BatchNorm on its running
  statistics) every sample is independent, so the poses, the flows and every loss term equal
  the per-offset passes; in train mode BatchNorm normalises over both offsets' pairs.
- ``train.conv_weight_grad = gemm``: the trainer's convolutions compute the weight gradient of
  tiny outputs as one matrix product; one training step moves the weights as the default does
  up to float32 round-off.
"""

import pytest
import torch
from conftest import TINY_CONFIG
from synthetic_samples import SceneSamples

from monopp.batch import collate
from monopp.config import load_config
from monopp.method import MonoPP
from monopp.networks import GemmGradConv2d, PoseNet
from monopp.trainer import Trainer

BASE = ["model.num_scales=1", "loss.min_translation=0", "loss.flat.prior_fallback=0.3"]


def test_stacked_poses_equal_the_per_offset_passes_in_eval_mode():
    torch.manual_seed(0)
    net = PoseNet(18, translation_scale=1.0).eval()
    target = torch.rand(2, 3, 64, 96)
    sources = {-1: torch.rand(2, 3, 64, 96), 1: torch.rand(2, 3, 64, 96)}
    with torch.no_grad():
        stacked = net.forward_stacked(target, sources, road_copy=True)
        for o, src in sources.items():
            T, T_road = net(target, src, o, road_copy=True)
            assert torch.allclose(stacked[o][0], T, atol=1e-6)
            assert torch.allclose(stacked[o][1], T_road, atol=1e-6)
        plain = net.forward_stacked(target, sources)
        assert torch.allclose(plain[1], stacked[1][0], atol=1e-6)
    # a before-target source is the inverse of the motion of the pair (source, target)
    assert not torch.allclose(stacked[-1][0], stacked[1][0])


def test_stacked_poses_refuse_offset_zero():
    net = PoseNet(18)
    with pytest.raises(ValueError, match="non-zero"):
        net.forward_stacked(torch.rand(1, 3, 64, 64), {0: torch.rand(1, 3, 64, 64)})


def _model(stack: bool, extra=()) -> tuple[MonoPP, object]:
    cfg = load_config([TINY_CONFIG], [*BASE, f"model.stack_sources={str(stack).lower()}", *extra])
    torch.manual_seed(0)
    model = MonoPP(cfg)
    with torch.no_grad():  # the flow head starts at zero: give it weights that pass gradients
        for p in model.flowscale.parameters():
            if not p.any():
                p.normal_(0.0, 0.01)
    return model, cfg


def test_stacked_step_equals_the_per_offset_step_in_eval_mode():
    per_offset, cfg = _model(False)
    stacked, _ = _model(True)
    stacked.load_state_dict(per_offset.state_dict())
    samples = SceneSamples(n=2)
    batch = collate([samples[0], samples[1]])
    assert len(batch.offsets) == 2
    with torch.no_grad():
        a = per_offset.eval()(batch, cfg.schedule.homography)
        b = stacked.eval()(batch, cfg.schedule.homography)
    assert a.terms["res"].item() > 0 and a.terms["homo"].item() > 0
    for name, value in a.terms.items():
        assert torch.allclose(value, b.terms[name], rtol=1e-4, atol=1e-6), name


def test_stacked_training_step_trains_pose_and_teacher():
    model, cfg = _model(True)
    samples = SceneSamples(n=2)
    out = model.train()(collate([samples[0], samples[1]]), cfg.schedule.homography)
    out.loss.backward()
    for net in (model.pose_net, model.warp_encoder, model.flowscale, model.mono_encoder):
        assert sum(float(p.grad.norm()) for p in net.parameters() if p.grad is not None) > 0


def test_gemm_weight_gradient_steps_like_the_default():
    samples = SceneSamples(n=2)
    batch = collate([samples[0], samples[1]])
    params = {}
    for mode in ("native", "gemm"):
        cfg = load_config([TINY_CONFIG], [*BASE, f"train.conv_weight_grad={mode}"])
        torch.manual_seed(0)
        trainer = Trainer(cfg, samples)
        convs = [m for m in trainer.model.modules() if isinstance(m, torch.nn.Conv2d)]
        assert any(type(m) is GemmGradConv2d for m in convs) == (mode == "gemm")
        engaged: list[bool] = []

        def record(mod, args, engaged=engaged):
            engaged.append(type(mod) is GemmGradConv2d and mod._gemm_applies(args[0]))

        for m in convs:
            m.register_forward_pre_hook(record)
        before = {k: v.detach().clone() for k, v in trainer.model.named_parameters()}
        trainer.train_step(batch)
        assert any(engaged) == (mode == "gemm")  # the last stage's tiny maps take the path
        params[mode] = {k: (v.detach() - before[k]) for k, v in trainer.model.named_parameters()}
    moved = 0
    for k, step in params["native"].items():
        other = params["gemm"][k]
        # Adam's first step is lr * sign(g) wherever |g| >> eps: equal steps, not close ones
        assert torch.allclose(step, other, rtol=1e-3, atol=1e-7), k
        moved += int(step.abs().max() > 0)
    assert moved > 100
