"""How MonoPP's step assembles its loss, on the real networks and a rendered batch.

* loss = sum(weight x term) in every stage, with the stage's own weights (distinct values, so
  a weight applied to the wrong term shows);
* M_static masks L_mono: with SSIM off each pixel's error depends on its own depth only, so
  the gradient of L_mono with respect to the disparity is exactly 0 at a pixel that does not
  count, and a pixel outside M_static (with a teacher depth) does not count;
* the flow smoothness is on while the teacher trains and off once it is frozen;
* loss.automask, loss.certainty_mask and loss.consist_static_mask do what they say, checked
  against the public loss functions on the step's own maps.

The model is untrained, with two initialisations that give the terms something to measure:
the pose net's translation output starts at 1 m forward per frame (its bias), and the
teacher's flow heads get small random weights (they start at 0, a constant flow).
"""

import copy
import dataclasses

import pytest
import torch
from conftest import TINY_CONFIG
from synthetic_samples import scene_sample

from monopp.batch import collate
from monopp.config import load_config
from monopp.geometry import warp_with_depth
from monopp.geometry.pose import axis_angle_to_matrix
from monopp.losses import (
    automask,
    consistency_loss,
    masked_mean,
    photometric_error,
    pose_prior_loss,
)
from monopp.method import TERM_NAMES, MonoPP

WEIGHTS = [
    "schedule.warmup.mono=0.9", "schedule.warmup.res=0.7", "schedule.warmup.pp=0.3",
    "schedule.homography.mono=1.1", "schedule.homography.res=0.6",
    "schedule.homography.pp=0.4", "schedule.homography.homo=2.5",
    "schedule.distill.mono=0.8", "schedule.distill.homo=1.7", "schedule.distill.consist=0.45",
    "schedule.warmup.prior=0.35", "schedule.distill.prior=0.15",
    "loss.disp_smoothness=0.01", "loss.flow_smoothness=0.02",
]  # fmt: skip


def config(*overrides):
    return load_config(
        [TINY_CONFIG],
        [
            "model.num_scales=1",
            "model.initial_depth=10.0",
            "loss.flat.prior_fallback=0.3",  # a road for L_homo while the depth is a wall
            *WEIGHTS,
            *overrides,
        ],
    )


@pytest.fixture(scope="module")
def base():
    cfg = config()
    torch.manual_seed(0)
    model = MonoPP(cfg)
    with torch.no_grad():
        model.pose_net.decoder[-1].bias[5] = -1.0 / model.pose_net.translation_scale  # 1 m
        for head in model.flowscale.decoder.heads.values():
            head.weight.normal_(0.0, 0.02)
    return model


@pytest.fixture(scope="module")
def batch():
    # a two-view prior of a 1.7 deg turn straight ahead for every pair (none for one pair)
    prior = torch.eye(4).repeat(2, 1, 1)
    prior[:, :3, :3] = axis_angle_to_matrix(torch.tensor([[0.0, 0.03, 0.0]] * 2))
    prior[:, 2, 3] = -1.0
    missing = prior.clone()
    missing[1] = float("nan")
    return dataclasses.replace(
        collate([scene_sample(0), scene_sample(1)]), pose_prior={-1: missing, 1: prior}
    )


def stage(model, name, **changes):
    return dataclasses.replace(dict(model.cfg.schedule.stages)[name], **changes)


def run(base, batch, name, *overrides, frozen=None, teacher_depth=True, **stage_changes):
    """One training-mode forward of a fresh copy of ``base`` with ``overrides`` applied."""
    model = copy.deepcopy(base)
    model.cfg = config(*overrides)
    st = stage(model, name, **stage_changes)
    if frozen if frozen is not None else not st.train_teacher:
        model.freeze_teacher()
    model.train()
    return model(batch, st, teacher_depth=teacher_depth), model


