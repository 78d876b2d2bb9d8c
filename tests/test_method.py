"""MonoPP's step skips teacher geometry no term reads, and every term stays the same.

The frozen teacher of stage 3 needs u_res, gamma, D_pp and M_cert at full resolution only
(M_static and L_consist); scales 1-3 keep their flow maps for the flow smoothness term.
Each test runs the same model on the same batch with the skip on and off and compares every
term, the loss and the gradients to 1e-6.
"""

import dataclasses

import pytest
import torch
from conftest import TINY_CONFIG
from synthetic_samples import scene_sample
from torch import nn

import monopp.method as method
from monopp.batch import collate
from monopp.config import load_config
from monopp.geometry import make_pose
from monopp.method import TERM_NAMES, MonoPP


class Forward(nn.Module):
    """Stands in for the pose net: every source 1 m along the optical axis (gain learnt)."""

    def __init__(self):
        super().__init__()
        self.gain = nn.Parameter(torch.ones(()))

    def forward(self, target, source, offset):
        B = target.shape[0]
        t = self.gain * torch.tensor([[0.0, 0.0, -float(offset)]]).expand(B, 3)
        return make_pose(torch.eye(3).expand(B, 3, 3), t)


def model_with_motion(cfg):
    """An untrained MonoPP moving 1 m per frame, whose teacher predicts a varied flow."""
    torch.manual_seed(0)
    model = MonoPP(cfg)
    model.pose_net = Forward()
    with torch.no_grad():  # the flow heads start at 0 (m = 0 everywhere): give them a spread
        for head in model.flowscale.decoder.heads.values():
            head.weight.normal_(0.0, 0.02)
    return model


def config(*overrides):
    return load_config(
        [TINY_CONFIG],
        [
            "model.num_scales=4",
            "model.initial_depth=10.0",
            "loss.flat.prior_fallback=0.3",
            *overrides,
        ],
    )


@pytest.fixture(scope="module")
def batch():
    return collate([scene_sample(0), scene_sample(1)])


def run(model, batch, stage, skip):
    model.skip_unused_teacher_geometry = skip
    model.train()
    model.zero_grad(set_to_none=True)
    out = model(batch, stage)
    out.loss.backward()
    grads = {k: p.grad.clone() for k, p in model.named_parameters() if p.grad is not None}
    return out, grads


def compare(model, batch, stage, monkeypatch):
    calls = {"on": 0, "off": 0}
    key = {"now": "on"}
    original = method.certainty_mask

    def counting(*args, **kwargs):
        calls[key["now"]] += 1
        return original(*args, **kwargs)

    monkeypatch.setattr(method, "certainty_mask", counting)
    fast, fast_grads = run(model, batch, stage, True)
    key["now"] = "off"
    full, full_grads = run(model, batch, stage, False)
    for name in TERM_NAMES:
        a, b = float(fast.terms[name].detach()), float(full.terms[name].detach())
        assert abs(a - b) <= 1e-6 * max(1.0, abs(b)), (name, a, b)
    assert abs(float(fast.loss.detach()) - float(full.loss.detach())) <= 1e-6 * max(
        1.0, abs(float(full.loss.detach()))
    )
    assert fast_grads.keys() == full_grads.keys()
    for name, g in full_grads.items():
        assert torch.allclose(fast_grads[name], g, rtol=1e-6, atol=1e-9), name
    for name in ("static_mask", "cert_mask", "gamma", "flat_mask"):
        if name in full.maps:
            assert torch.equal(fast.maps[name], full.maps[name]), name
    return fast, calls


@pytest.fixture(scope="module")
def frozen_model():
    model = model_with_motion(config())
    model.freeze_teacher()
    return model


def test_stage3_skips_scales_1_to_3_and_keeps_every_term(frozen_model, batch, monkeypatch):
    stage = frozen_model.cfg.schedule.distill
    out, calls = compare(frozen_model, batch, stage, monkeypatch)
    assert calls == {"on": 2, "off": 8}  # 2 sources: scale 0 only, against 4 scales
    for name in ("mono", "homo", "consist", "smooth_disp"):
        assert float(out.terms[name].detach()) != 0, name  # the comparison is not between zeros
    assert out.terms["res"] == 0 and out.terms["pp"] == 0
    # the frozen teacher's flow smoothness has weight 0: not computed, logged as 0
    assert out.weights["smooth_flow"] == 0 and out.terms["smooth_flow"] == 0
    assert out.maps["static_mask"].any()


def test_a_frozen_teacher_with_res_and_pp_keeps_every_scale(frozen_model, batch, monkeypatch):
    stage = dataclasses.replace(frozen_model.cfg.schedule.distill, res=1.0, pp=1.0)
    out, calls = compare(frozen_model, batch, stage, monkeypatch)
    assert calls == {"on": 8, "off": 8}
    assert float(out.terms["res"].detach()) != 0 and float(out.terms["pp"].detach()) != 0


