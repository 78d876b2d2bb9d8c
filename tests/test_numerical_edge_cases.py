"""Numerical edge cases of a MonoPP step: finite losses and gradients, empty terms count as 0.

The pose net is replaced by a fixed motion (standstill, pure rotation, forward motion with the
epipole inside the image, creeping), the depth and flow heads are saturated at their clamps,
the masks are emptied; every stage's loss, terms and gradients must stay finite and a term
without a valid pixel must be exactly 0 (not NaN, not skipped). The slow test trains 500 steps
of the tiny config on a world with standstill and moving cars and checks every number.
"""

import copy
import json
import math
import time

import pytest
import torch
from conftest import TINY_CONFIG
from synthetic_samples import scene_sample
from torch import nn

from monopp.batch import collate
from monopp.config import load_config
from monopp.geometry import axis_angle_to_matrix, epipole, invert_pose, make_pose
from monopp.method import TERM_NAMES, MonoPP
from monopp.schedule import stage_at
from monopp.trainer import Trainer

TINY = ["model.num_scales=1", "train.val_every_epochs=0", "train.image_log_every_steps=0"]
STAGES = ("warmup", "homography", "distill")
TEACHER_TERMS = ("res", "pp", "consist")


def config(*overrides):
    return load_config([TINY_CONFIG], [*TINY, *overrides])


class FixedMotion(nn.Module):
    """Stands in for the pose net: every pair moved by (axis angle, translation) per frame.

    ``gain`` multiplies the motion so that the step has a gradient with respect to the pose.
    """

    def __init__(self, axis_angle=(0.0, 0.0, 0.0), translation=(0.0, 0.0, 0.0)):
        super().__init__()
        self.gain = nn.Parameter(torch.ones(()))
        self.register_buffer("axis_angle", torch.tensor([axis_angle]))
        self.register_buffer("translation", torch.tensor([translation]))

    def forward(self, target, source, offset):
        B = target.shape[0]
        R = axis_angle_to_matrix((self.gain * self.axis_angle).expand(B, 3))
        T_later_earlier = make_pose(R, (self.gain * self.translation).expand(B, 3))
        return invert_pose(T_later_earlier) if offset < 0 else T_later_earlier


@pytest.fixture(scope="module")
def base_model():
    torch.manual_seed(0)
    return MonoPP(config())


@pytest.fixture(scope="module")
def moving():
    return collate([scene_sample(0), scene_sample(1)])


@pytest.fixture(scope="module")
def still():
    return collate([scene_sample(2, standstill=True), scene_sample(3, standstill=True)])


def step(model, batch, stage_name, cfg=None):
    """Forward and backward of one stage; asserts that everything is finite."""
    stage = dict((cfg or model.cfg).schedule.stages)[stage_name]
    if not stage.train_teacher:
        model.freeze_teacher()
    model.train()
    model.zero_grad(set_to_none=True)
    out = model(batch, stage)
    terms = {k: float(v.detach()) for k, v in out.terms.items()}
    assert set(terms) == set(TERM_NAMES)
    assert all(math.isfinite(v) for v in terms.values()), terms
    assert math.isfinite(float(out.loss.detach())), out.loss
    out.loss.backward()
    for name, p in model.named_parameters():
        assert p.grad is None or torch.isfinite(p.grad).all(), name
    assert torch.isfinite(out.depth).all() and (out.depth > 0).all()
    return out, terms


def with_motion(base_model, **motion):
    model = copy.deepcopy(base_model)
    model.pose_net = FixedMotion(**motion)
    return model


@pytest.mark.parametrize("stage", STAGES)
def test_standstill_pairs_give_zero_teacher_terms(base_model, still, stage):
    model = with_motion(base_model)  # T = 0 exactly
    out, terms = step(model, still, stage)
    assert out.moving_fraction == 0
    for name in TEACHER_TERMS:
        assert terms[name] == 0, name  # no pair moves: no parallax to learn from
    assert model.pose_net.gain.grad is not None and torch.isfinite(model.pose_net.gain.grad)


@pytest.mark.parametrize("stage", STAGES)
def test_pure_rotation_gives_zero_teacher_terms(base_model, moving, stage):
    model = with_motion(base_model, axis_angle=(0.0, math.radians(2.0), 0.0))
    out, terms = step(model, moving, stage)
    assert out.moving_fraction == 0  # |T| = 0: the pair counts as still
    for name in TEACHER_TERMS:
        assert terms[name] == 0, name
    assert terms["mono"] > 0  # the student still learns from the rotation


@pytest.mark.parametrize("stage", STAGES)
@pytest.mark.parametrize("metres", [1.0, 1e-4], ids=["forward", "creeping"])
def test_forward_motion_with_the_epipole_in_the_image(base_model, moving, stage, metres):
    model = with_motion(base_model, translation=(0.0, 0.0, -metres))  # driving straight on
    e, valid = epipole(moving.intrinsics.K, model.pose_net(moving.target, moving.target, 1))
    H, W = moving.target.shape[-2:]
    assert valid.all()
    assert ((0 < e[:, 0]) & (e[:, 0] < W - 1) & (0 < e[:, 1]) & (e[:, 1] < H - 1)).all()
    out, terms = step(model, moving, stage)
    if metres < 0.1 and stage != "warmup":  # below loss.min_translation: a standstill pair
        assert out.moving_fraction == 0 and all(terms[k] == 0 for k in TEACHER_TERMS)
    if metres == 1.0 and stage == "warmup":
        assert terms["res"] > 0 and terms["pp"] > 0