@pytest.mark.parametrize("name", ["warmup", "homography", "distill"])
def test_loss_is_the_weighted_sum_of_the_terms(base, batch, name):
    out, model = run(base, batch, name, teacher_depth=False)
    st, loss_cfg = stage(model, name), model.cfg.loss
    expected = {"mono": st.mono, "res": st.res, "pp": st.pp, "homo": st.homo,
                "consist": st.consist, "smooth_disp": loss_cfg.disp_smoothness,
                "smooth_flow": loss_cfg.flow_smoothness if st.train_teacher else 0.0,
                "prior": st.prior}  # fmt: skip
    assert out.weights == expected
    total = sum(expected[k] * float(out.terms[k].detach()) for k in TERM_NAMES)
    assert float(out.loss.detach()) == pytest.approx(total, rel=1e-6)
    for k in TERM_NAMES:  # every weighted term is measured, so every weight is tested
        assert (float(out.terms[k].detach()) > 0) == (expected[k] > 0), (k, out.terms[k])
    # The gradient of the loss is that of the weighted sum (nothing detached or added).
    params = [p for p in model.parameters() if p.requires_grad]
    grads = torch.autograd.grad(out.loss, params, retain_graph=True, allow_unused=True)
    terms = sum(expected[k] * out.terms[k] for k in TERM_NAMES if expected[k] > 0)
    again = torch.autograd.grad(terms, params, allow_unused=True)
    for g, h in zip(grads, again, strict=True):
        assert (g is None) == (h is None)
        if g is not None:
            assert torch.allclose(g, h, rtol=1e-5, atol=1e-10)


def test_the_pose_prior_reads_the_poses_of_l_mono(base, batch):
    out, _ = run(base, batch, "warmup", teacher_depth=False)
    expected = pose_prior_loss(out.poses, batch.pose_prior)
    assert float(out.terms["prior"].detach()) == pytest.approx(float(expected.detach()), rel=1e-6)
    # its gradient reaches the pose net, and only the pose net
    model_out, model = run(base, batch, "warmup", teacher_depth=False)
    grads = torch.autograd.grad(model_out.terms["prior"], list(model.parameters()),
                                allow_unused=True)  # fmt: skip
    named = dict(zip([n for n, _ in model.named_parameters()], grads, strict=True))
    reached = {n.split(".")[0] for n, g in named.items() if g is not None and g.abs().sum() > 0}
    assert reached == {"pose_net"}
    # a weight without estimates is refused by name, not silently a zero term
    bare = dataclasses.replace(batch, pose_prior=None)
    with pytest.raises(ValueError, match="prior weight"):
        run(base, bare, "warmup", teacher_depth=False)


def test_flow_smoothness_is_on_while_the_teacher_trains_and_off_once_frozen(base, batch):
    distill = {"train_teacher": True}  # stage 3's weights, but a teacher that still trains
    training, _ = run(base, batch, "distill", frozen=False, teacher_depth=False, **distill)
    assert training.weights["smooth_flow"] == 0.02 and training.terms["smooth_flow"] > 0
    frozen, _ = run(base, batch, "distill", teacher_depth=False)
    assert frozen.weights["smooth_flow"] == 0 and frozen.terms["smooth_flow"] == 0
    # and with L_res / L_pp on, a frozen teacher's flow is still not smoothed
    both, _ = run(base, batch, "warmup", frozen=True, teacher_depth=False)
    assert both.terms["res"] > 0 and both.weights["smooth_flow"] == 0
    assert both.terms["smooth_flow"] == 0


def _mono_gradient(out):
    (grad,) = torch.autograd.grad(out.terms["mono"], out.disp, retain_graph=True)
    return grad


