"""The step's flat_prior: the share of the batch whose M_flat fell back to the trapezoid prior."""

import json
import math

from conftest import TINY_CONFIG
from synthetic_samples import SceneSamples

from monopp.batch import collate
from monopp.config import load_config
from monopp.trainer import Trainer

FAST = ["model.num_scales=1", "train.val_every_epochs=0", "train.log_every_steps=1"]


def _trainer(tmp_path, *overrides):
    samples = SceneSamples(n=2)
    cfg = load_config([TINY_CONFIG], [*FAST, f"train.run_dir={tmp_path}", *overrides])
    return Trainer(cfg, samples, None, run_dir=tmp_path), samples


def _step(tmp_path, *overrides):
    trainer, samples = _trainer(tmp_path, *overrides)
    trainer._enter_stage(0)
    return trainer.train_step(collate([samples[0], samples[1]]))


def test_a_constant_start_depth_takes_the_prior_and_without_a_fallback_never(tmp_path):
    # the untrained student's constant depth: no pixel passes the normal test
    prior = _step(tmp_path / "a", "schedule.warmup.homo=1", "loss.flat.prior_fallback=0.3")
    assert prior.flat_prior == 1.0
    never = _step(tmp_path / "b", "schedule.warmup.homo=1", "loss.flat.prior_fallback=0")
    assert never.flat_prior == 0.0


def test_no_reading_without_l_homo_and_the_log_carries_it(tmp_path):
    off = _step(tmp_path / "a", "schedule.warmup.homo=0")
    assert math.isnan(off.flat_prior)
    run = tmp_path / "run"
    trainer, _ = _trainer(
        run, "schedule.warmup.homo=0", "schedule.homography.homo=1", "train.max_steps=3",
        "loss.flat.prior_fallback=0.3", "optim.batch_size=1",
    )  # fmt: skip
    trainer.fit()
    log = [json.loads(line) for line in (run / "train_log.jsonl").read_text().splitlines()]
    by_stage = {r["stage"]: r["flat_prior"] for r in log}
    assert by_stage["warmup"] is None and by_stage["homography"] == 1.0
