import math

import pytest
import torch
from conftest import TINY_CONFIG
from synthetic_samples import SceneSamples, scene_sample

from monopp.batch import collate
from monopp.config import load_config
from monopp.trainer import Trainer, TrainingError
from monopp.utils.checkpoint import CheckpointError, load_checkpoint

FAST = ["model.num_scales=1", "train.log_every_steps=1", "train.val_every_epochs=0"]


def config(*overrides):
    return load_config([TINY_CONFIG], [*FAST, *overrides])


@pytest.fixture(scope="module")
def samples():
    return SceneSamples(n=4)


def params(module):
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def test_every_stage_runs_freezes_the_teacher_and_checkpoints(samples, tmp_path):
    cfg = config("model.num_scales=2", "train.image_log_every_steps=2")
    trainer = Trainer(cfg, samples, run_dir=tmp_path / "run")
    seen = {}
    changes = {}  # stage -> per step: which networks' weights the step changed
    original = trainer.train_step
    model = trainer.model

    def spy(batch):
        nets = {"flowscale": model.flowscale, "warp_encoder": model.warp_encoder,
                "mono_encoder": model.mono_encoder}  # fmt: skip
        if model.frozen_mono_encoder is not None:
            nets["snapshot"] = model.frozen_mono_encoder
            if not changes.get("distill"):  # the first step after the freeze
                seen["snapshot_at_freeze"] = params(model.frozen_mono_encoder)
                seen["student_at_freeze"] = params(model.mono_encoder)
        before = {name: params(net) for name, net in nets.items()}
        result = original(batch)
        seen.setdefault(result.stage, []).append(result)
        step = {}
        for name, net in nets.items():
            weights = dict(net.named_parameters())
            diff = [k for k, v in before[name].items() if not torch.equal(v, net.state_dict()[k])]
            step[name] = any(k in weights for k in diff)  # a weight moved
            step[f"{name} state"] = bool(diff)  # a weight or a buffer (BatchNorm statistics)
        changes.setdefault(result.stage, []).append(step)
        return result

    trainer.train_step = spy
    trainer.fit()
    steps_in_fit = trainer.step
    assert set(seen) >= {"warmup", "homography", "distill"}
    # Stages 1-2 train the teacher: every step moves the flowscale decoder's weights, and
    # every step but the run's first the warping encoder's (the flow heads start at zero
    # weights, so the first step's gradient stops at them).
    teacher_steps = changes["warmup"] + changes["homography"]
    assert changes["warmup"] and changes["homography"]
    assert all(c["flowscale"] for c in teacher_steps), teacher_steps
    assert all(c["warp_encoder"] for c in teacher_steps[1:]), teacher_steps
    # Stage 3: the teacher and the mono-encoder snapshot it reads stay put, step after step,
    # while the student's encoder keeps training; the snapshot was the student at the freeze.
    assert changes["distill"]
    for c in changes["distill"]:
        frozen = ("flowscale state", "warp_encoder state", "snapshot state")
        assert not any(c[name] for name in frozen) and c["mono_encoder"], c
    at_freeze, student = seen["snapshot_at_freeze"], seen["student_at_freeze"]
    assert at_freeze.keys() == student.keys()
    assert all(torch.equal(at_freeze[k], student[k]) for k in student)
    assert any(not torch.equal(v, model.mono_encoder.state_dict()[k]) for k, v in student.items())
    for name in ("warmup", "homography", "distill"):
        assert all(math.isfinite(r.loss) and not r.skipped for r in seen[name])
    assert seen["warmup"][0].terms["res"] > 0 and seen["homography"][0].terms["homo"] > 0
    assert all(r.terms["res"] == 0 and r.terms["pp"] == 0 for r in seen["distill"])
    # Frozen after the homography stage: the teacher stops changing, the student does not.
    assert trainer.model.teacher_frozen and not trainer.model.flowscale.training
    frozen_at = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=False)
    student_before = params(trainer.model.depth_decoder)
    flow_before = params(trainer.model.flowscale)
    bn_before = trainer.model.warp_encoder.stem[1].running_mean.clone()
    trainer.train_step(collate([samples[0], samples[1]]))
    assert all(
        torch.equal(flow_before[k], v) for k, v in trainer.model.flowscale.state_dict().items()
    )
    assert torch.equal(bn_before, trainer.model.warp_encoder.stem[1].running_mean)
    assert any(
        not torch.equal(student_before[k], v)
        for k, v in trainer.model.depth_decoder.state_dict().items()
    )
    assert frozen_at["teacher_frozen"]
    run = tmp_path / "run"
    assert (run / "config.yaml").is_file() and (run / "checkpoints" / "last.pt").is_file()
    assert not (run / "checkpoints" / "best.pt").exists()  # val_every_epochs 0: no selection
    assert (run / "train_log.jsonl").read_text().count("\n") == steps_in_fit
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run / "tensorboard")).Reload()
    assert {"train/loss", "train/mono", "train/lr", "train/stage"} <= set(events.Tags()["scalars"])
    images = set(events.Tags()["images"])
    assert {"image/input", "image/disparity", "image/warped_source", "image/auto_mask"} <= images
    assert {"image/gamma", "image/cert_mask", "image/flat_mask", "image/static_mask"} <= images


def _recording(trainer, sink, hook=None):
    original = trainer.train_step

    def step(batch):
        result = original(batch)
        sink.append(result.loss)
        if hook is not None:
            hook()
        return result

    trainer.train_step = step