def test_static_mask_removes_the_dynamic_pixels_from_l_mono(base, batch):
    out, _ = run(base, batch, "distill", "loss.ssim_alpha=0")
    keep = out.maps["auto_mask"]  # what L_mono averaged over (M_auto and M_static)
    static, teacher = out.maps["static_mask"], out.maps["teacher_depth"]
    excluded = ~static & (teacher > 0)  # the teacher calls these dynamic
    assert excluded.float().mean() > 0.05 and static.float().mean() > 0.05
    assert not (keep & excluded).any()
    grad = _mono_gradient(out)
    assert torch.all(grad[~keep] == 0)  # a pixel outside the mask contributes nothing
    assert (grad[keep] != 0).float().mean() > 0.9
    # Without M_static the same pixels count where M_auto keeps them.
    plain, _ = run(base, batch, "distill", "loss.ssim_alpha=0", static_mask=False)
    assert torch.equal(plain.maps["static_mask"], static)  # the same teacher
    back = plain.maps["auto_mask"] & excluded
    assert back.float().mean() > 0.02
    assert (_mono_gradient(plain)[back] != 0).float().mean() > 0.9
    # and where the teacher has no depth, M_static cannot drop a pixel
    no_teacher = teacher <= 0
    assert torch.equal(keep & no_teacher, plain.maps["auto_mask"] & no_teacher)


def _reprojection(out, batch):
    """Per source: pe of the source warped with the step's depth and pose (alpha 0.85)."""
    K, depth = batch.intrinsics.K, out.depth.detach()
    with torch.no_grad():
        return [
            photometric_error(
                warp_with_depth(batch.sources[o], depth, out.poses[o].detach(), K)[0],
                batch.target,
            )
            for o in batch.offsets
        ]


def test_automask_switch_and_the_minimum_over_sources(base, batch):
    identity = [photometric_error(batch.sources[o], batch.target) for o in batch.offsets]
    for on in (True, False):
        out, _ = run(base, batch, "warmup", f"loss.automask={str(on).lower()}")
        errors = _reprojection(out, batch)
        best = torch.cat(errors, 1).amin(1, keepdim=True)
        mask = automask(errors, identity) if on else torch.ones_like(best, dtype=torch.bool)
        assert torch.equal(out.maps["auto_mask"], mask)
        assert 0.2 < mask.float().mean() < 0.9 if on else mask.all()
        value = float(out.terms["mono"].detach())
        assert value == pytest.approx(float(masked_mean(best, mask)), rel=1e-5)
        mean = torch.cat(errors, 1).mean(1, keepdim=True)  # a mean over sources is not it
        assert abs(float(masked_mean(mean, mask)) - value) > 0.05 * value


def test_certainty_mask_switch_widens_the_teacher_depth_and_changes_only_l_pp(base, batch):
    on, _ = run(base, batch, "warmup")
    off, _ = run(base, batch, "warmup", "loss.certainty_mask=false")
    pp_on, pp_off = float(on.terms["pp"].detach()), float(off.terms["pp"].detach())
    assert pp_off > 0 and abs(pp_on - pp_off) > 1e-4
    for k in TERM_NAMES:
        if k != "pp":
            assert torch.equal(on.terms[k], off.terms[k]), k
    # M_static and L_consist read the teacher depth of certain pixels only: without M_cert
    # every valid pixel has one, a strict superset here (the untrained flow is uncertain
    # near the epipole).
    with_cert, without = on.maps["teacher_depth"] > 0, off.maps["teacher_depth"] > 0
    assert not (with_cert & ~without).any()
    assert without.sum() > with_cert.sum() + 100
    # the map of the first pair: certain pixels are a strict subset of the valid ones
    assert on.maps["cert_mask"].any() and not on.maps["cert_mask"].all()


def test_consist_static_mask_switch(base, batch):
    for on in (True, False):
        out, _ = run(base, batch, "distill", f"loss.consist_static_mask={str(on).lower()}")
        teacher = out.maps["teacher_depth"]
        mask = out.maps["static_mask"] if on else teacher > 0
        expected = consistency_loss(out.depth.detach(), teacher, mask)
        assert float(out.terms["consist"].detach()) == pytest.approx(float(expected), rel=1e-6)
        other = teacher > 0 if on else out.maps["static_mask"]
        wrong = float(consistency_loss(out.depth.detach(), teacher, other))
        assert abs(wrong - float(expected)) > 0.05 * float(expected)
