"""optim.hold_idle_teacher: a step whose teacher terms read no pixel leaves the teacher be.

Adam steps a parameter whose gradient is zero by its momentum alone (about the rate per
weight, in the direction of the last real gradients). A teacher whose L_res and L_pp read no
pixel for a few steps (no pair moving by loss.min_translation) therefore keeps moving on
nothing, and from scratch that ran the flow head's logits to a saturated sigmoid (README
"The teacher and the distillation, measured"). With the option, such a step leaves the
warping encoder, the flowscale decoder and their Adam moments exactly as they were; the
student still trains.
"""

import dataclasses

import pytest
import torch
from conftest import TINY_CONFIG
from synthetic_samples import SceneSamples

from monopp.batch import collate
from monopp.config import load_config
from monopp.trainer import Trainer
from monopp.utils.distributed import any_rank


def _trainer(hold: bool) -> Trainer:
    cfg = load_config([TINY_CONFIG], [
        "model.num_scales=1",
        "optim.learning_rate=1e-3",
        "schedule.warmup.epochs=0",  # the homography stage: the teacher trains, L_homo on
        "schedule.homography.homo=1.0",
        "loss.flat.prior_fallback=0.3",
        "loss.min_translation=0",  # every pair of the first step counts
        f"optim.hold_idle_teacher={str(hold).lower()}",
    ])  # fmt: skip
    torch.manual_seed(0)
    return Trainer(cfg, SceneSamples(n=2))


def _no_pair_moves(trainer: Trainer) -> None:
    """From now on no pose is long enough for a teacher pair (the loss reads the model's cfg)."""
    loss = dataclasses.replace(trainer.cfg.loss, min_translation=1e6)
    trainer.cfg = dataclasses.replace(trainer.cfg, loss=loss)
    trainer.model.cfg = trainer.cfg


def _copy(params) -> list[torch.Tensor]:
    return [p.detach().clone() for p in params]


def _moved(before, params) -> float:
    return max(float((a - p.detach()).abs().max()) for a, p in zip(before, params, strict=True))


def _two_steps(hold: bool):
    """A step with teacher pixels, then one without; the parameters before the second."""
    trainer = _trainer(hold)
    batch = collate([trainer.train_set[0], trainer.train_set[1]])
    first = trainer.train_step(batch)
    teacher, student = trainer.model.teacher_parameters(), trainer.model.student_parameters()
    before_t, before_s = _copy(teacher), _copy(student)
    _no_pair_moves(trainer)
    with torch.no_grad():  # the idle step's support, as the method counts it
        out = trainer.model(batch, trainer.cfg.schedule.homography)
    second = trainer.train_step(batch)
    return trainer, first, second, out, (teacher, before_t), (student, before_s)


@pytest.fixture(scope="module")
def runs():
    """The same two steps with and without the hold."""
    return {hold: _two_steps(hold) for hold in (True, False)}


def test_an_idle_step_leaves_the_teacher_and_its_adam_moments_untouched(runs):
    trainer, first, second, out, (teacher, before_t), (student, before_s) = runs[True]
    assert not first.teacher_held and first.terms["res"] > 0
    assert float(out.teacher_pixels) == 0.0 and second.terms["res"] == 0.0
    assert second.teacher_held and not second.skipped
    assert _moved(before_t, teacher) == 0.0  # bit for bit
    for p in teacher:  # Adam has counted one step for every teacher weight, not two
        assert int(trainer.optimizer.state[p]["step"]) == 1
    assert _moved(before_s, student) > 1e-4  # the student and the pose net still train
    assert trainer.step == 2


def test_without_the_hold_adam_moves_the_teacher_on_a_zero_loss(runs):
    # the mechanism the option removes: L_res and L_pp are 0 with no pixel, and the
    # teacher's weights still move by a good part of the rate (1e-3) on Adam's momentum
    trainer, first, second, out, (teacher, before_t), _ = runs[False]
    assert first.terms["res"] > 0
    assert float(out.teacher_pixels) == 0.0 and second.terms["res"] == 0.0
    assert not second.teacher_held
    assert _moved(before_t, teacher) > 2e-4
    for p in teacher:
        assert int(trainer.optimizer.state[p]["step"]) == 2


def test_a_step_with_teacher_pixels_is_the_same_with_and_without_the_hold(runs):
    # after the first step (teacher pixels present) both runs hold the same weights
    (_, first_h, _, _, (_, teacher_h), (_, student_h)) = runs[True]
    (_, first_p, _, _, (_, teacher_p), (_, student_p)) = runs[False]
    assert first_h.loss == first_p.loss
    for a, b in zip(teacher_h + student_h, teacher_p + student_p, strict=True):
        assert torch.equal(a, b)


def test_any_rank_takes_several_flags_at_once():
    flags = any_rank(torch.tensor([0.0, 3.0, 1.0]))
    assert flags.tolist() == [False, True, True]
    assert any_rank(torch.tensor(True)).shape == ()
