"""monopp.benchmark: parity check, path choice, result schema and report, at tiny sizes.

The real measurement (ResNet-50 at 640x192) takes minutes; these tests run the same code on
ResNet-18 networks at 64x128 with one or two rounds, so they check what is computed and
written, never how fast anything is.
"""

import json
import math

import pytest
import torch
from torch import nn

from monopp.benchmark import Settings, main, run_benchmark
from monopp.deploy.paths import (
    auto_paths,
    cpu_has_bf16,
    fold_batchnorm,
    median_relative_difference,
    prepare_path,
    probe_images,
    select_path,
)
from monopp.perf.inference import (
    BASELINE,
    PathCandidate,
    baseline_forward,
    best_path,
    check_parity,
    stand_in_student,
)
from monopp.perf.report import evaluate_targets, format_report, markdown
from monopp.perf.training import (
    BaselineStep,
    make_runners,
    monopp_config,
    paired_ratio,
    peak_step_memory,
    synthetic_batch,
    time_round_robin,
)

H, W = 64, 128


@pytest.fixture(scope="module")
def student():
    return stand_in_student(18, H, W)


@pytest.fixture(scope="module")
def probe():
    return probe_images(H, W, seed=3)


def test_median_relative_difference_is_exact():
    reference = torch.linspace(1.0, 50.0, 100, dtype=torch.float64).reshape(1, 1, 10, 10)
    assert median_relative_difference(reference, reference) == 0.0
    assert math.isclose(median_relative_difference(reference * 1.004, reference), 0.004)
    with pytest.raises(ValueError, match="shapes differ"):
        median_relative_difference(reference[..., :5], reference)


def test_the_stand_in_student_predicts_spread_depths(student, probe):
    with torch.inference_mode():
        depth = student(probe)
    assert torch.isfinite(depth).all()
    low, median, high = torch.quantile(depth.flatten(), torch.tensor([0.05, 0.5, 0.95]))
    assert 1.0 < low < median < high < 80.0 and 4.0 < median < 30.0  # spread, not pinned
    assert high / low > 4


def test_folded_batchnorm_is_the_same_function(student, probe):
    folded = fold_batchnorm(student)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in folded.modules())
    assert any(isinstance(m, nn.BatchNorm2d) for m in student.modules())  # a copy was folded
    with torch.inference_mode():
        assert torch.allclose(folded(probe), student(probe), rtol=1e-5)


def test_parity_check_accepts_close_paths_and_flags_a_wrong_one(student, probe):
    candidates = {
        name: PathCandidate(name, name, prepare_path(student, name))
        for name in ("fp32", "fp32_cl", "bf16_cl")
    }
    candidates["off_by_2pc"] = PathCandidate("x", "x", lambda x: 1.02 * student(x))
    parity = check_parity(candidates, student, probe)
    assert parity["fp32"]["rel_diff"] == 0.0
    assert parity["fp32_cl"]["rel_diff"] < 1e-5
    assert parity["bf16_cl"]["rel_diff"] < 0.01
    assert math.isclose(parity["off_by_2pc"]["rel_diff"], 0.02, rel_tol=1e-4)
    assert parity["off_by_2pc"]["max_rel_diff"] >= parity["off_by_2pc"]["rel_diff"]


def test_the_baseline_computes_every_scale_and_the_same_depth(student, probe):
    calls = []
    hook = student.depth_decoder.heads["3"].register_forward_hook(lambda *a: calls.append(1))
    try:
        with torch.inference_mode():
            depth = baseline_forward(student)(probe)
            assert calls and torch.allclose(depth, student(probe))
            calls.clear()
            student(probe)
            assert not calls  # the deployed forward skips scales 1-3
    finally:
        hook.remove()


def test_best_path_is_the_fastest_valid_one():
    paths = {
        "a": {"ms": 10.0, "valid": False},
        "b": {"ms": 20.0, "valid": True},
        "c": {"ms": 15.0, "valid": True},
        "d": {"ms": None, "valid": True},
    }
    assert best_path(paths) == "c"
    assert best_path({"a": {"ms": 1.0, "valid": False}}) is None


