"""The weight average (optim.ema_decay): a shadow copy of the student and the pose net.

The average after n updates is a closed-form recursion of the weights it saw, with the decay
``min(d, (1 + k) / (10 + k))`` at update k; training never reads it (the trained weights of a
run with it equal those of a run without, bit for bit); validation, the checkpoint readers
and a resume use it as documented.
"""

import pytest
import torch
from conftest import TINY_CONFIG
from synthetic_samples import SceneSamples
from torch import nn

from monopp.batch import collate
from monopp.config import ConfigError, load_config
from monopp.deploy.model import load_depth_model
from monopp.evaluation.pose import load_pose_model
from monopp.trainer import Trainer
from monopp.utils.checkpoint import CheckpointError, checkpoint_weights
from monopp.utils.ema import EMA_NETWORKS, WeightAverage, warm_decay


class _Nets(nn.Module):
    """The three submodules WeightAverage reads, as small as can be."""

    def __init__(self):
        super().__init__()
        self.mono_encoder = nn.Linear(2, 2)
        self.depth_decoder = nn.BatchNorm1d(2)
        self.pose_net = nn.Linear(2, 1, bias=False)
        self.teacher = nn.Linear(2, 2)  # not averaged


def test_the_warm_decay_is_the_documented_closed_form():
    assert warm_decay(0.99, 0) == pytest.approx(1 / 10)
    assert warm_decay(0.99, 5) == pytest.approx(6 / 15)
    assert warm_decay(0.99, 1000) == 0.99  # (1001 / 1010) > 0.99: the decay itself
    assert warm_decay(0.5, 3) == pytest.approx(4 / 13)  # still warming: under 0.5
    assert warm_decay(0.5, 20) == 0.5


def test_the_average_follows_the_recursion_of_the_weights_it_saw():
    nets = _Nets()
    ema = WeightAverage(nets, 0.9)
    w = nets.pose_net.weight
    expected = None
    for k, value in enumerate([1.0, 3.0, -2.0, 5.0, 0.5, 4.0, 4.0, -1.0, 2.0, 7.0, 1.0, 0.0]):
        with torch.no_grad():
            w.fill_(value)
        ema.update()
        # the first update copies; update k (1-based count n = k) lerps with 1 - d_k
        if expected is None:
            expected = value
        else:
            d = min(0.9, (1 + k) / (10 + k))
            expected = d * expected + (1 - d) * value
    averaged = ema.weights()["pose_net.weight"]
    assert torch.allclose(averaged, torch.full_like(averaged, expected), atol=1e-6)
    assert ema.updates == 12


def test_only_the_shipped_networks_are_averaged_and_counters_are_copied():
    nets = _Nets()
    ema = WeightAverage(nets, 0.99)
    assert {k.split(".")[0] for k in ema.weights()} == set(EMA_NETWORKS)
    nets.train()
    for _ in range(3):
        nets.depth_decoder(torch.randn(4, 2))  # BN statistics and num_batches_tracked move
        ema.update()
    tracked = ema.weights()["depth_decoder.num_batches_tracked"]
    assert tracked.dtype == torch.long and int(tracked) == 3  # a count, not an average


def test_swapped_in_runs_the_average_and_gives_the_trained_weights_back():
    nets = _Nets()
    ema = WeightAverage(nets, 0.5)
    ema.update()
    with torch.no_grad():
        nets.mono_encoder.weight.add_(1.0)
    trained = nets.mono_encoder.weight.detach().clone()
    param = nets.mono_encoder.weight
    with ema.swapped_in():
        assert nets.mono_encoder.weight is param  # the same parameter (optimiser state)
        assert torch.equal(param, ema.weights()["mono_encoder.weight"])
        assert not torch.equal(param, trained)
    assert torch.equal(nets.mono_encoder.weight, trained)


def test_a_decay_outside_the_open_interval_is_refused_by_name():
    for bad in ("1.0", "-0.1"):
        with pytest.raises(ConfigError, match="optim.ema_decay"):
            load_config([TINY_CONFIG], [f"optim.ema_decay={bad}"])
    with pytest.raises(ValueError, match="ema_decay"):
        WeightAverage(_Nets(), 0.0)


# ---------------------------------------------------------------------------- the trainer
def _trainer(*extra: str) -> Trainer:
    cfg = load_config([TINY_CONFIG], [
        "model.num_scales=1",
        "optim.learning_rate=1e-3",
        "schedule.warmup.epochs=0",
        "schedule.homography.homo=1.0",
        "loss.flat.prior_fallback=0.3",
        *extra,
    ])
    torch.manual_seed(0)
    return Trainer(cfg, SceneSamples(n=2), val_set=SceneSamples(n=2, first_seed=5))


