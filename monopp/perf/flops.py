"""FLOP counts, the machine's own matrix-multiply peak, and the efficiency figures built on them.

* :func:`count_flops`: the convolution and matrix-product FLOPs of a call, as
  ``torch.utils.flop_counter.FlopCounterMode`` counts them (2 FLOPs per multiply-accumulate;
  convolutions and their backward, ``mm`` / ``addmm`` / ``bmm`` / ``baddbmm`` and attention;
  element-wise work, pooling, ``grid_sample`` and normalisation are not counted).
* :func:`gemm_gflops` / :func:`conv_gemm_gflops` / :func:`measure_peaks`: the best-of-a-few
  GFLOP/s of one square n x n x n matrix product (2 n^3 FLOPs) at the current torch thread
  count, per precision, as ``torch.mm`` (the BLAS: MKL on x86) and as a 1x1 convolution
  (oneDNN, channels-last; the library the networks' convolutions run in); the peak is the
  faster of the two: what this machine reaches on the friendliest possible workload. On an
  AMD EPYC with AVX-512 the MKL ``torch.mm`` ran at 107-120 GFLOP/s where the oneDNN product
  reached 177 (and ResNet-50 inference 178): a ``torch.mm`` peak alone gave efficiencies
  above 1. :func:`numpy_gemm_gflops` (numpy's own BLAS) is the independent check.
* :func:`efficiency`: achieved FLOP/s of a timed call against such a peak.
* :func:`overhead`: a time ratio divided by the FLOP ratio of the same two calls, the part of
  a cost that the FLOP count (the method) does not explain.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

__all__ = [
    "PRECISIONS",
    "count_flops",
    "efficiency",
    "gemm_gflops",
    "measure_peaks",
    "conv_gemm_gflops",
    "numpy_gemm_gflops",
    "overhead",
    "precision_name",
]

PRECISIONS = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}
"""Precision names of the results, with their dtypes."""


def precision_name(dtype: torch.dtype | None) -> str:
    """The result name of a compute dtype: "fp32" (also for None), "bf16" or "fp16"."""
    if dtype is None:
        return "fp32"
    for name, value in PRECISIONS.items():
        if value == dtype:
            return name
    raise ValueError(f"no precision name for {dtype}")


def count_flops(call: Callable[[], Any]) -> int:
    """Convolution + matrix-product FLOPs (2 per multiply-accumulate) that ``call`` runs.

    Whatever ``call`` does is counted as it runs, forward and backward alike: a backward pass
    inside ``call`` adds the gradient convolutions and products it actually computes (about
    twice the forward's for a trained network, none for one run under ``no_grad``).
    """
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        call()
    return int(counter.get_total_flops())


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _best_seconds(
    call: Callable[[], Any], device: torch.device | None, repeats: int, min_seconds: float
) -> float:
    """Seconds of one ``call``, the best of ``repeats`` timings (one untimed call first).

    Each timing runs enough back-to-back calls to last about ``min_seconds`` (one call at the
    benchmark's sizes), so tiny products are timed above the clock's resolution too.
    """
    sync = (lambda: _sync(device)) if device is not None else (lambda: None)
    call()
    sync()
    start = time.perf_counter()
    call()
    sync()
    first = max(time.perf_counter() - start, 1e-9)
    calls = max(1, min(100_000, math.ceil(min_seconds / first)))
    best = math.inf
    for _ in range(repeats):
        sync()
        start = time.perf_counter()
        for _ in range(calls):
            call()
        sync()
        best = min(best, (time.perf_counter() - start) / calls)
    return max(best, 1e-12)


def gemm_gflops(
    n: int = 2048,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str = "cpu",
    repeats: int = 3,
    min_seconds: float = 0.02,
) -> float:
    """GFLOP/s of a square n x n ``torch.mm`` in ``dtype``, the best of ``repeats`` timings.

    One untimed call first (library initialisation, page faults of the output); each timing
    then runs enough back-to-back calls to last about ``min_seconds`` (one call at the
    benchmark's sizes), so tiny matrices are timed above the clock's resolution too.
    FLOPs = 2 n^3 per call; the result is computed at the current ``torch.get_num_threads()``.
    """
    if n < 1 or repeats < 1:
        raise ValueError(f"n and repeats must be >= 1, got {n} and {repeats}")
    device = torch.device(device)
    generator = torch.Generator().manual_seed(0)
    a = torch.randn(n, n, generator=generator).to(device=device, dtype=dtype)
    b = torch.randn(n, n, generator=generator).to(device=device, dtype=dtype)
    out = torch.empty(n, n, device=device, dtype=dtype)
    with torch.inference_mode():
        seconds = _best_seconds(lambda: torch.mm(a, b, out=out), device, repeats, min_seconds)
    return 2 * n**3 / seconds / 1e9


def conv_gemm_gflops(
    n: int = 2048,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str = "cpu",
    repeats: int = 3,
    min_seconds: float = 0.02,
) -> float:
    """GFLOP/s of the n x n x n product as a 1x1 convolution, the best of ``repeats`` timings.

    Input [1, n, 32, n / 32] in channels-last memory, weight [n, n, 1, 1]: the same 2 n^3
    FLOPs as :func:`gemm_gflops`, run by the convolution library (oneDNN on CPUs, cuDNN on
    CUDA) rather than the BLAS. ``n`` must be a multiple of 32. Timed as :func:`gemm_gflops`.
    """
    if n < 32 or n % 32 or repeats < 1:
        raise ValueError(f"n must be a multiple of 32 and repeats >= 1, got {n} and {repeats}")
    device = torch.device(device)
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(1, n, 32, n // 32, generator=generator).to(device=device, dtype=dtype)
    x = x.contiguous(memory_format=torch.channels_last)
    w = torch.randn(n, n, 1, 1, generator=generator).to(device=device, dtype=dtype)
    w = w.contiguous(memory_format=torch.channels_last)
    conv = torch.nn.functional.conv2d
    with torch.inference_mode():
        seconds = _best_seconds(lambda: conv(x, w), device, repeats, min_seconds)
    return 2 * n**3 / seconds / 1e9


def numpy_gemm_gflops(n: int = 2048, repeats: int = 3, min_seconds: float = 0.02) -> float:
    """GFLOP/s of a square float32 n x n ``numpy.matmul`` (numpy's own BLAS), best of ``repeats``.

    A plain GEMM outside torch, to check :func:`gemm_gflops`'s peak against: the same timing
    (one untimed call, back-to-back calls of about ``min_seconds``), FLOPs = 2 n^3. numpy's
    BLAS picks its own thread count (usually every core the process may use), which can
    differ from torch's.
    """
    if n < 1 or repeats < 1:
        raise ValueError(f"n and repeats must be >= 1, got {n} and {repeats}")
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n), dtype=np.float32)
    b = rng.standard_normal((n, n), dtype=np.float32)
    out = np.empty((n, n), dtype=np.float32)
    seconds = _best_seconds(lambda: np.matmul(a, b, out=out), None, repeats, min_seconds)
    return 2 * n**3 / seconds / 1e9


def measure_peaks(
    device: torch.device | str = "cpu",
    n: int = 2048,
    repeats: int = 3,
    kernels: dict[str, dict[str, float]] | None = None,
) -> dict[str, float | None]:
    """This machine's GEMM peak in GFLOP/s per precision.

    The faster of :func:`gemm_gflops` and :func:`conv_gemm_gflops` (n rounded down to a
    multiple of 32 for the latter).

    ``kernels``, when given, receives each precision's two figures ({"mm", "conv1x1"}).

    CPU: ``{"fp32", "bf16"}``, bf16 only where the CPU computes it natively
    (:func:`monopp.deploy.paths.cpu_has_bf16`; elsewhere oneDNN emulates it and a "peak"
    would measure the emulation), else None. CUDA: ``{"fp32", "bf16", "fp16"}`` (bf16 None
    where the GPU lacks it); fp32 under torch's current matmul precision (TF32 off by default).
    """
    from monopp.deploy.paths import cpu_has_bf16

    device = torch.device(device)
    if device.type == "cuda":
        kinds = {"fp32": True, "bf16": torch.cuda.is_bf16_supported(), "fp16": True}
    else:
        kinds = {"fp32": True, "bf16": cpu_has_bf16()}
    peaks: dict[str, float | None] = {}
    for name, native in kinds.items():
        if not native:
            peaks[name] = None
            continue
        figures = {
            "mm": gemm_gflops(n, PRECISIONS[name], device, repeats),
            "conv1x1": conv_gemm_gflops(max(32, n // 32 * 32), PRECISIONS[name], device, repeats),
        }
        if kernels is not None:
            kernels[name] = figures
        peaks[name] = max(figures.values())
    return peaks


def efficiency(
    flops: float | None, seconds: float | None, peak_gflops: float | None
) -> float | None:
    """Achieved FLOP/s (``flops`` / ``seconds``) as a fraction of ``peak_gflops`` GFLOP/s.

    None where any of the three is missing or not positive (no native peak, nothing timed).
    """
    if not flops or not seconds or not peak_gflops or seconds <= 0 or peak_gflops <= 0:
        return None
    return flops / seconds / (peak_gflops * 1e9)


def overhead(time_ratio: float | None, flop_ratio: float | None) -> float | None:
    """(time of A / time of B) / (FLOPs of A / FLOPs of B): 1 = A costs exactly its extra FLOPs.

    Above 1, A spends more per FLOP than B (un-fused element-wise work, memory traffic, ops
    the FLOP count leaves out); None where either ratio is missing or not positive.
    """
    if not time_ratio or not flop_ratio or time_ratio <= 0 or flop_ratio <= 0:
        return None
    return time_ratio / flop_ratio
