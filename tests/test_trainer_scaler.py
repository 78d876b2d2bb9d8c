"""The gradient-scaler path of train_step (fp16 on CUDA), exercised with a CPU GradScaler."""

from pathlib import Path

import pytest
import torch
from synthetic_samples import SceneSamples

from monopp.batch import collate
from monopp.config import load_config
from monopp.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "synthetic_tiny.yaml")


def test_a_non_finite_forward_with_the_scaler_skips_without_update_and_training_goes_on():
    cfg = load_config([TINY], ["model.num_scales=1", "train.val_every_epochs=0"])
    data = SceneSamples(n=2)
    trainer = Trainer(cfg, data)
    # the scaler fp16 uses on CUDA, here on the CPU: the same unscale_/step/update protocol
    trainer.scaler = torch.amp.GradScaler("cpu", init_scale=2.0**8, enabled=True)
    bad = collate([data[0], data[1]])
    bad.target[0, :, :4, :4] = float("nan")
    with pytest.warns(RuntimeWarning, match="step skipped"):
        result = trainer.train_step(bad)  # before the fix: update() without unscale_ raised
    assert result.skipped and trainer.step == 0
    assert trainer.scaler.get_scale() == 2.0**8  # a skipped forward is not an overflow
    good = trainer.train_step(collate([data[0], data[1]]))
    assert not good.skipped and trainer.step == 1 and trainer.nonfinite_in_a_row == 0
