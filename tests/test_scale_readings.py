"""The scale readings of a training step: median depth, forward speed, translation length."""

import json
import math

import torch
from conftest import TINY_CONFIG
from synthetic_samples import SceneSamples

from monopp.batch import collate
from monopp.config import load_config
from monopp.schedule import stage_at
from monopp.trainer import Trainer, scale_readings

FAST = ["model.num_scales=1", "train.log_every_steps=1", "train.val_every_epochs=0"]


def _pose(tx, ty, tz):
    T = torch.eye(4).repeat(2, 1, 1)
    T[:, :3, 3] = torch.tensor([tx, ty, tz])
    return T


class _Out:
    def __init__(self, depth, poses):
        self.depth, self.poses = depth, poses


def test_forward_motion_reads_as_a_positive_speed_from_either_side():
    depth = torch.arange(1, 10, dtype=torch.float32).reshape(1, 1, 3, 3)  # median 5
    # 1.2 m a frame forwards: the source before the target sees points 1.2 m further
    # (t_z +1.2), the one after it 1.2 m closer (t_z -1.2), two frames after 2.4 m closer;
    # 0.5 m sideways a frame as well
    poses = {-1: _pose(0.5, 0, 1.2), 1: _pose(-0.5, 0, -1.2), 2: _pose(-1.0, 0, -2.4)}
    median, speed, length = scale_readings(_Out(depth, poses)).tolist()
    assert median == 5.0
    assert math.isclose(speed, 1.2, rel_tol=1e-6)
    assert math.isclose(length, 1.3, rel_tol=1e-6)  # sqrt(0.5^2 + 1.2^2)
    backwards = {o: T.inverse() for o, T in poses.items()}
    assert math.isclose(scale_readings(_Out(depth, backwards)).tolist()[1], -1.2, rel_tol=1e-5)
    none = scale_readings(_Out(depth, {})).tolist()
    assert none[0] == 5.0 and math.isnan(none[1]) and math.isnan(none[2])


def test_a_training_step_reports_its_own_depth_and_pose(tmp_path):
    samples = SceneSamples(n=2)
    cfg = load_config(
        [TINY_CONFIG],
        [*FAST, "model.initial_speed=0.6", "model.pose_translation_scale=1",
         f"train.run_dir={tmp_path}"],
    )
    trainer = Trainer(cfg, samples, None, run_dir=tmp_path)
    trainer._enter_stage(0)  # the warm-up, as fit() starts
    with torch.no_grad():  # the pose head's output is its bias alone: 0.6 m/frame straight on
        trainer.model.pose_net.decoder[-1].weight.zero_()
    batch = collate([samples[0], samples[1]])
    trainer.model.train()
    torch.manual_seed(5)
    with torch.no_grad():
        out = trainer.model(batch.images_as_float(), stage_at(cfg.schedule, 0)[1])
    torch.manual_seed(5)
    result = trainer.train_step(batch)
    assert math.isclose(result.depth_median, out.depth.median().item(), rel_tol=1e-6)
    assert math.isclose(result.speed, 0.6, rel_tol=1e-5)
    assert math.isclose(result.translation, 0.6, rel_tol=1e-5)
    trainer._open_logs()
    trainer._log_step(result)
    trainer._close_logs()
    row = json.loads((tmp_path / "train_log.jsonl").read_text().splitlines()[-1])
    assert row["speed"] == result.speed and row["depth_median"] == result.depth_median
