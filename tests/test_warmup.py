"""The learning-rate warm-up (optim.warmup_steps): a linear ramp over the run's first steps.

Adam's first step moves every weight with a non-zero gradient by its group's rate (|m_hat /
sqrt(v_hat)| = 1 up to eps), so the first step under a warm-up of N steps must move a weight
by rate / N. Every later step's rate is read back from the optimiser; a resumed run must
continue the ramp where the checkpoint left it, and the road angles' factor stays on top.
"""

import pytest
import torch
from conftest import TINY_CONFIG
from synthetic_samples import SceneSamples

from monopp.batch import collate
from monopp.config import ConfigError, load_config
from monopp.trainer import Trainer

LR = 1e-4


def _trainer(warmup: int, *extra: str) -> Trainer:
    cfg = load_config([TINY_CONFIG], [
        "model.num_scales=1",
        f"optim.learning_rate={LR}",
        f"optim.warmup_steps={warmup}",
        "schedule.warmup.epochs=0",
        "schedule.homography.homo=1.0",
        "loss.flat.prior_fallback=0.3",  # an untrained student has no road: the trapezoid
        *extra,
    ])
    torch.manual_seed(0)
    return Trainer(cfg, SceneSamples(n=2))


def _step(trainer: Trainer) -> float:
    """One training step on the two samples; returns the rate it trained at."""
    data = trainer.train_set
    assert not trainer.train_step(collate([data[0], data[1]])).skipped
    return trainer.optimizer.param_groups[0]["lr"]


def test_the_first_adam_step_moves_a_weight_by_the_rate_over_the_warmup_steps():
    trainer = _trainer(4)
    weight = next(trainer.model.depth_decoder.parameters())
    before = weight.detach().clone()
    _step(trainer)
    g = weight.grad.abs().double()
    unit = g / (g + 1e-8)  # m_hat / (sqrt(v_hat) + eps) at step 1
    moved = (weight.detach() - before).abs().double()
    assert unit.max() > 0.99  # some weights get a full-size step
    assert torch.allclose(moved, LR / 4 * unit, rtol=1e-3, atol=1e-9)


def test_the_rate_rises_linearly_then_stays_and_the_milestones_still_apply():
    trainer = _trainer(3, "optim.lr_milestones=[1]", "optim.lr_gamma=0.5")
    assert trainer.optimizer.param_groups[0]["lr"] == pytest.approx(LR / 3)  # before step 0
    rates = [_step(trainer) for _ in range(5)]
    assert rates == pytest.approx([LR / 3, 2 * LR / 3, LR, LR, LR])
    trainer._set_lr(1)  # past the milestone, after the ramp
    assert trainer.optimizer.param_groups[0]["lr"] == pytest.approx(LR / 2)


def test_off_by_default_the_first_step_trains_at_the_full_rate():
    assert _step(_trainer(0)) == pytest.approx(LR)


def test_a_resumed_run_continues_the_ramp_exactly(tmp_path):
    run = _trainer(4)
    _step(run), _step(run)
    resumed = _trainer(4)
    resumed.load(run.save(tmp_path / "mid.pt"))
    resumed._set_lr(resumed.epoch)  # what every epoch start does
    assert resumed.optimizer.param_groups[0]["lr"] == pytest.approx(3 * LR / 4)
    assert _step(resumed) == _step(run) == pytest.approx(3 * LR / 4)
    for a, b in zip(run.model.parameters(), resumed.model.parameters(), strict=True):
        assert torch.equal(a, b)


def test_the_road_angles_factor_rides_on_the_ramp():
    trainer = _trainer(2, "model.road_normal=learned", "optim.road_angle_lr_factor=10")
    _step(trainer)
    assert [g["lr"] for g in trainer.optimizer.param_groups] == pytest.approx([LR / 2, 5 * LR])


def test_a_negative_warmup_is_refused_by_name():
    with pytest.raises(ConfigError, match="optim.warmup_steps"):
        load_config([TINY_CONFIG], ["optim.warmup_steps=-1"])