def _steps(trainer: Trainer, n: int) -> None:
    data = trainer.train_set
    for _ in range(n):
        assert not trainer.train_step(collate([data[0], data[1]])).skipped


@pytest.fixture(scope="module")
def runs():
    """The same two steps without and with an average (decay 0.9)."""
    plain, averaged = _trainer(), _trainer("optim.ema_decay=0.9")
    _steps(plain, 2), _steps(averaged, 2)
    return plain, averaged


def _key(weights: dict, prefix: str) -> str:
    return next(k for k, v in weights.items() if k.startswith(prefix) and v.is_floating_point())


def test_training_is_the_same_with_and_without_the_average(runs):
    plain, averaged = runs
    for (name, a), b in zip(plain.model.state_dict().items(), averaged.model.state_dict().values(),
                            strict=True):
        assert torch.equal(a, b), name
    # and the average is not the trained weights (two steps of 1e-3 moved them)
    key = _key(averaged.ema.weights(), "depth_decoder.")
    assert not torch.equal(averaged.ema.weights()[key], averaged.model.state_dict()[key])


def test_validation_scores_the_average_and_gives_the_trained_weights_back(runs):
    plain, averaged = runs
    scored = averaged.validate()
    for a, b in zip(plain.model.parameters(), averaged.model.parameters(), strict=True):
        assert torch.equal(a, b)
    # the same validation of a model that holds the averaged weights as its own
    trained = {k: v.clone() for k, v in plain.model.state_dict().items()}
    plain.model.load_state_dict({**trained, **averaged.ema.weights()})
    try:
        expected = plain.validate()
    finally:
        plain.model.load_state_dict(trained)
    assert scored.keys() == expected.keys() and "median/abs_rel" in scored
    for k, v in expected.items():
        assert scored[k] == pytest.approx(v, rel=1e-5, abs=1e-7), k
    assert scored != plain.validate()  # the trained weights score otherwise


def test_the_readers_take_the_average_by_default_and_the_trained_weights_on_request(
    runs, tmp_path
):
    _, trainer = runs
    path = trainer.save(tmp_path / "last.pt")
    averaged, raw = trainer.ema.weights(), trainer.model.state_dict()
    key, pose_key = _key(averaged, "depth_decoder."), _key(averaged, "pose_net.")
    for weights, source, which in (("auto", averaged, "ema"), ("ema", averaged, "ema"),
                                   ("raw", raw, "raw")):
        model, _ = load_depth_model(path, weights=weights)
        assert model.checkpoint_info["weights"] == which
        assert torch.equal(model.state_dict()[key], source[key])
        net, _ = load_pose_model(path, weights=weights)
        assert torch.equal(net.state_dict()[pose_key[len("pose_net."):]], source[pose_key])


def test_a_resume_continues_the_average_from_its_count(runs, tmp_path):
    _, run = runs
    saved = {k: v.clone() for k, v in run.ema.weights().items()}
    resumed = _trainer("optim.ema_decay=0.9")
    resumed.load(run.save(tmp_path / "mid.pt"))
    assert resumed.ema.updates == run.ema.updates == 2
    _steps(resumed, 1)
    # update number 3 after two: a lerp with 1 - d_2 (a reset count would copy instead)
    d = warm_decay(0.9, 2)
    trained = resumed.model.state_dict()
    for k, v in resumed.ema.weights().items():
        if v.is_floating_point():
            assert torch.allclose(v, d * saved[k] + (1 - d) * trained[k], atol=1e-6), k


def test_asking_for_the_average_of_a_run_without_one_names_the_key(runs, tmp_path):
    path = runs[0].save(tmp_path / "plain.pt")
    with pytest.raises(CheckpointError, match="optim.ema_decay"):
        load_depth_model(path, weights="ema")
    model, _ = load_depth_model(path)  # auto: the trained weights
    assert model.checkpoint_info["weights"] == "raw"
    with pytest.raises(CheckpointError, match="weights 'best'"):
        checkpoint_weights({"model": {}}, path, "best")


def test_the_export_cli_refuses_an_average_the_checkpoint_lacks(runs, tmp_path, capsys):
    from monopp.export import main

    path = runs[0].save(tmp_path / "plain.pt")
    onnx = tmp_path / "m.onnx"
    assert main(["--checkpoint", str(path), "--output", str(onnx), "--weights", "ema"]) == 2
    assert "optim.ema_decay" in capsys.readouterr().err
    assert not onnx.exists()
