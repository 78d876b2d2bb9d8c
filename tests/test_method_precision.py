"""MonoPP's step under CPU autocast: the networks run in half precision, nothing else does.

With the networks' outputs fixed (recorded once, rounded to the half dtype as autocast would
leave them, then replayed), the step's geometry, warps, masks, terms and gradients under
bf16/fp16 autocast must equal the step without autocast: everything after the networks runs
in float32, and the networks themselves are called under the caller's autocast. (Recording
under real CPU autocast would take 11 s a step on the 2-core test machine.)
"""

import dataclasses

import pytest
import torch
from synthetic_samples import scene_sample
from test_method import config, model_with_motion

from monopp.batch import collate
from monopp.method import TERM_NAMES

NETWORKS = (
    "pose_net",
    "mono_encoder",
    "depth_decoder",
    "warp_encoder",
    "flowscale",
    "frozen_mono_encoder",
)


@pytest.fixture(scope="module")
def batch():
    return collate([scene_sample(0), scene_sample(1)])


def _leaf(x, dtype):
    if isinstance(x, torch.Tensor) and x.is_floating_point():
        return x.detach().to(dtype).requires_grad_(True)
    if isinstance(x, list):
        return [_leaf(v, dtype) for v in x]
    return x


def _leaves(x):
    if isinstance(x, torch.Tensor):
        return [x] if x.requires_grad else []
    return [t for v in x or [] for t in _leaves(v)]


def _networks(model):
    return [(n, getattr(model, n)) for n in NETWORKS if getattr(model, n, None) is not None]


def _record(model, batch, stage, dtype):
    """The networks' outputs of one step in ``dtype``, as leaves (fixed from now on)."""
    outputs = {name: [] for name, _ in _networks(model)}
    hooks = [
        net.register_forward_hook(
            lambda m, args, out, name=name: outputs[name].append(_leaf(out, dtype))
        )
        for name, net in _networks(model)
    ]
    try:
        with torch.no_grad():
            model(batch, stage)
    finally:
        for h in hooks:
            h.remove()
    return outputs


def _replay(model, batch, stage, outputs, autocast):
    """One step whose networks return the recorded outputs (they are not run).

    Returns the step's output, the gradients of the recorded outputs and the autocast dtype
    each network call saw (None: autocast off).
    """
    queues = {name: list(outs) for name, outs in outputs.items()}
    seen = []

    def fake(name):
        def forward(*args):
            on = torch.is_autocast_enabled("cpu")
            seen.append(torch.get_autocast_dtype("cpu") if on else None)
            return queues[name].pop(0)

        return forward

    for name, net in _networks(model):
        net.forward = fake(name)
    leaves = [t for outs in outputs.values() for t in _leaves(outs)]
    for t in leaves:
        t.grad = None
    try:
        with torch.autocast("cpu", dtype=autocast, enabled=autocast is not None):
            out = model(batch, stage)
    finally:
        for _, net in _networks(model):
            del net.forward
    assert all(not q for q in queues.values()), "every recorded output was used"
    out.loss.backward()
    return out, [None if t.grad is None else t.grad.clone() for t in leaves], seen


def _check(model, batch, stage, dtype):
    model.train()
    outputs = _record(model, batch, stage, dtype)
    assert outputs["depth_decoder"][0][0].dtype == dtype
    half, half_grads, half_seen = _replay(model, batch, stage, outputs, dtype)
    full, full_grads, full_seen = _replay(model, batch, stage, outputs, None)
    # the networks ran under the caller's autocast, and only they
    assert half_seen and set(half_seen) == {dtype} and set(full_seen) == {None}
    for name in TERM_NAMES:
        a, b = half.terms[name].detach(), full.terms[name].detach()
        assert a.dtype == torch.float32, name
        assert abs(float(a) - float(b)) <= 1e-5 * abs(float(b)), (name, float(a), float(b))
    assert half.depth.dtype == torch.float32 and torch.equal(half.depth, full.depth)
    for name, m in full.maps.items():
        assert half.maps[name].dtype == m.dtype and torch.equal(half.maps[name], m), name
    for k in half.poses:
        assert half.poses[k].dtype == torch.float32
    assert len(half_grads) == len(full_grads) > 0
    for a, b in zip(half_grads, full_grads, strict=True):
        assert (a is None) == (b is None)
        if a is not None:
            torch.testing.assert_close(a.float(), b.float(), rtol=1e-5, atol=1e-8)
    return full


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_stage2_geometry_and_terms_are_float32_under_autocast(batch, dtype):
    model = model_with_motion(config())
    stage = model.cfg.schedule.homography
    full = _check(model, batch, stage, dtype)
    for name in ("mono", "res", "pp", "homo"):
        assert float(full.terms[name].detach()) > 0, name  # every geometry path ran


def test_stage3_frozen_teacher_under_bf16_autocast(batch):
    model = model_with_motion(config())
    model.freeze_teacher()
    stage = dataclasses.replace(model.cfg.schedule.distill, res=0.0, pp=0.0)
    full = _check(model, batch, stage, torch.bfloat16)
    assert float(full.terms["consist"].detach()) > 0 and full.maps["static_mask"].any()
