"""python -m monopp.train end to end on a generated synthetic dataset (the real loaders)."""

import json

import pytest
from conftest import CONFIGS, TINY_CONFIG

from monopp.train import main

TINY = [
    "data.synthetic.sequences=3",
    "data.synthetic.frames=4",
    "model.num_scales=1",
    "train.val_every_epochs=0",
]


@pytest.fixture()
def paths(tmp_path):
    data = tmp_path / "synthetic"
    return [f"data.data_path={data}", f"data.splits_dir={data / 'splits'}"], tmp_path / "run"


def test_train_writes_a_run_and_resumes(paths, capsys):
    data, run = paths
    args = ["--config", str(TINY_CONFIG), "--run-dir", str(run), *TINY, *data]
    assert main(args) == 0
    for name in ("config.yaml", "train_log.jsonl", "checkpoints/last.pt"):
        assert (run / name).is_file(), name
    assert not (run / "checkpoints" / "best.pt").exists()  # no validation: nothing to select
    log = [json.loads(line) for line in (run / "train_log.jsonl").read_text().splitlines()]
    # 1 training sequence x 2 targets = one batch of 2 per epoch, one epoch per stage.
    assert [r["stage"] for r in log] == ["warmup", "homography", "distill"]
    assert all(set(r) >= {"step", "epoch", "stage", "loss", "mono", "homo", "lr"} for r in log)
    # A second start in the same folder is refused, with the way out named.
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "already holds a run" in err and "--resume" in err and "Traceback" not in err
    # Resuming a finished run continues from its last checkpoint and does nothing more.
    assert main(["--resume", str(run)]) == 0
    assert "resuming" in capsys.readouterr().out
    # --resume with a different model is refused (a usage error), naming the field.
    assert (
        main(
            [
                "--resume",
                str(run),
                "--config",
                str(TINY_CONFIG),
                *TINY,
                *data,
                "model.flow_max=50",
            ]
        )
        == 2
    )
    assert "model.flow_max" in capsys.readouterr().err


def test_train_bad_paths_exit_2_with_one_line(tmp_path, capsys):
    missing = tmp_path / "nothing"
    args = [
        "--config",
        str(CONFIGS / "kitti_monopp.yaml"),
        f"data.data_path={missing}",
        f"data.splits_dir={missing}",
        "--run-dir",
        str(tmp_path / "run"),
    ]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(missing) in err[0]
    assert main(["--resume", str(tmp_path / "nope")]) == 2
    assert "neither a run folder nor a checkpoint" in capsys.readouterr().err