def test_auto_picks_the_first_valid_path_and_falls_back_to_fp32(student, probe):
    runner, tried = select_path(student, probe=probe)
    assert runner.path.name == auto_paths("cpu")[0]
    assert runner.path.name == ("bf16_cl" if cpu_has_bf16() else "fp32_cl")
    assert tried[runner.path.name] <= 0.01
    runner, tried = select_path(student, probe=probe, tolerance=0.0)
    assert runner.path.name == "fp32" and list(tried)[-1] == "fp32"
    runner, tried = select_path(student, "fp32")
    assert runner.path.name == "fp32" and tried == {"fp32": 0.0}
    with pytest.raises(ValueError, match="runs on cuda"):
        prepare_path(student, "fp16_cl")


def test_the_default_path_stays_within_1pc_of_fp32_on_other_frames(student):
    runner, _ = select_path(student)  # probe: a rendered frame of seed 0
    frames = probe_images(H, W, seed=7, count=3)  # other streets
    with torch.inference_mode():
        assert median_relative_difference(runner(frames), student(frames)) <= 0.01
        assert runner(frames).dtype == torch.float32


def test_paired_ratio_is_the_median_of_the_rounds_ratios():
    # a slow spell in round 2 doubles both times: the ratio of medians would say 1.5
    assert paired_ratio([2.0, 4.0, 2.0], [1.0, 2.0, 1.0]) == 2.0
    assert paired_ratio([3.0, 6.0, 3.0], [1.0, 2.0, 2.0]) == 3.0


def test_round_robin_times_every_call_in_turn():
    order = []
    times = time_round_robin({"a": lambda: order.append("a"), "b": lambda: order.append("b")}, 3)
    assert order == ["a", "b"] * 4  # one warm-up round, then three timed
    assert {k: len(v) for k, v in times.items()} == {"a": 3, "b": 3}


def test_baseline_step_and_peak_memory():
    torch.manual_seed(0)
    batch = synthetic_batch(H, W, 1)
    net = BaselineStep(18, 18)
    loss = net(batch)
    assert loss.dim() == 0 and torch.isfinite(loss)
    peak = peak_step_memory(lambda: net(batch).backward())
    assert peak is not None and peak > sum(p.numel() * 4 for p in net.parameters())  # grads


@pytest.mark.parametrize("kind", ["stage3", "stage3_bf16"])
def test_stage3_steps_train_the_student_only(kind):
    cfg = monopp_config(H, W, 18, 18, 18)
    runners = make_runners(cfg, kinds=(kind,))
    model = runners[kind].module
    assert model.cfg.model.frozen_teacher_precision == ("bf16" if kind.endswith("bf16") else "fp32")
    before = {k: v.clone() for k, v in model.state_dict().items() if "flowscale" in k}
    runners[kind].step(synthetic_batch(H, W, 1))
    assert model.teacher_frozen
    after = model.state_dict()
    assert all(torch.equal(v, after[k]) and v.dtype == after[k].dtype for k, v in before.items())


@pytest.mark.parametrize("kind", ["stage1_amp", "stage3_amp"])
def test_mixed_precision_steps_run_the_networks_in_bf16(kind):
    """The amp kinds are the trainer's train.precision=bf16 step: same draw, the photometric
    terms equal to bf16 rounding, networks channels-last, float32 master weights."""
    cfg = monopp_config(H, W, 18, 18, 18)
    fp32 = kind.removesuffix("_amp")
    runners = make_runners(cfg, kinds=(fp32, kind))
    batch = synthetic_batch(H, W, 1)
    model = runners[kind].module
    convs = [m for m in model.modules() if isinstance(m, nn.Conv2d) and m.kernel_size != (1, 1)]
    assert convs and all(c.weight.is_contiguous(memory_format=torch.channels_last) for c in convs)
    stage = cfg.schedule.warmup if kind == "stage1_amp" else cfg.schedule.distill
    with torch.no_grad():
        ref = runners[fp32].module(batch, stage).terms
        with torch.autocast("cpu", dtype=torch.bfloat16):
            amp = model(batch, stage).terms
    # the continuous terms agree to bf16 rounding; L_homo is left out: its M_flat is a
    # threshold on the normals of an untrained, nearly constant depth, which rounding flips
    for term in ("mono", "smooth_disp"):
        assert float(amp[term]) == pytest.approx(float(ref[term]), rel=0.01), term
    seen = []
    hook = convs[0].register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    loss = runners[kind].step(batch)
    hook.remove()
    assert seen == [torch.bfloat16] and math.isfinite(loss)  # the runner's step is autocast
    assert model.cfg.model.frozen_teacher_precision == ("bf16" if kind == "stage3_amp" else "fp32")
    trained = [p for g in runners[kind].optimizer.param_groups for p in g["params"]]
    assert all(p.dtype == torch.float32 and p.grad is not None for p in trained[:5])