@pytest.mark.parametrize("stage", STAGES)
@pytest.mark.parametrize("end", ["min", "max"])
def test_depth_and_flow_saturated_at_their_clamps(base_model, moving, stage, end):
    model = with_motion(base_model, translation=(0.0, 0.0, -1.0))
    sign = 1e4 if end == "min" else -1e4  # disparity 1 = min_depth, 0 = max_depth
    with torch.no_grad():
        for heads in (model.depth_decoder.heads, model.flowscale.decoder.heads):
            for head in heads.values():
                head.weight.zero_()
                head.bias.fill_(sign)
    out, terms = step(model, moving, stage)
    cfg = model.cfg.model
    expected = cfg.min_depth if end == "min" else cfg.max_depth
    assert torch.allclose(out.depth, torch.full_like(out.depth, expected), rtol=1e-5)
    # A wall at the clamp everywhere has no road: the homography term has no pixel.
    if stage != "warmup":
        assert out.maps["flat_mask"].sum() == 0 and terms["homo"] == 0


def test_all_masked_batch_every_masked_term_is_zero_and_reported(moving, tmp_path, monkeypatch):
    """No flat pixel and no static pixel: homo and consist are 0, logged as 0.0, not skipped."""
    import monopp.method

    monkeypatch.setattr(
        monopp.method, "flat_area_mask", lambda depth, *a, **k: torch.zeros_like(depth).bool()
    )
    monkeypatch.setattr(
        monopp.method, "static_mask", lambda depth, *a, **k: torch.zeros_like(depth).bool()
    )
    samples = [scene_sample(0), scene_sample(1)]
    cfg = config("train.log_every_steps=1")
    trainer = Trainer(cfg, samples, run_dir=tmp_path / "run")
    trainer._open_logs()
    try:
        for epoch in (1, 2):  # the homography stage, then the distill stage
            trainer.epoch = epoch
            trainer._enter_stage(epoch)
            result = trainer.train_step(collate(samples))
            assert not result.skipped and math.isfinite(result.loss)
            assert result.terms["homo"] == 0
            if result.stage == "distill":
                assert result.terms["consist"] == 0
            trainer._log_step(result)
    finally:
        trainer._close_logs()
    records = [json.loads(x) for x in (tmp_path / "run" / "train_log.jsonl").open()]
    assert [r["stage"] for r in records] == ["homography", "distill"]
    assert all(r["homo"] == 0.0 and r["skipped"] is False for r in records)
    assert records[1]["consist"] == 0.0
    assert all(torch.isfinite(p).all() for p in trainer.model.parameters())


# ---------------------------------------------------------------------------------------------
# 500 steps


@pytest.mark.slow
def test_500_steps_with_standstill_and_moving_cars_stay_finite(tmp_path):
    """The tiny config, 500 steps through all three stages: no NaN or inf anywhere."""
    from monopp.data import build_dataset
    from monopp.data.synthetic import ensure_dataset

    root = tmp_path / "world"
    cfg = config(
        f"data.data_path={root}",
        f"data.splits_dir={root / 'splits'}",
        "data.synthetic.sequences=4",  # 2 training drives of 12 frames: 10 batches of 2
        "data.synthetic.frames=12",
        "data.synthetic.moving_objects=2",
        "data.synthetic.standstill_fraction=0.3",
        "data.synthetic.creep_fraction=0.1",
        "data.synthetic.lead_car_fraction=0.5",
        "schedule.warmup.epochs=10",
        "schedule.homography.epochs=20",
        "schedule.distill.epochs=20",
        "train.max_steps=500",
        "train.val_every_epochs=25",
        "train.checkpoint_every_steps=0",
        "train.log_every_steps=1",
        "train.device=cpu",
    )
    ensure_dataset(cfg.data, quiet=True)
    info = json.loads((root / "synthetic_info.json").read_text())
    assert sum(s["standstill_steps"] for s in info["sequences"]) > 0
    assert sum(s["moving_cars"] for s in info["sequences"]) > 0
    train = build_dataset(cfg.data, mode="train")
    val = build_dataset(cfg.data, mode="val", load_depth=True)
    trainer = Trainer(cfg, train, val, run_dir=tmp_path / "run")
    results, grads_ok, original = [], [], trainer.train_step

    def checked_step(batch):
        result = original(batch)
        results.append(result)
        grads_ok.append(
            all(p.grad is None or torch.isfinite(p.grad).all() for p in trainer._trainable())
        )
        return result

    trainer.train_step = checked_step
    start = time.time()
    trainer.fit()
    seconds = time.time() - start
    print(f"500 steps in {seconds:.0f} s")
    assert trainer.step == 500 and len(results) == 500
    assert not [r for r in results if r.skipped], "skipped steps"
    assert all(grads_ok)
    for r in results:
        assert math.isfinite(r.loss) and all(math.isfinite(v) for v in r.terms.values()), r
    assert {r.stage for r in results} == set(STAGES)
    assert min(r.moving_fraction for r in results) < 1  # standstill pairs were met
    assert max(r.moving_fraction for r in results) > 0
    state = trainer.model.state_dict()
    for k, v in state.items():
        assert not v.is_floating_point() or torch.isfinite(v).all(), k
    for group in trainer.optimizer.state.values():
        for k, v in group.items():
            assert not torch.is_tensor(v) or torch.isfinite(v).all(), k
    records = [json.loads(x) for x in (tmp_path / "run" / "train_log.jsonl").open()]
    assert len(records) == 500
    assert all(v is not None for r in records for k, v in r.items() if k in TERM_NAMES)
    epochs = [json.loads(x) for x in (tmp_path / "run" / "epochs.jsonl").open()]
    vals = [e["val"] for e in epochs if "val" in e]
    assert vals and all(math.isfinite(v) for val in vals for v in val.values())
    _, last_stage = stage_at(cfg.schedule, trainer.epoch - 1)
    assert not last_stage.train_teacher and trainer.model.teacher_frozen
