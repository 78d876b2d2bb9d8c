"""Efficiency against the machine's GEMM peak, and the training overhead, on hand-made numbers.

Only the GEMM peak functions time anything (64x64 matrices); everything else is arithmetic.
"""

import math

import pytest
import torch

from monopp.deploy.paths import cpu_has_bf16
from monopp.perf.flops import (
    count_flops,
    efficiency,
    gemm_gflops,
    measure_peaks,
    overhead,
    precision_name,
)
from monopp.perf.inference import best_path, path_efficiency
from monopp.perf.report import TARGETS, evaluate_targets


def test_gemm_peak_is_a_positive_finite_rate_for_n_64():
    gflops = gemm_gflops(64, repeats=2)
    assert isinstance(gflops, float) and math.isfinite(gflops) and gflops > 0
    with pytest.raises(ValueError):
        gemm_gflops(0)


def test_measured_peaks_name_fp32_and_bf16_only_where_native():
    peaks = measure_peaks("cpu", n=64, repeats=1)
    assert set(peaks) == {"fp32", "bf16"}
    assert peaks["fp32"] > 0 and math.isfinite(peaks["fp32"])
    assert (peaks["bf16"] is None) == (not cpu_has_bf16())


def test_count_flops_is_2_per_multiply_accumulate():
    a, b = torch.ones(8, 16), torch.ones(16, 4)
    assert count_flops(lambda: a @ b) == 2 * 8 * 16 * 4
    conv = torch.nn.Conv2d(3, 5, 3, padding=1, bias=False)
    x = torch.ones(2, 3, 10, 12)
    with torch.no_grad():
        assert count_flops(lambda: conv(x)) == 2 * (2 * 10 * 12) * 5 * 3 * 3 * 3
    # trained: forward + grad of the weights + grad of the input = 3x the forward
    x.requires_grad_(True)
    forward = 2 * (2 * 10 * 12) * 5 * 3 * 3 * 3
    assert count_flops(lambda: conv(x).sum().backward()) == 3 * forward


def test_efficiency_of_a_path_of_known_flops_and_time():
    # 3 GFLOP in 10 ms = 300 GFLOP/s, against a 400 GFLOP/s peak: 75 %
    assert efficiency(3e9, 0.010, 400.0) == pytest.approx(0.75)
    assert path_efficiency(3.0, 10.0, {"fp32": 400.0, "bf16": None}, "fp32") == pytest.approx(0.75)
    # batch 8 in 60 ms: 24 GFLOP / 0.06 s = 400 GFLOP/s: the whole peak
    assert path_efficiency(3.0 * 8, 60.0, {"fp32": 400.0}, "fp32") == pytest.approx(1.0)
    # a bf16 path against the bf16 peak, and no number where bf16 is not native
    assert path_efficiency(3.0, 5.0, {"fp32": 400.0, "bf16": 1200.0}, "bf16") == pytest.approx(0.5)
    assert path_efficiency(3.0, 5.0, {"fp32": 400.0, "bf16": None}, "bf16") is None
    assert path_efficiency(3.0, None, {"fp32": 400.0}, "fp32") is None
    assert path_efficiency(3.0, 10.0, None, "fp32") is None
    assert efficiency(3e9, 0.0, 400.0) is None


def test_fp32_efficiency_takes_the_fastest_valid_fp32_path():
    paths = {
        "bf16_cl": {"ms": 5.0, "valid": True, "precision": "bf16"},
        "broken": {"ms": 4.0, "valid": False, "precision": "fp32"},
        "fp32_cl": {"ms": 8.0, "valid": True, "precision": "fp32"},
        "fp32": {"ms": 10.0, "valid": True, "precision": "fp32"},
    }
    assert best_path(paths) == "bf16_cl"
    assert best_path(paths, "fp32") == "fp32_cl"
    assert best_path(paths, "fp16") is None
    peaks = {"fp32": 400.0, "bf16": 1200.0}
    fp32 = path_efficiency(2.4, paths["fp32_cl"]["ms"], peaks, "fp32")
    best = path_efficiency(2.4, paths["bf16_cl"]["ms"], peaks, "bf16")
    assert fp32 == pytest.approx(0.75) and best == pytest.approx(0.4)


