"""Exact resume around the teacher freeze: a checkpoint taken at the end of stage 2 and one
taken after the freeze (stage 3) each continue into the same parameters as the uninterrupted
run, bit for bit (CPU, one thread, the same seed).

The run: homography 1 epoch, distill 2 epochs, one batch per epoch (3 steps). Every epoch end
writes last.pt; a copy is kept after each step.
"""

import os

import pytest
import torch
from conftest import TINY_CONFIG
from synthetic_samples import SceneSamples

from monopp.config import load_config
from monopp.trainer import Trainer

# ~10 s of CPU: three training runs and three 0.5 GB checkpoints (make test-slow runs it)
pytestmark = pytest.mark.slow

OVERRIDES = [
    "model.num_scales=1",
    "train.val_every_epochs=0",
    "train.image_log_every_steps=0",
    "train.log_every_steps=1",
    "schedule.warmup.epochs=0",
    "schedule.homography.epochs=1",
    "schedule.distill.epochs=2",
]


def config():
    return load_config([TINY_CONFIG], OVERRIDES)


def state_of(trainer):
    """Every tensor that decides what the run does next: weights, buffers, Adam moments."""
    model = {k: v.detach().clone() for k, v in trainer.model.state_dict().items()}
    adam = {
        (i, k): v.clone()
        for i, s in enumerate(trainer.optimizer.state_dict()["state"].values())
        for k, v in s.items()
        if torch.is_tensor(v)
    }
    return model, adam


def record_losses(trainer, sink):
    original = trainer.train_step

    def step(batch):
        result = original(batch)
        sink.append((result.stage, result.loss))
        return result

    trainer.train_step = step


@pytest.fixture(scope="module")
def samples():
    return SceneSamples(n=2)  # one batch of 2 per epoch


@pytest.fixture(scope="module")
def full(samples, tmp_path_factory):
    """The uninterrupted run: its losses, its final state and last.pt after each step."""
    root = tmp_path_factory.mktemp("full")
    trainer = Trainer(config(), samples, run_dir=root / "run")
    losses, kept = [], {}
    record_losses(trainer, losses)
    save = trainer.save

    def keep(path):
        out = save(path)
        kept[trainer.step] = root / f"step{trainer.step}.pt"
        os.link(out, kept[trainer.step])  # last.pt is replaced by a rename: the link keeps it
        return out

    trainer.save = keep
    trainer.fit()
    assert [stage for stage, _ in losses] == ["homography", "distill", "distill"]
    assert sorted(kept) == [1, 2, 3] and trainer.model.teacher_frozen
    return {"losses": losses, "kept": kept, "state": state_of(trainer), "trainer": trainer}


def assert_same_state(a, b):
    (model_a, adam_a), (model_b, adam_b) = a, b
    assert model_a.keys() == model_b.keys()
    assert any(k.startswith("frozen_mono_encoder.") for k in model_a)  # the snapshot is in it
    different = [k for k in model_a if not torch.equal(model_a[k], model_b[k])]
    assert not different, different[:10]
    assert adam_a.keys() == adam_b.keys() and adam_a
    assert all(torch.equal(adam_a[k], adam_b[k]) for k in adam_a)


def test_resume_from_the_end_of_stage_2_crosses_the_freeze_exactly(full, samples):
    resumed = Trainer(config(), samples)  # no run folder: nothing to write
    resumed.load(full["kept"][1])
    assert (resumed.epoch, resumed.epoch_step, resumed.step) == (1, 0, 1)
    assert resumed.stage_name == "homography" and not resumed.model.teacher_frozen
    losses = []
    record_losses(resumed, losses)
    resumed.fit()  # enters stage 3 itself: freezes, snapshots, rebuilds the optimiser
    assert resumed.model.teacher_frozen and resumed.step == 3
    assert losses == full["losses"][1:]  # exactly, not approximately
    assert_same_state(state_of(resumed), full["state"])


def test_resume_after_the_freeze_continues_exactly(full, samples):
    resumed = Trainer(config(), samples)  # no run folder: nothing to write
    resumed.load(full["kept"][2])
    assert (resumed.epoch, resumed.step, resumed.stage_name) == (2, 2, "distill")
    assert resumed.model.teacher_frozen  # restored frozen: no gradients, eval mode
    teacher = [*resumed.model.teacher_parameters(), *resumed.model.frozen_mono_encoder.parameters()]
    assert not any(p.requires_grad for p in teacher)
    assert not resumed.model.flowscale.training and not resumed.model.warp_encoder.training
    # the optimiser holds the student and the pose net only, as in the uninterrupted run
    trainable = {id(p) for g in resumed.optimizer.param_groups for p in g["params"]}
    assert trainable == {id(p) for p in resumed.model.student_parameters()}
    # the snapshot is the saved one (the student of the freeze), not the loaded student
    full_model = full["state"][0]
    for k, v in resumed.model.frozen_mono_encoder.state_dict().items():
        assert torch.equal(v, full_model[f"frozen_mono_encoder.{k}"]), k
    moved = [
        k
        for k, v in resumed.model.mono_encoder.state_dict().items()
        if not torch.equal(v, full_model[f"frozen_mono_encoder.{k}"])
    ]
    assert moved  # the student has moved on since the freeze: the two differ
    losses = []
    record_losses(resumed, losses)
    resumed.fit()
    assert resumed.step == 3 and losses == full["losses"][2:]
    assert_same_state(state_of(resumed), full["state"])