TINY = Settings.quick(
    height=H,
    width=W,
    demo_height=H,
    demo_width=W,
    repeats=1,
    repeats_b8=1,
    batch=2,
    train_repeats=1,
    loader_workers=0,
    loader_batch=2,
    loader_batches=2,
    loader_synthetic_size=(96, 320),
    layers=(18, 18, 18),
    peak_n=128,
    peak_repeats=2,
)


@pytest.fixture(scope="module")
def tiny_result(tmp_path_factory):
    empty = tmp_path_factory.mktemp("no_shared")  # no KITTI frames: the synthetic fallback
    from dataclasses import replace

    return run_benchmark(replace(TINY, shared=str(empty), threads=1), quiet=True)


def test_a_quick_run_has_the_documented_json(tiny_result):
    r = json.loads(json.dumps(tiny_result))  # JSON-serialisable
    assert {"machine", "inference", "train", "loader", "targets"} <= set(r)
    assert r["machine"]["cores"] >= 1 and "cpu_bf16" in r["machine"]
    inf = r["inference"]
    assert inf["baseline_ms"] > 0 and inf["best_path"] in inf["paths"]
    for name, p in inf["paths"].items():
        assert p["ms"] > 0 and p["ratio"] == pytest.approx(inf["baseline_ms"] / p["ms"]), name
        # (one round here: the median of the rounds' ratios is that round's ratio)
        assert 0 <= p["rel_diff"] and p["valid"] == (p["rel_diff"] <= 0.01)
        assert p["images_per_s_b8"] == pytest.approx(2000 / p["ms_b8"])
    assert {"fp32", "fp32_cl", "bf16_cl", "onnxruntime"} <= set(inf["paths"])
    assert BASELINE not in inf["paths"] and "compile_fp32_cl" in inf["skipped"]
    assert inf["best_ratio"] == inf["paths"][inf["best_path"]]["ratio"]
    assert inf["infer_default"] == auto_paths("cpu")[0]
    train = r["train"]
    from monopp.deploy.paths import cpu_has_bf16

    # timed where bf16 is native
    bf16 = ("stage3_bf16", "stage1_amp", "stage3_amp") if cpu_has_bf16() else ()
    assert ("stage3_bf16_ratio" in train) == bool(bf16)
    assert ("stage1_amp_ratio" in train) == bool(bf16) == ("amp" in train)
    for stage in ("stage1", "stage3", *bf16):
        assert train[f"{stage}_ratio"] == pytest.approx(
            train[f"{stage}_step_s"] / train["baseline_step_s"]
        )
        assert train["peak_mib"][stage] > 0
    for stage in ("stage1", "stage3"):
        if bf16:  # the fp32 stage's time / the mixed-precision one's, in the same round
            assert train[f"{stage}_amp_speedup"] == pytest.approx(
                train[f"{stage}_step_s"] / train[f"{stage}_amp_step_s"]
            )
            assert f"{stage}_amp_overhead" not in train  # bf16 FLOPs are not fp32 FLOPs
    for stage in ("stage1", "stage3"):
        assert train["flops_ratio"][stage] > 1
    assert train["flops_ratio"]["stage1"] > train["flops_ratio"]["stage3"]
    loader = r["loader"]
    assert loader["samples_per_s"] > 0 and "synthetic" in loader["source"]
    assert loader["ratio_to_training"] == pytest.approx(
        loader["samples_per_s"] / loader["training_samples_per_s"]
    )
    assert set(r["targets"]) == {
        "fp32_efficiency",
        "stage1_overhead",
        "stage3_overhead",
        "inference_best_ratio",
        "stage1_ratio",
        "stage3_ratio",
        "loader_ratio",
        "peak_vs_plain_gemm",
    } | {f"{k}_ratio" for k in bf16}
    if bf16:  # the mixed-precision bounds, reported, not "done when"
        assert r["targets"]["stage1_amp_ratio"]["target"] == "<= 1.3"
        assert r["targets"]["stage3_amp_ratio"]["target"] == "<= 0.8"
    done = {n for n, t in r["targets"].items() if t["done_when"]}
    assert done == {
        "fp32_efficiency", "stage1_overhead", "stage3_overhead", "loader_ratio",
        "peak_vs_plain_gemm",
    }  # fmt: skip