def test_resume_continues_exactly(samples, tmp_path):
    # Checkpoints every 3 steps; step 3 is the first batch of epoch 1 (mid-epoch).
    cfg = config(
        "schedule.warmup.epochs=2", "schedule.distill.epochs=0", "train.checkpoint_every_steps=3"
    )
    full = Trainer(cfg, samples, run_dir=tmp_path / "a")
    losses = []
    _recording(full, losses)
    save = full.save

    def keep_step3(path):
        out = save(path)
        if full.step == 3 and path.name == "last.pt":
            (tmp_path / "step3.pt").write_bytes(path.read_bytes())
        return out

    full.save = keep_step3
    full.fit()
    resumed = Trainer(cfg, samples, run_dir=tmp_path / "b")
    resumed.load(tmp_path / "step3.pt")
    assert (resumed.epoch, resumed.epoch_step, resumed.step) == (1, 1, 3)
    later = []
    _recording(resumed, later)
    resumed.fit()
    assert len(later) == len(losses) - 3
    assert later == pytest.approx(losses[3:], rel=1e-6, abs=1e-7)


def test_resume_refuses_a_different_config(samples, tmp_path):
    trainer = Trainer(config(), samples)
    trainer.save(tmp_path / "ck.pt")
    other = Trainer(config("loss.static_delta=0.3"), samples)
    with pytest.raises(TrainingError, match="loss.static_delta"):
        other.load(tmp_path / "ck.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_checkpoint(tmp_path / "junk.pt")


def test_homography_loss_gives_the_pose_translation_a_gradient(samples):
    from monopp.geometry import flat_area_mask, homography, warp_with_homography
    from monopp.losses import homography_loss

    trainer = Trainer(config(), samples)
    batch = collate([samples[0], samples[1]])
    K, N, h = batch.intrinsics.K, batch.normal, batch.camera_height
    flat = flat_area_mask(batch.depth_gt, K, N, h)  # the road, from the exact depth
    assert flat.sum() > 100
    warped, valid = [], []
    for o in batch.offsets:
        T = trainer.model.pose_net(batch.target_aug, batch.sources_aug[o], o)
        w, v = warp_with_homography(batch.sources[o], homography(K, T, N, h))
        warped.append(w)
        valid.append(v)
    homography_loss(batch.target, warped, valid, [flat]).backward()
    head = trainer.model.pose_net.decoder[-1]
    assert head.weight.grad[3:].abs().sum() > 0  # rows 3-5 produce the translation
    assert head.bias.grad[3:].abs().sum() > 0


def test_standstill_batch_trains_without_nan():
    still = SceneSamples(n=2, standstill=True)
    trainer = Trainer(config(), still)
    for epoch in (0, 1, 2):
        trainer.epoch = epoch
        result = trainer.train_step(collate([still[0], still[1]]))
        assert not result.skipped and math.isfinite(result.loss)
    assert all(torch.isfinite(p).all() for p in trainer.model.parameters())


def test_nan_batch_is_skipped_and_named_then_training_stops(samples):
    trainer = Trainer(config("train.max_nonfinite_steps=2"), samples)
    bad = scene_sample(0)
    bad.target = bad.target.clone()
    bad.target[:, 3, 3] = float("nan")
    bad.target_aug = bad.target
    before = params(trainer.model.depth_decoder)
    with pytest.warns(RuntimeWarning, match="non-finite"):
        result = trainer.train_step(collate([bad, samples[1]]))
    assert result.skipped and result.bad_terms
    assert all(
        torch.equal(before[k], v) for k, v in trainer.model.depth_decoder.state_dict().items()
    )
    good = trainer.train_step(collate([samples[0], samples[1]]))
    assert not good.skipped and trainer.nonfinite_in_a_row == 0
    with pytest.warns(RuntimeWarning), pytest.raises(TrainingError, match="in a row"):
        for _ in range(2):
            trainer.train_step(collate([bad, samples[1]]))


@pytest.mark.slow  # ~20 s of CPU: 41 training steps
def test_overfit_one_batch_photometric_loss_halves():
    torch.manual_seed(0)
    data = SceneSamples(n=2, width=128, height=64)
    cfg = config("optim.learning_rate=5e-4", "model.teacher=false", "loss.disp_smoothness=0")
    trainer = Trainer(cfg, data)
    batch = collate([data[0], data[1]])
    first = trainer.train_step(batch).terms["mono"]
    for _ in range(40):
        last = trainer.train_step(batch).terms["mono"]
    assert last < 0.5 * first


@pytest.mark.slow  # ~25 s of CPU: 5 steps, bf16 emulated on CPU
def test_same_seed_same_losses_and_bf16_trains(samples):
    batch = collate([samples[0], samples[1]])
    runs = []
    for _ in range(2):
        trainer = Trainer(config(), samples)
        runs.append([trainer.train_step(batch).loss for _ in range(2)])
    assert runs[0] == runs[1]
    other = Trainer(config("train.seed=1"), samples)
    assert other.train_step(batch).loss != runs[0][0]
    bf16 = Trainer(config("train.precision=bf16"), samples)
    result = bf16.train_step(batch)
    assert not result.skipped and math.isfinite(result.loss)
    assert result.loss == pytest.approx(runs[0][0], rel=0.05)  # same init, lower precision
