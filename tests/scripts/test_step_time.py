"""scripts/step_time.py: a config's training steps timed under several override sets."""

import json
import re
from pathlib import Path

import pytest
from script_modules import script_module

from monopp.config import load_config
from monopp.data.synthetic import ensure_dataset

REPO = Path(__file__).resolve().parents[2]
TINY = str(REPO / "configs" / "synthetic_tiny.yaml")


@pytest.fixture(scope="module")
def st():
    with script_module("step_time") as module:
        yield module


@pytest.fixture(scope="module")
def data_args(tmp_path_factory):
    data = tmp_path_factory.mktemp("step_time") / "synthetic"
    args = [f"data.data_path={data}", f"data.splits_dir={data / 'splits'}", "model.num_scales=1"]
    ensure_dataset(load_config([TINY], args).data, quiet=True)
    return args


def test_every_variant_times_every_step_in_the_asked_stage(st, data_args, tmp_path):
    out = tmp_path / "t.json"
    rc = st.main([
        "--config", TINY, "--stage", "3", "--steps", "2", "--warmup", "1", "--threads", "1",
        "--variant", "plain=",
        "--variant", "gemm=train.conv_weight_grad=gemm,model.stack_sources=true",
        "--json", str(out), *data_args,
    ])  # fmt: skip
    assert rc == 0
    result = json.loads(out.read_text())
    assert result["variants"] == {
        "plain": [],
        "gemm": ["train.conv_weight_grad=gemm", "model.stack_sources=true"],
    }
    steps = result["steps"]
    assert set(steps) == {"plain", "gemm"}
    assert steps["plain"]["ratio_to_first"] == 1.0
    for s in steps.values():
        assert len(s["all_s"]) == 2 and all(t > 0 for t in s["all_s"])
        assert min(s["all_s"]) <= s["median_s"] <= max(s["all_s"])
    assert result["threads"] == 1 and result["stage"] == 3
    assert steps["plain"]["precision"] == "fp32"  # the schema's default, recorded per variant


@pytest.mark.slow  # ~25 s: two fresh interpreters training; the property is also test_host_memory's
def test_fresh_processes_time_a_process_wide_setting(st, data_args, tmp_path):
    out = tmp_path / "p.json"
    rc = st.main([
        "--config", TINY, "--stage", "2", "--steps", "3", "--warmup", "2", "--threads", "1",
        "--processes", "1",
        "--variant", "kept=train.keep_freed_memory=true",
        "--variant", "default=train.keep_freed_memory=false",
        "--json", str(out), *data_args,
    ])  # fmt: skip
    assert rc == 0
    result = json.loads(out.read_text())
    assert result["processes"] == 1 and result["threads"] == 1
    kept, default = result["steps"]["kept"], result["steps"]["default"]
    for s in (kept, default):
        assert len(s["all_s"]) == 3 and len(s["faults"]) == 3
    # in a process of its own each setting holds: once the heap has grown to its peak (a
    # step or two), the kept memory takes almost no fresh page a step (measured 1-5), while
    # glibc's default faults its buffers in again every step (13 800-74 000 measured)
    assert min(default["faults"]) > 10 * max(min(kept["faults"]), 100), (default, kept)


def test_a_failing_variant_process_is_named(st, data_args, capsys):
    rc = st.main([
        "--config", TINY, "--steps", "1", "--warmup", "0", "--processes", "1",
        "--variant", "bad=model.max_depth=-1", *data_args,
    ])  # fmt: skip
    assert rc == 2
    assert "--variant bad (round 1) failed" in capsys.readouterr().err


def test_env_entries_split_from_the_config_overrides(st):
    config, env = st.split_env(
        ["train.seed=1", "env:ONEDNN_MAX_CPU_ISA=AVX2", "env:EMPTY=", "model.num_scales=1"]
    )
    assert config == ["train.seed=1", "model.num_scales=1"]
    assert env == {"ONEDNN_MAX_CPU_ISA": "AVX2", "EMPTY": ""}


@pytest.mark.slow  # ~20 s: two fresh interpreters training
def test_an_env_entry_reaches_only_its_variant_s_processes(st, data_args, tmp_path):
    from monopp.deploy.paths import cpu_has_bf16

    if not cpu_has_bf16():
        pytest.skip("needs a CPU with native bf16: the cap must turn auto's bf16 into float32")
    out = tmp_path / "e.json"
    rc = st.main([
        "--config", TINY, "--steps", "1", "--warmup", "0", "--threads", "1", "--processes", "1",
        "--variant", "native=", "--variant", "avx2=env:ONEDNN_MAX_CPU_ISA=AVX2",
        "--json", str(out), "train.precision=auto", *data_args,
    ])  # fmt: skip
    assert rc == 0
    steps = json.loads(out.read_text())["steps"]
    assert steps["native"]["precision"] == "bf16" and steps["avx2"]["precision"] == "fp32"


def test_the_stage_maps_to_its_first_epoch(st):
    cfg = load_config([TINY], ["schedule.warmup.epochs=2", "schedule.homography.epochs=3"])
    assert [st.first_epoch_of_stage(cfg, s) for s in (1, 2, 3)] == [0, 2, 5]
    none = load_config([TINY], ["schedule.warmup.epochs=0"])
    with pytest.raises(st.StepTimeError, match="no warmup epoch"):
        st.first_epoch_of_stage(none, 1)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--variant", "a=train.seed"], "'train.seed' is not KEY=VALUE"),
        (["--variant", "=x=1"], "expected NAME=KEY=VALUE"),
        (["--variant", "a=", "--variant", "a="], "names must differ"),
        (["--variant", "a=", "stray"], "unknown argument 'stray'"),
        (["--variant", "a=model.no_such_key=1"], "--variant a: .*model.no_such_key"),
        (["--variant", "a=env:=1"], "--variant a: 'env:=1': expected env:VAR=VALUE"),
        (["--variant", "a=env:X=1"], "--variant a sets env:X: .* add --processes R"),
    ],
)
def test_bad_arguments_are_named(st, capsys, args, message):
    assert st.main(["--config", TINY, *args]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
