"""scripts/distill_branch.py: stage-3 variants from one end-of-stage-2 checkpoint."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from script_modules import script_module

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "configs" / "synthetic_tiny.yaml"


@pytest.fixture(scope="module")
def branch():
    with script_module("distill_branch") as module:
        yield module


def _data(tmp_path):
    data = tmp_path / "synthetic"
    return [f"data.data_path={data}", f"data.splits_dir={data / 'splits'}",
            "data.synthetic.sequences=3", "data.synthetic.frames=4", "model.num_scales=1",
            "train.device=cpu"]  # fmt: skip


def _train(tmp_path, max_steps):
    run = tmp_path / f"base{max_steps}"
    cmd = [sys.executable, "-m", "monopp.train", "--config", str(TINY), "--run-dir", str(run),
           f"train.max_steps={max_steps}", *_data(tmp_path)]  # fmt: skip
    subprocess.run(cmd, check=True, cwd=REPO, timeout=600, capture_output=True)
    return run / "checkpoints" / "last.pt"


def _adam_steps(checkpoint):
    state = torch.load(checkpoint, map_location="cpu", weights_only=False)["optimizer"]["state"]
    return {int(v["step"]) for v in state.values()}


@pytest.mark.slow
def test_variants_branch_from_the_same_checkpoint(branch, tmp_path, capsys):
    checkpoint = _train(tmp_path, 2)  # one step an epoch: the end of stage 2
    out = tmp_path / "branch"
    argv = ["--checkpoint", str(checkpoint), "--out", str(out),
            "--variant", "paper:",
            "--variant", "logmed:loss.consist_form=log_median,optim.keep_state_at_freeze=true",
            *_data(tmp_path)]  # fmt: skip
    assert branch.main(argv) == 0
    rows = json.loads((out / "branch.json").read_text())["rows"]
    assert [r["variant"] for r in rows] == ["paper", "logmed"]
    for r in rows:
        assert 0 < r["ratio"] < 100 and 0 <= r["metric_abs_rel"]
    # each trained exactly the distillation epoch after the checkpoint
    for name in ("paper", "logmed"):
        log = (out / name / "train_log.jsonl").read_text().splitlines()
        assert [json.loads(line)["stage"] for line in log] == ["distill"]
    # a fresh Adam at the freeze has one step; the carried one counts all three
    assert _adam_steps(out / "paper" / "checkpoints" / "last.pt") == {1}
    assert _adam_steps(out / "logmed" / "checkpoints" / "last.pt") == {3}
    assert "| logmed | loss.consist_form=log_median" in (out / "branch.md").read_text()
    # a change that acts before the freeze is refused, naming the field
    capsys.readouterr()
    bad = ["--checkpoint", str(checkpoint), "--out", str(tmp_path / "bad"),
           "--variant", "lr:optim.learning_rate=0.1", *_data(tmp_path)]  # fmt: skip
    assert branch.main(bad) == 1
    assert "optim.learning_rate" in capsys.readouterr().err
    # a checkpoint inside stage 2 is not a branch point
    early = _train(tmp_path, 1)
    argv = ["--checkpoint", str(early), "--out", str(tmp_path / "early"), "--variant", "a:",
            *_data(tmp_path)]  # fmt: skip
    assert branch.main(argv) == 1
    assert "not at the start of the distillation stage" in capsys.readouterr().err


def test_variant_syntax_is_checked(branch):
    assert branch.parse_variant("a:x.y=1,z.w=2") == ("a", ["x.y=1", "z.w=2"])
    assert branch.parse_variant("paper:") == ("paper", [])
    for text in ("nocolon", ":x=1", "a:x"):
        with pytest.raises(ValueError, match="--variant"):
            branch.parse_variant(text)


def test_only_fields_that_act_after_the_freeze_may_differ(branch):
    from monopp.config import load_config

    base = load_config([str(TINY)])
    same_stages = load_config([str(TINY)], ["schedule.distill.consist=0.1", "train.seed=3"])
    assert branch.check_branch(base, same_stages) == []
    earlier = load_config([str(TINY)], ["loss.cert_flow_px=2.0", "optim.learning_rate=1e-3"])
    assert branch.check_branch(base, earlier) == ["loss.cert_flow_px", "optim.learning_rate"]
    assert branch.check_branch(base, earlier, ("loss.cert_flow_px",)) == ["optim.learning_rate"]
