"""A student whose depth sits at model.min_depth or model.max_depth is reported (collapse_steps)."""

import warnings

import pytest
from conftest import TINY_CONFIG
from synthetic_samples import SceneSamples

from monopp.batch import collate
from monopp.config import load_config
from monopp.trainer import Trainer, TrainingError

FAST = ["model.num_scales=1", "train.val_every_epochs=0", "train.log_every_steps=1"]
# a student that starts 1% above the 0.1 m minimum, at a rate too small to leave it in a
# few steps: the collapsed state of a dead run, reached without training into it
COLLAPSED = ["model.initial_depth=0.101", "optim.learning_rate=1e-9"]
# the far side: 0.5% under the 100 m maximum (a saturated disparity head)
COLLAPSED_FAR = ["model.initial_depth=99.5", "optim.learning_rate=1e-9"]


def _trainer(tmp_path, *overrides):
    samples = SceneSamples(n=2)
    cfg = load_config([TINY_CONFIG], [*FAST, f"train.run_dir={tmp_path}", *overrides])
    trainer = Trainer(cfg, samples, None, run_dir=tmp_path)
    trainer._enter_stage(0)
    return trainer, collate([samples[0], samples[1]])


def _collapse_warnings(caught):
    return [w for w in caught if "depth has collapsed" in str(w.message)]


def test_a_collapsed_depth_stops_the_run_at_the_limit(tmp_path):
    trainer, batch = _trainer(
        tmp_path, *COLLAPSED, "train.collapse_steps=2", "train.stop_on_collapse=true"
    )
    result = trainer.train_step(batch)
    assert result.depth_median < 0.102 and trainer.collapsed_in_a_row == 1
    with pytest.raises(TrainingError, match=r"model\.min_depth 0\.1 m for 2 steps") as err:
        trainer.train_step(batch)
    assert "train.stop_on_collapse" in str(err.value) and "train.seed" in str(err.value)


def test_a_collapse_warns_once_and_the_count_survives_a_resume(tmp_path):
    trainer, batch = _trainer(tmp_path, *COLLAPSED, "train.collapse_steps=2")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(4):
            trainer.train_step(batch)
    assert len(_collapse_warnings(caught)) == 1  # at the second step, not again
    assert trainer.collapsed_in_a_row == 4
    state = trainer.state()
    fresh, _ = _trainer(tmp_path / "b", *COLLAPSED, "train.collapse_steps=2")
    fresh.load(tmp_path / "x.pt", state=state, check_config=False)
    assert fresh.collapsed_in_a_row == 4


def test_a_living_depth_is_not_counted(tmp_path):
    # the same tiny scenes from the usual 3 m start, checked after every single step
    trainer, batch = _trainer(
        tmp_path, "model.initial_depth=3", "train.collapse_steps=1", "train.stop_on_collapse=true"
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        results = [trainer.train_step(batch) for _ in range(2)]
    assert all(r.depth_median > 1.0 for r in results)
    assert trainer.collapsed_in_a_row == 0 and not _collapse_warnings(caught)


def test_the_check_can_be_off_and_rejects_a_negative_count(tmp_path):
    trainer, batch = _trainer(
        tmp_path, *COLLAPSED, "train.collapse_steps=0", "train.stop_on_collapse=true"
    )
    for _ in range(2):
        trainer.train_step(batch)  # no error: never checked, though collapsed
    assert trainer.collapsed_in_a_row == 2
    with pytest.raises(ValueError, match="train.collapse_steps"):
        load_config([TINY_CONFIG], ["train.collapse_steps=-1"])


def test_a_depth_at_its_maximum_is_a_collapse_too(tmp_path):
    trainer, batch = _trainer(
        tmp_path, *COLLAPSED_FAR, "train.collapse_steps=2", "train.stop_on_collapse=true"
    )
    result = trainer.train_step(batch)
    assert result.depth_median > 99.0 and trainer.collapsed_in_a_row == 1
    with pytest.raises(TrainingError, match=r"model\.max_depth 100\.0 m for 2 steps") as err:
        trainer.train_step(batch)
    assert "ran too long" in str(err.value) and "train.stop_on_collapse" in str(err.value)


def test_a_far_but_living_depth_is_not_counted(tmp_path):
    # 80 m: far, but under the line at 100 / 1.1 = 90.9 m
    trainer, batch = _trainer(
        tmp_path, "model.initial_depth=80", "optim.learning_rate=1e-9", "train.collapse_steps=1",
        "train.stop_on_collapse=true",
    )  # fmt: skip
    result = trainer.train_step(batch)
    assert 70.0 < result.depth_median < 90.0 and trainer.collapsed_in_a_row == 0