def test_a_quick_run_has_the_efficiency_and_overhead_keys(tiny_result):
    r = json.loads(json.dumps(tiny_result))
    peaks = r["machine"]["peak_gflops"]
    assert set(peaks) == {"fp32", "bf16"}
    assert isinstance(peaks["fp32"], float) and math.isfinite(peaks["fp32"]) and peaks["fp32"] > 0
    if cpu_has_bf16():
        assert isinstance(peaks["bf16"], float) and peaks["bf16"] > 0
    else:
        assert peaks["bf16"] is None
    assert r["machine"]["peak_gemm"]["n"] == 128 and r["machine"]["peak_gemm"]["threads"] == 1
    kernels = r["machine"]["peak_gemm"]["kernels"]["fp32"]
    assert peaks["fp32"] == max(kernels["mm"], kernels["conv1x1"])
    check = r["machine"]["peak_check"]
    assert check["ratio"] == pytest.approx(peaks["fp32"] / check["numpy_fp32_gflops"])
    inf = r["inference"]
    assert inf["gflop_per_image"] > 0
    assert inf["baseline_gflop_per_image"] > inf["gflop_per_image"]  # 4 decoder scales, not 1
    for name, p in inf["paths"].items():
        assert p["precision"] in ("fp32", "bf16"), name
        peak = peaks[p["precision"]]
        if peak is None:
            assert p["efficiency"] is None and p["efficiency_b8"] is None
            continue
        # achieved FLOP/s of the deployed forward over the peak of the path's precision
        achieved = inf["gflop_per_image"] / (p["ms"] / 1000)
        assert p["efficiency"] == pytest.approx(achieved / peak), name
        achieved_b2 = 2 * inf["gflop_per_image"] / (p["ms_b8"] / 1000)
        assert p["efficiency_b8"] == pytest.approx(achieved_b2 / peak), name
    assert inf["paths"]["bf16_cl"]["precision"] == "bf16"
    assert inf["paths"]["onnxruntime"]["precision"] == "fp32"
    assert inf["fp32_path"] == best_path(inf["paths"], "fp32")
    assert isinstance(inf["fp32_efficiency"], float) and inf["fp32_efficiency"] > 0
    assert inf["fp32_efficiency"] == inf["paths"][inf["fp32_path"]]["efficiency"]
    assert inf["best_efficiency"] == inf["paths"][inf["best_path"]]["efficiency"]
    assert inf["baseline_efficiency"] > 0
    train = r["train"]
    for stage in ("stage1", "stage3"):
        value = train[f"{stage}_overhead"]
        assert isinstance(value, float) and value > 0
        assert value == pytest.approx(train[f"{stage}_ratio"] / train["flops_ratio"][stage])
    for t in r["targets"].values():
        assert isinstance(t["value"], float) and isinstance(t["met"], bool)
        assert isinstance(t["done_when"], bool)


def test_the_report_and_markdown_name_every_path(tiny_result):
    text = "\n".join(format_report(tiny_result))
    md = markdown(tiny_result, "python -m monopp.benchmark --quick")
    for name in tiny_result["inference"]["paths"]:
        assert name in text and f"| {name} |" in md
    assert "stage 3 (teacher frozen)" in md and "Measured with `python -m" in md
    assert "GEMM peak" in text and "% peak b1" in md and "overhead" in md
    assert "reported only, superseded by" in text
    assert "\n\n| path |" in md  # a table starts after a blank line
    targets = evaluate_targets(tiny_result)
    assert targets["stage1_ratio"]["target"] == "<= 2.3"


def test_cli_rewrites_a_saved_run_and_refuses_bad_arguments(tiny_result, tmp_path, capsys):
    saved = tmp_path / "run.json"
    saved.write_text(json.dumps(tiny_result))
    assert main(["--from-json", str(saved), "--markdown", str(tmp_path / "b.md")]) == 0
    out = capsys.readouterr().out
    assert "fastest valid path" in out and (tmp_path / "b.md").read_text().startswith("machine")
    with pytest.raises(SystemExit) as exit_:
        main(["--sections", "inference,gpu"])
    assert exit_.value.code == 2
    assert "unknown ['gpu']" in capsys.readouterr().err