def test_stage1_trains_the_teacher_at_every_scale(batch, monkeypatch):
    model = model_with_motion(config())
    out, calls = compare(model, batch, model.cfg.schedule.warmup, monkeypatch)
    assert calls == {"on": 8, "off": 8}
    assert float(out.terms["res"].detach()) != 0 and float(out.terms["pp"].detach()) != 0


def _homographies(model, batch):
    from monopp.geometry import homography

    with torch.no_grad():
        return {
            o: homography(
                batch.intrinsics.K,
                model.pose_net(batch.target_aug, batch.sources_aug[o], o),
                batch.normal,
                batch.camera_height,
            )
            for o in batch.offsets
        }


def _per_source_flow(model, batch, homographies):
    """The frozen teacher's flow computed the plain way: one pass per source."""
    from monopp.geometry import warp_with_homography

    W = batch.target.shape[-1]
    with torch.no_grad():
        mono = model.frozen_mono_encoder(batch.target_aug)
        return {
            o: model.flowscale(
                mono,
                model.warp_encoder(warp_with_homography(batch.sources_aug[o], homographies[o])[0]),
                W,
            )
            for o in batch.offsets
        }


def test_the_frozen_teacher_runs_all_sources_in_one_pass_with_the_same_flow(frozen_model, batch):
    homographies = _homographies(frozen_model, batch)
    stacked = frozen_model._teacher_flow(batch, None, homographies)
    plain = _per_source_flow(frozen_model, batch, homographies)
    assert stacked.keys() == plain.keys()
    for o in plain:
        for a, b in zip(stacked[o], plain[o], strict=True):
            assert a.shape == b.shape and a.dtype == torch.float32
            assert b.abs().max() > 0.1  # a real flow field, not zeros
            assert torch.allclose(a, b, rtol=1e-5, atol=1e-5), float((a - b).abs().max())


def test_a_bf16_frozen_teacher_stays_within_1_percent_of_fp32(frozen_model, batch):
    import copy

    fast = copy.deepcopy(frozen_model)
    fast.cfg = config("model.frozen_teacher_precision=bf16")
    homographies = _homographies(frozen_model, batch)
    ref = frozen_model._teacher_flow(batch, None, homographies)
    got = fast._teacher_flow(batch, None, homographies)
    for o in ref:
        a, b = got[o][0], ref[o][0]
        assert a.dtype == torch.float32
        big = b.abs() > 0.1 * b.abs().max()
        rel = ((a - b).abs()[big] / b.abs()[big]).median()
        assert 0 < rel <= 0.01, float(rel)  # it did run in bf16, and stayed within 1 %
    stage = frozen_model.cfg.schedule.distill
    frozen_model.eval(), fast.eval()
    with torch.no_grad():
        a, b = fast(batch, stage), frozen_model(batch, stage)
    agree = (a.maps["static_mask"] == b.maps["static_mask"]).float().mean()
    assert agree >= 0.98, float(agree)
    for name in ("mono", "consist"):
        x, y = float(a.terms[name]), float(b.terms[name])
        assert abs(x - y) <= 0.02 * abs(y), (name, x, y)


def test_validation_reports_the_photometric_fit_before_the_auto_mask(batch):
    """In eval mode maps["mono_all"] is every pixel's min(best warped, best unwarped) error:
    on the auto-mask's pixels the warped error L_mono averages, elsewhere the unwarped one."""
    from monopp.losses import photometric_error
    from monopp.trainer import SELECTION_STAGE

    model = model_with_motion(config("model.num_scales=1"))
    model.eval()
    with torch.no_grad():
        out = model(batch, SELECTION_STAGE, homo_on_prior=True)
    fit, keep = out.maps["mono_all"], out.maps["auto_mask"]
    assert fit.shape == keep.shape == batch.target[:, :1].shape
    assert 0.05 < keep.float().mean() < 0.95  # both kinds of pixel are in the case
    mono = float(out.terms["mono"])
    assert float(fit[keep].mean()) == pytest.approx(mono, rel=1e-6)
    identity = torch.stack(
        [photometric_error(s, batch.target, 0.85) for s in batch.sources.values()]
    ).amin(dim=0)
    assert torch.allclose(fit[~keep], identity[~keep], rtol=1e-6, atol=1e-7)
    assert torch.all(fit <= identity + 1e-7)
    model.train()  # the training forward does not compute it
    with torch.no_grad():
        assert "mono_all" not in model(batch, SELECTION_STAGE, homo_on_prior=True).maps
