"""train.memory_format and train.precision auto: channels-last networks train the same model
as contiguous ones; auto picks bf16 only where the CPU computes it natively."""

from pathlib import Path

import pytest
import torch
from synthetic_samples import SceneSamples

import monopp.trainer as trainer_module
from monopp.batch import collate
from monopp.config import ConfigError, load_config
from monopp.trainer import Trainer, resolve_precision

REPO = Path(__file__).resolve().parents[1]


def config(*overrides):
    return load_config(
        [str(REPO / "configs" / "synthetic_tiny.yaml")],
        ["model.num_scales=1", "train.val_every_epochs=0", *overrides],
    )


def test_auto_is_contiguous_in_fp32_and_channels_last_is_honoured(tmp_path):
    auto = Trainer(config(), SceneSamples(n=2), run_dir=tmp_path / "a")
    assert auto.precision == "fp32" and not auto.channels_last
    conv = auto.model.mono_encoder.stem[0].weight
    assert conv.is_contiguous()
    cl = Trainer(
        config("train.memory_format=channels_last"), SceneSamples(n=2), run_dir=tmp_path / "b"
    )
    assert cl.channels_last
    weight = cl.model.mono_encoder.stem[0].weight
    assert weight.is_contiguous(memory_format=torch.channels_last) and not weight.is_contiguous()
    with pytest.raises(ConfigError, match="train.memory_format"):
        config("train.memory_format=nhwc")


@pytest.mark.parametrize("stage_epoch", [0, 2])
def test_a_channels_last_step_matches_the_contiguous_one(tmp_path, stage_epoch):
    samples = SceneSamples(n=2)
    batch = collate([samples[0], samples[1]])
    runs, start = {}, None
    for fmt in ("contiguous", "channels_last"):
        trainer = Trainer(config(f"train.memory_format={fmt}"), samples, run_dir=tmp_path / fmt)
        trainer.epoch = stage_epoch
        if start is None:
            start = {k: v.detach().clone() for k, v in trainer.model.state_dict().items()}
        else:
            trainer.model.load_state_dict(start)
        result = trainer.train_step(batch)
        runs[fmt] = (result, {k: v.detach().clone() for k, v in trainer.model.state_dict().items()})
    (a, pa), (b, pb) = runs["contiguous"], runs["channels_last"]
    assert not a.skipped and not b.skipped
    assert b.loss == pytest.approx(a.loss, rel=1e-3)  # thresholded masks may flip a pixel
    for name in a.terms:
        assert b.terms[name] == pytest.approx(a.terms[name], rel=1e-3, abs=1e-6), name
    # one Adam step from the same start: the same update up to float rounding (Adam's first
    # step is ~lr x sign(gradient), so single near-zero gradients may flip: compare the whole)
    keys = [k for k in pa if pa[k].is_floating_point()]
    da = torch.cat([(pa[k] - start[k]).flatten() for k in keys])
    db = torch.cat([(pb[k] - start[k]).flatten() for k in keys])
    assert da.norm() > 0
    assert torch.nn.functional.cosine_similarity(da, db, dim=0) > 0.999


@pytest.mark.parametrize("native", [True, False])
def test_precision_auto_is_bf16_only_where_the_cpu_computes_it(tmp_path, monkeypatch, native):
    # the hardware probe decides; on a CPU without bf16 units auto must stay float32
    monkeypatch.setattr(trainer_module, "cpu_has_bf16", lambda: native)
    trainer = Trainer(config("train.precision=auto"), SceneSamples(n=2), run_dir=tmp_path)
    assert trainer.precision == ("bf16" if native else "fp32")
    assert trainer.channels_last == native  # memory_format auto follows the precision
    with trainer._autocast():
        y = trainer.model.mono_encoder.stem[0](torch.rand(1, 3, 32, 64))
    assert y.dtype == (torch.bfloat16 if native else torch.float32)
    # an explicit precision is never changed by the probe
    assert resolve_precision("fp32", torch.device("cpu")) == "fp32"
    assert resolve_precision("bf16", torch.device("cpu")) == "bf16"
    with pytest.raises(ConfigError, match="train.precision"):
        config("train.precision=half")


def _auto_precision_in_fresh_process(env_changes):
    import os
    import subprocess
    import sys

    env = {**os.environ, **env_changes}
    code = (
        "import torch; from monopp.trainer import resolve_precision; "
        "print(resolve_precision('auto', torch.device('cpu')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True,
        timeout=120,
    )
    return out.stdout.strip().splitlines()[-1]


@pytest.mark.slow  # ~11 s: two fresh interpreters; the default suite is at its 10 minutes
def test_precision_auto_follows_onednn_s_isa_cap():
    # ONEDNN_MAX_CPU_ISA=AVX2 (with ATEN_CPU_CAPABILITY=avx2) runs an AVX-512 CPU's kernels
    # as an AVX2-only CPU's, README "The AVX2 code path on an AVX-512 CPU": auto must then
    # train in float32, as it does on such a CPU, not in bf16 that oneDNN would emulate
    if not trainer_module.cpu_has_bf16():
        pytest.skip("this CPU has no native bf16: auto is float32 with or without the cap")
    assert _auto_precision_in_fresh_process({}) == "bf16"
    capped = {"ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2"}
    assert _auto_precision_in_fresh_process(capped) == "fp32"
