"""best.pt: chosen among validated epochs only, self-supervised unless GT is asked for."""

import json
import math
from pathlib import Path

import pytest
import torch
from ddp_helpers import free_port, join, spawn
from synthetic_samples import SceneSamples

from monopp.batch import collate
from monopp.config import load_config
from monopp.trainer import SELECTION_STAGE, VALIDATION_KEYS, Trainer
from monopp.utils.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "synthetic_tiny.yaml")
FAST = ["model.num_scales=1", "train.log_every_steps=1", "train.image_log_every_steps=0"]


def config(*overrides):
    return load_config([TINY], [*FAST, *overrides])


@pytest.fixture(scope="module")
def data():
    # the validation scenes carry exact GT depth (synthetic world)
    return SceneSamples(n=4), SceneSamples(n=2, first_seed=10)


def _epochs(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "epochs.jsonl").read_text().splitlines()]


def test_default_selection_uses_no_ground_truth_and_picks_the_lowest_value(data, tmp_path):
    train, val = data
    run = tmp_path / "run"
    trainer = Trainer(config(), train, val, run_dir=run)
    trainer.fit()
    epochs = _epochs(run)
    assert len(epochs) == 3 and all("val" in e for e in epochs)
    for e in epochs:  # GT metrics are logged (diagnosis) but are not the selection value
        assert "metric/abs_rel" in e["val"]
        assert e["selection_value"] == pytest.approx(e["val"]["mono"] + e["val"]["homo"])
    best_epoch = min(epochs, key=lambda e: e["selection_value"])
    selection = load_checkpoint(run / "checkpoints" / "best.pt")["selection"]
    assert selection == {
        "criterion": "self_supervised",
        "uses_ground_truth": False,
        "epoch": best_epoch["epoch"],
        "value": pytest.approx(best_epoch["selection_value"]),
    }
    assert json.loads((run / "selection.json").read_text()) == selection
    assert [e["best"] for e in epochs].count(True) >= 1


def test_ground_truth_selection_only_when_asked_and_said(data, tmp_path, capsys):
    train, val = data
    run = tmp_path / "run"
    Trainer(config("train.select_best=val_abs_rel"), train, val, run_dir=run).fit()
    said = capsys.readouterr()
    assert "best.pt: the lowest validation metric AbsRel (uses ground truth)" in said.out + said.err
    epochs = _epochs(run)
    best_epoch = min(epochs, key=lambda e: e["val"]["metric/abs_rel"])
    selection = load_checkpoint(run / "checkpoints" / "best.pt")["selection"]
    assert selection["uses_ground_truth"] is True
    assert selection["criterion"] == "val_abs_rel"
    assert selection["epoch"] == best_epoch["epoch"]
    assert selection["value"] == pytest.approx(best_epoch["val"]["metric/abs_rel"])


@pytest.mark.slow  # ~18 s of CPU: 6 epochs
def test_epochs_without_validation_are_never_selected(data, tmp_path):
    train, val = data
    # validation every 2nd epoch: epoch 0 (a training loss only) can never be best.pt
    run = tmp_path / "every2"
    Trainer(config("train.val_every_epochs=2"), train, val, run_dir=run).fit()
    epochs = _epochs(run)
    assert "val" not in epochs[0] and epochs[0]["selection_value"] is None
    assert not epochs[0]["best"] and not epochs[2]["best"]
    assert load_checkpoint(run / "checkpoints" / "best.pt")["selection"]["epoch"] == 1
    # a max_steps stop in the middle of the first epoch: no validation, no best.pt at all
    run = tmp_path / "cut"
    Trainer(config("train.max_steps=1"), train, val, run_dir=run).fit()
    assert not (run / "checkpoints" / "best.pt").exists()
    assert _epochs(run)[0]["selection_value"] is None
    # no validation set: no best.pt, and last.pt says nothing was selected
    run = tmp_path / "noval"
    Trainer(config(), train, None, run_dir=run).fit()
    assert not (run / "checkpoints" / "best.pt").exists()
    assert load_checkpoint(run / "checkpoints" / "last.pt")["selection"] is None


def test_selection_value_is_the_same_quantity_in_every_stage(data):
    """The validation forward uses one fixed stage, whatever the schedule's current stage."""
    train, val = data
    trainer = Trainer(config(), train, val)
    first = trainer.validate()
    trainer.epoch = 2  # the distillation stage: M_static and L_consist do not change it
    trainer._enter_stage(2)
    again = trainer.validate()
    assert trainer.model.teacher_frozen
    assert again["mono"] == pytest.approx(first["mono"], rel=1e-6)
    assert again["homo"] == pytest.approx(first["homo"], rel=1e-6)
    assert SELECTION_STAGE.static_mask is False and SELECTION_STAGE.consist == 0


# ----------------------------------------------------------------------------- DDP, gloo


def _validate_worker(rank: int, port: int, out: str) -> None:
    import torch.distributed as dist

    from monopp.utils.distributed import shutdown_distributed

    info = join(rank, port)
    calls = []
    real = dist.all_reduce

    def counting(tensor, *args, **kwargs):
        calls.append(tuple(tensor.shape))
        return real(tensor, *args, **kwargs)

    dist.all_reduce = counting
    # rank 1 has no validation sample at all (e.g. a shard without data): it must still
    # take part in every collective, and both ranks must get rank 0's values
    val = SceneSamples(n=2, first_seed=10) if rank == 0 else SceneSamples(n=0)
    trainer = Trainer(config(), SceneSamples(n=2, first_seed=rank), val, dist=info)
    calls.clear()  # DDP construction broadcasts; count validation's collectives only
    result = trainer.validate()
    torch.save({"calls": calls, "result": result}, f"{out}/rank{rank}.pt")
    shutdown_distributed()


