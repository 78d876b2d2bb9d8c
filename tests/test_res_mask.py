"""loss.res_mask: L_res over the pixels where the flow is defined, or only where it is a depth.

A flow head pushed below the road everywhere (the first steps of a from-scratch run can do
that: README "The teacher and the distillation, measured") implies no valid D_pp anywhere.
Under "depth" L_res then reads no pixel and gives the head no gradient, so it never comes
back; under "flow" (the paper's L_res over every pixel) the photometric error still acts.
"""

import math
from pathlib import Path

import pytest
import torch
from synthetic_samples import SceneSamples

from monopp.batch import collate
from monopp.config import ConfigError, load_config
from monopp.method import MonoPP

TINY = str(Path(__file__).resolve().parents[1] / "configs" / "synthetic_tiny.yaml")


def model_and_batch(res_mask: str, sigmoid: float):
    torch.manual_seed(0)
    cfg = load_config(
        [TINY], ["model.num_scales=1", "loss.min_translation=0", f"loss.res_mask={res_mask}"]
    )
    model = MonoPP(cfg).train()
    with torch.no_grad():  # a constant flow: m = (W / 640) (-100 + 200 s) pixels everywhere
        for head in model.flowscale.decoder.heads.values():
            head.bias.fill_(math.log(sigmoid / (1.0 - sigmoid)))
    samples = SceneSamples(n=2)
    return cfg, model, collate([samples[0], samples[1]])


def res_and_bias_grad(res_mask: str, sigmoid: float) -> tuple[float, float, float]:
    cfg, model, batch = model_and_batch(res_mask, sigmoid)
    out = model(batch, cfg.schedule.homography, teacher_depth=True)
    coverage = float((out.maps["teacher_depth"] > 0).float().mean())
    out.terms["res"].backward()
    bias = next(iter(model.flowscale.decoder.heads.values())).bias
    grad = 0.0 if bias.grad is None else float(bias.grad.sum())
    return float(out.terms["res"].detach()), grad, coverage


def test_below_the_road_only_the_flow_mask_keeps_l_res():
    # s = 0.1: m = -80 px at 640 px width, far below the road: no pixel has a D_pp
    res_d, grad_d, cov_d = res_and_bias_grad("depth", 0.1)
    res_f, grad_f, cov_f = res_and_bias_grad("flow", 0.1)
    assert cov_d == 0.0 and cov_f == 0.0  # the same flow, the same (empty) teacher depth
    assert res_d == 0.0 and grad_d == 0.0  # nothing pulls the head back
    assert res_f > 0.05  # a real photometric error on the rendered scene
    assert grad_f < 0.0  # gradient descent raises the flow towards the road


@pytest.mark.parametrize("sigmoid", [0.1, 0.5, 0.7])
def test_the_flow_mask_reads_every_pixel_the_depth_mask_reads(sigmoid):
    # below the road (0.1), on it (0.5), above it (0.7): the D_pp-valid pixels are a subset of
    # the flow-defined ones, which are every pixel of a moving pair away from the epipole
    cfg, model, batch = model_and_batch("flow", sigmoid)
    seen = []
    teacher = model._teacher
    model._teacher = lambda *a, **k: seen.append(teacher(*a, **k)) or seen[-1]
    with torch.no_grad():
        model(batch, cfg.schedule.homography)
    for pair in seen[0][0].values():
        assert not (pair.valid & ~pair.flow_valid).any()
        assert float(pair.flow_valid.float().mean()) > 0.99
        if sigmoid == 0.1:
            assert not pair.valid.any()
        else:
            assert pair.valid.any()


def test_an_unknown_res_mask_is_refused_by_name():
    with pytest.raises(ConfigError, match="loss.res_mask"):
        load_config([TINY], ["loss.res_mask=all"])