def test_overhead_is_the_time_ratio_over_the_flop_ratio():
    # 2.6x the baseline's time for 2.0x its FLOPs: 30 % more per FLOP
    assert overhead(2.6, 2.0) == pytest.approx(1.3)
    assert overhead(1.5, 1.5) == pytest.approx(1.0)
    # cheaper per FLOP than the baseline (e.g. a bf16 frozen teacher) is below 1
    assert overhead(1.2, 1.6) == pytest.approx(0.75)
    assert overhead(None, 2.0) is None and overhead(2.0, 0.0) is None


def test_precision_names():
    assert precision_name(None) == "fp32"
    assert precision_name(torch.bfloat16) == "bf16"
    assert precision_name(torch.float16) == "fp16"
    with pytest.raises(ValueError):
        precision_name(torch.int8)


def test_targets_check_efficiency_and_overheads_and_only_report_fixed_ratios():
    result = {
        "inference": {"fp32_efficiency": 0.72, "best_ratio": 1.8},
        "train": {
            "stage1_ratio": 2.9,
            "stage1_overhead": 1.10,
            "stage3_ratio": 1.7,
            "stage3_overhead": 1.20,
        },
        "loader": {"ratio_to_training": 40.0},
    }
    t = evaluate_targets(result)
    assert TARGETS["fp32_efficiency_min"] == 0.7
    assert t["fp32_efficiency"] == {
        "value": 0.72, "target": ">= 0.7", "met": True, "done_when": True
    }  # fmt: skip
    assert t["stage1_overhead"]["met"] and t["stage1_overhead"]["target"] == "<= 1.15"
    assert not t["stage3_overhead"]["met"] and t["stage3_overhead"]["done_when"]
    assert t["loader_ratio"]["met"] and t["loader_ratio"]["done_when"]
    # the fixed ratios: still evaluated honestly, but no longer "done when" checks
    for name, by in (
        ("inference_best_ratio", "fp32_efficiency"),
        ("stage1_ratio", "stage1_overhead"),
        ("stage3_ratio", "stage3_overhead"),
    ):
        assert not t[name]["met"] and not t[name]["done_when"]
        assert t[name]["superseded_by"] == by
    # nothing measured, nothing judged
    assert evaluate_targets({"inference": {"fp32_efficiency": None}}) == {}


def test_the_peak_is_checked_against_a_plain_gemm_within_30_percent():
    def judged(ratio):
        return evaluate_targets({"machine": {"peak_check": {"ratio": ratio}}})["peak_vs_plain_gemm"]

    assert judged(1.0)["met"] and judged(1.29)["met"] and judged(1 / 1.29)["met"]
    assert not judged(1.31)["met"] and not judged(0.75)["met"]  # 1 / 0.75 = 1.33
    assert judged(1.0)["done_when"]


def test_numpy_gemm_gives_a_finite_rate_near_torchs():
    from monopp.perf.flops import gemm_gflops, numpy_gemm_gflops

    plain = numpy_gemm_gflops(256, repeats=2)
    ours = gemm_gflops(256, repeats=2)
    # both are real GEMMs of the same size: positive, finite, and within two orders of each
    # other (threads and kernels differ; the benchmark's 30 % check runs at n = 1024 / 2048)
    assert 0 < plain < 1e6 and 0.01 < ours / plain < 100
    with pytest.raises(ValueError, match="n and repeats"):
        numpy_gemm_gflops(0)


def test_the_1x1_convolution_is_the_same_product_as_the_mm():
    from monopp.perf.flops import conv_gemm_gflops

    # the 1x1 convolution of [1, n, 32, n/32] with [n, n, 1, 1] is W @ X: 2 n^3 FLOPs
    n = 64
    x = torch.randn(1, n, 32, n // 32)
    w = torch.randn(n, n, 1, 1)
    product = w.view(n, n) @ x.view(n, -1)
    conv = torch.nn.functional.conv2d(x, w).reshape(n, -1)
    torch.testing.assert_close(conv, product, rtol=1e-4, atol=1e-4)
    assert count_flops(lambda: torch.nn.functional.conv2d(x, w)) == 2 * n**3
    assert conv_gemm_gflops(n, repeats=1) > 0
    with pytest.raises(ValueError, match="multiple of 32"):
        conv_gemm_gflops(48)


def test_the_peak_is_the_faster_of_the_two_kernels():
    kernels = {}
    peaks = measure_peaks("cpu", n=64, repeats=1, kernels=kernels)
    assert set(kernels["fp32"]) == {"mm", "conv1x1"}
    assert peaks["fp32"] == max(kernels["fp32"].values())