def test_validation_collectives_match_across_ranks_when_one_rank_has_no_data(data, tmp_path):
    spawn(_validate_worker, args=(free_port(), str(tmp_path)), nprocs=2)
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=False)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=False)
    assert r0["calls"] == r1["calls"] == [(len(VALIDATION_KEYS), 2)]
    assert r0["result"] == r1["result"]
    # rank 0's shard of its 2 samples is the first (samples are dealt out over 2 ranks)
    single = Trainer(config(), SceneSamples(n=2), SceneSamples(n=1, first_seed=10)).validate()
    assert set(r0["result"]) == set(single)
    for k, v in single.items():
        assert r0["result"][k] == pytest.approx(v, rel=1e-5, abs=1e-7), k
    assert math.isfinite(r0["result"]["metric/abs_rel"])


def _skip_worker(rank: int, port: int, out: str) -> None:
    from monopp.batch import collate
    from monopp.utils.distributed import shutdown_distributed

    info = join(rank, port)
    data = SceneSamples(n=2, first_seed=rank)
    trainer = Trainer(config(), data, dist=info)
    batch = collate([data[0], data[1]])
    if rank == 1:  # only this rank's forward is non-finite
        batch.target[0, :, :4, :4] = float("nan")
    before = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    with pytest.warns(RuntimeWarning, match="step skipped"):
        skipped = trainer.train_step(batch)
    unchanged = all(
        torch.equal(before[k], v)
        for k, v in trainer.model.state_dict().items()
        if v.is_floating_point() and "running" not in k
    )
    clean = trainer.train_step(collate([data[0], data[1]]))  # the ranks are still in step
    torch.save(
        {
            "skipped": skipped.skipped,
            "bad": skipped.bad_terms,
            "unchanged": unchanged,
            "next": clean.skipped,
            "step": trainer.step,
        },
        f"{out}/rank{rank}.pt",
    )
    shutdown_distributed()


@pytest.mark.slow  # ~17 s of CPU: 2 processes
def test_a_non_finite_forward_on_one_rank_skips_the_step_on_every_rank(tmp_path):
    spawn(_skip_worker, args=(free_port(), str(tmp_path)), nprocs=2)
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=False)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=False)
    assert r0["skipped"] and r1["skipped"]
    assert r0["bad"] == ["another rank's terms"], r0
    assert r1["bad"] and r1["bad"] != r0["bad"], r1
    assert r0["unchanged"] and r1["unchanged"]
    assert not r0["next"] and not r1["next"] and r0["step"] == r1["step"] == 1


def test_teacher_depth_diagnosis_on_a_hand_built_image():
    import numpy as np

    from monopp.trainer import VALIDATION_KEYS

    index = {k: i for i, k in enumerate(VALIDATION_KEYS)}
    sums = np.zeros((len(VALIDATION_KEYS), 2))
    gt = torch.full((1, 8, 8), 10.0)
    teacher = torch.zeros(1, 4, 4)  # network resolution: half the pixels have a D_pp
    teacher[:, :2] = 12.0
    student = torch.full((1, 8, 8), 9.0)
    Trainer._teacher_metrics(sums, index, teacher, gt, student, gt > 0)
    value = {k: sums[i, 0] / sums[i, 1] for k, i in index.items() if sums[i, 1]}
    assert value == pytest.approx(
        {
            "teacher/coverage": 0.5,
            "teacher/abs_rel": 0.2,
            "teacher/ratio": 10 / 12,
            "teacher/student_abs_rel": 0.1,
        }
    )


def test_validation_measures_the_teacher_where_there_is_ground_truth(data):
    train, val = data
    # an untrained pose net moves less than loss.min_translation (no teacher depth at all:
    # coverage 0); without the gate and M_cert its random flow gives depths to measure
    assert Trainer(config(), train, val).validate()["teacher/coverage"] == 0
    result = Trainer(config("loss.min_translation=0", "loss.certainty_mask=false"), train, val)
    result = result.validate()
    assert 0 < result["teacher/coverage"] <= 1
    assert result["teacher/abs_rel"] > 0 and result["teacher/ratio"] > 0
    assert result["teacher/student_abs_rel"] > 0
    no_teacher = Trainer(config("model.teacher=false"), train, val).validate()
    assert not any(k.startswith("teacher/") for k in no_teacher)


def test_the_selection_l_homo_never_reads_an_empty_flat_mask(data):
    """An untrained student's depth has no road: M_flat is empty and L_homo would read 0."""
    train, val = data
    trainer = Trainer(config("loss.flat.prior_fallback=0"), train, val)
    batch = collate([val[0], val[1]])
    with torch.no_grad():
        on_flat = trainer.model(batch, SELECTION_STAGE).terms["homo"]
    assert float(on_flat) == 0.0  # what a selection on M_flat would have called perfect
    assert trainer.validate()["homo"] > 0.01
