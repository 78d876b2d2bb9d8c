"""scripts/gpu_check.py on a CPU: the smoke variant of the GPU readiness check."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "gpu_check.py"


def _module():
    spec = importlib.util.spec_from_file_location("gpu_check", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


gpu_check = _module()


@pytest.mark.parametrize("steps", [2, 3, 7, 20])
@pytest.mark.parametrize("batch", [1, 2, 5, 12])
def test_dataset_shape_gives_exactly_the_steps(steps, batch):
    sequences, frames = gpu_check.dataset_shape(steps, batch)
    items = sequences * (frames - 2)
    assert 3 <= frames <= gpu_check.MAX_FRAMES
    assert items // batch == steps  # the loader drops the last partial batch


def _step(stage, step, loss=0.5, skipped=False):
    return {"step": step, "stage": stage, "seconds": 0.1, "loader_wait": 0.01, "loss": loss,
            "terms": {}, "skipped": skipped, "bad_terms": [], "peak_mib": 100.0}  # fmt: skip


def _driver(steps):
    args = gpu_check.parse_args(["--device", "cpu", "--steps", "2", "--precisions", "fp32"])
    driver = gpu_check.Driver(args)
    validations = [{"seconds": 0.1, "values": {"mono": 0.1}}] * 3
    driver.results["train_fp32"] = {"rc": 0, "steps": steps, "validations": validations}
    driver.results["resume"] = {"equal": True, "first_equal": True, "saved_step": 3}
    ran = {"rc": 0, "finite": True, "frames": 6, "path": "fp32", "seconds": 1.0}
    driver.results["inference"] = {"auto": ran, "fp32": ran, "auto_vs_fp32_median_rel": 0.0}
    driver.results["export"] = {"rc": 0, "bytes": 2**20, "seconds": 1.0}
    return driver


def test_report_passes_a_clean_run_and_flags_a_nonfinite_loss():
    clean = [_step(s, 2 * i + k + 1) for i, s in enumerate(gpu_check.STAGES) for k in range(2)]
    text, ok = gpu_check.report(_driver(clean))
    assert ok and "| fp32 | homography | 2/2 |" in text, text
    broken = [dict(s) for s in clean]
    broken[3]["loss"] = math.nan
    text, ok = gpu_check.report(_driver(broken))
    assert not ok and "| fp32 | homography | 2/2 | 100 | 10 | 100 | NO |" in text, text
    short = clean[:-1]  # a stage that did not run all its steps
    text, ok = gpu_check.report(_driver(short))
    assert not ok and "| fp32 | distill | 1/2 |" in text
    driver = _driver(clean)
    driver.results["resume"] = {"equal": False, "first_equal": False, "saved_step": 3}
    text, ok = gpu_check.report(driver)
    assert not ok and "first resumed step loss DIFFERENT" in text


def _run(tmp_path, *extra, timeout=600):
    out = tmp_path / "check"
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--device", "cpu", "--out", str(out), *extra],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    seconds = time.perf_counter() - start
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout, json.loads((out / "gpu_check.json").read_text()), seconds


def _check_training(stdout, res, precision, steps):
    for stage in gpu_check.STAGES:
        assert f"| {precision} | {stage} | {steps}/{steps} |" in stdout, stdout
    run = res[f"train_{precision}"]
    assert run["rc"] == 0
    assert [s["stage"] for s in run["steps"]] == [s for s in gpu_check.STAGES for _ in range(steps)]
    assert all(math.isfinite(s["loss"]) for s in run["steps"])
    assert len(run["validations"]) == 3


def test_cpu_smoke_trains_resumes_infers_and_exports(tmp_path):
    stdout, res, _ = _run(tmp_path, "--steps", "2", "--size", "64x64", "--precisions", "fp32")
    _check_training(stdout, res, "fp32", 2)
    resume = res["resume"]
    # the checkpoint sits mid-stage 2 (step 3 of 6): the resumed run redoes steps 4-6 exactly
    assert resume["saved_step"] == 3 and resume["compared_steps"] == 3
    assert resume["first_equal"] and resume["max_rel_diff"] == 0.0
    assert resume["weights_max_abs_diff"] == 0.0 and resume["equal"]
    assert res["inference"]["fp32"]["finite"] and res["inference"]["auto"]["finite"]
    assert res["export"]["rc"] == 0 and res["export"]["bytes"] > 1e6
    assert "all checks passed" in stdout


@pytest.mark.slow
def test_cpu_smoke_with_bf16_and_the_benchmark(tmp_path):
    stdout, res, _ = _run(
        tmp_path, "--steps", "2", "--size", "64x64", "--precisions", "fp32,bf16", "--benchmark",
        timeout=1500,
    )  # fmt: skip
    _check_training(stdout, res, "fp32", 2)
    _check_training(stdout, res, "bf16", 2)
    assert res["benchmark"]["rc"] == 0


def test_fp16_on_a_cpu_is_refused_with_a_reason():
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--device", "cpu", "--precisions", "fp32,fp16"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "fp16 needs CUDA" in proc.stderr
