"""model.teacher_mono_grad: whether the teacher's losses train the mono encoder it shares."""

from pathlib import Path

import pytest
import torch
from synthetic_samples import SceneSamples

from monopp.batch import collate
from monopp.config import load_config
from monopp.method import MonoPP

TINY = str(Path(__file__).resolve().parents[1] / "configs" / "synthetic_tiny.yaml")


@pytest.mark.parametrize("shared", [True, False])
def test_the_teacher_terms_reach_the_mono_encoder_only_when_shared(shared):
    torch.manual_seed(0)
    cfg = load_config(
        [TINY],
        ["model.num_scales=1", "loss.min_translation=0", f"model.teacher_mono_grad={shared}"],
    )
    model = MonoPP(cfg).train()
    with torch.no_grad():  # the flow head starts at zero: give it weights that pass gradients
        for p in model.flowscale.parameters():
            if not p.any():
                p.normal_(0.0, 0.01)
    samples = SceneSamples(n=2)
    batch = collate([samples[0], samples[1]])
    out = model(batch, cfg.schedule.homography)
    teacher_terms = out.terms["res"] + out.terms["pp"]
    assert teacher_terms.item() > 0
    teacher_terms.backward()
    mono = [p.grad for p in model.mono_encoder.parameters() if p.grad is not None]
    warp = [p.grad for p in model.warp_encoder.parameters() if p.grad is not None]
    mono_norm = sum(float(g.norm()) for g in mono)
    assert sum(float(g.norm()) for g in warp) > 0  # the teacher's own networks always train
    if shared:
        assert mono_norm > 0
    else:
        assert mono_norm == 0.0
