"""The learned road angles train at their own learning rate (optim.road_angle_lr_factor).

Adam's first step moves every parameter with a non-zero gradient by its group's learning
rate (|m_hat / sqrt(v_hat)| = 1, up to eps): after one step the angles must have moved by the
factor times what a network weight moved, and the milestones must scale both groups alike.
Also: a checkpoint with another group layout is refused by name, and loss.road_normal_grad
"homo" leaves a learned normal to L_homo alone.
"""

import pytest
import torch
from conftest import TINY_CONFIG
from synthetic_samples import SceneSamples

from monopp.batch import collate
from monopp.config import ConfigError, load_config
from monopp.trainer import Trainer, TrainingError

LR = 1e-4


def _trainer(factor: float, normal: str = "learned") -> Trainer:
    cfg = load_config([TINY_CONFIG], [
        "model.num_scales=1",
        f"model.road_normal={normal}",
        f"optim.learning_rate={LR}",
        f"optim.road_angle_lr_factor={factor}",
        "optim.lr_milestones=[1]",
        "optim.lr_gamma=0.5",
        "schedule.warmup.epochs=0",
        "schedule.homography.homo=1.0",
        "loss.flat.prior_fallback=0.3",  # an untrained student has no road: the trapezoid
    ])
    torch.manual_seed(0)
    return Trainer(cfg, SceneSamples(n=2))


def _first_step(trainer: Trainer, params: list[torch.nn.Parameter]):
    """(how far each parameter moved, Adam's first step for its gradient at rate 1)."""
    before = [p.detach().clone() for p in params]
    data = trainer.train_set
    assert not trainer.train_step(collate([data[0], data[1]])).skipped
    pairs = zip(params, before, strict=True)
    moved = torch.cat([(p.detach() - b).abs().flatten() for p, b in pairs])
    g = torch.cat([p.grad.abs().flatten() for p in params]).double()
    return moved.double(), g / (g + 1e-8)  # m_hat / (sqrt(v_hat) + eps) at step 1


def test_the_first_adam_step_moves_the_angles_by_the_factor_times_the_rate():
    factor = 20.0
    trainer = _trainer(factor)
    groups = trainer.optimizer.param_groups
    assert [g["lr"] for g in groups] == pytest.approx([LR, LR * factor])
    weight = next(trainer.model.depth_decoder.parameters())
    moved, unit = _first_step(trainer, [*trainer.model.road_parameters(), weight])
    assert unit[:2].min() > 0.99  # pitch and roll both get a real gradient from L_homo
    assert moved[:2].tolist() == pytest.approx((LR * factor * unit[:2]).tolist(), rel=1e-4)
    # the networks at the plain rate (fp32 round-off of weights ~0.1 allows ~1e-8 absolute)
    assert torch.allclose(moved[2:], LR * unit[2:], rtol=1e-3, atol=1e-8)
    assert unit[2:].max() > 0.99  # and some weights get a full-size step


def test_the_milestones_scale_both_groups_and_keep_the_factor():
    trainer = _trainer(10.0)
    trainer._set_lr(1)  # past the milestone: x0.5
    assert [g["lr"] for g in trainer.optimizer.param_groups] == pytest.approx([LR / 2, LR * 5])


def test_motion_s_learned_roll_is_in_the_angles_group():
    trainer = _trainer(10.0, normal="motion")
    groups = trainer.optimizer.param_groups
    assert len(groups) == 2 and groups[1]["params"] == [trainer.model.road_roll]
    assert groups[1]["lr"] == pytest.approx(10 * LR)


def test_a_checkpoint_with_another_group_layout_is_refused_by_name(tmp_path):
    trainer = _trainer(10.0)
    state = trainer.state()
    groups = state["optimizer"]["param_groups"]
    merged = {**groups[0], "params": groups[0]["params"] + groups[1]["params"]}
    state["optimizer"]["param_groups"] = [merged]  # as written before the angles' own group
    expected = r"old\.pt.*parameter groups \(2: the networks, the road angles\)"
    with pytest.raises(TrainingError, match=expected):
        trainer.load(tmp_path / "old.pt", state=state)


def test_a_given_normal_has_one_group():
    assert len(_trainer(10.0, normal="given").optimizer.param_groups) == 1


def test_a_factor_that_is_not_positive_is_refused():
    with pytest.raises(ConfigError, match="optim.road_angle_lr_factor"):
        load_config([TINY_CONFIG], ["optim.road_angle_lr_factor=0"])


def _angle_grads(mode: str, stage) -> tuple[torch.Tensor, torch.Tensor]:
    """(the angles' gradient, the pose head's) of ``stage``'s loss under road_normal_grad."""
    from synthetic_samples import scene_sample

    from monopp.method import MonoPP

    cfg = load_config([TINY_CONFIG], [
        "model.num_scales=1", "model.road_normal=learned", "loss.flat.prior_fallback=1",
        f"loss.road_normal_grad={mode}",
    ])
    torch.manual_seed(0)
    model = MonoPP(cfg)
    with torch.no_grad():
        model.road_angles.fill_(0.01)  # off level: the normal is a real input everywhere
    model(collate([scene_sample(0), scene_sample(1)]), stage).loss.backward()
    head = model.pose_net.decoder[-1]
    grad = model.road_angles.grad
    return (torch.zeros(2) if grad is None else grad.clone()), head.weight.grad.clone()


def test_road_normal_grad_homo_leaves_the_normal_to_l_homo():
    from monopp.config import StageConfig

    teacher_only = StageConfig(mono=1.0, res=1.0, pp=1.0, homo=0.0)
    all_angles, all_pose = _angle_grads("all", teacher_only)
    assert all_angles.abs().min() > 0  # the teacher's terms train the normal ...
    angles, pose = _angle_grads("homo", teacher_only)
    assert angles.abs().max() == 0  # ... unless only L_homo may
    # the rest of the graph is the same: the pose head's gradient does not change
    assert torch.allclose(pose, all_pose, rtol=1e-5, atol=1e-9)
    road_only = StageConfig(mono=0.0, homo=1.0)
    homo_angles = _angle_grads("homo", road_only)[0]
    assert homo_angles.abs().min() > 0
    assert torch.equal(homo_angles, _angle_grads("all", road_only)[0])
