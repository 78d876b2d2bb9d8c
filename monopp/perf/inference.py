"""Inference timing: the student's paths against the Monodepth2-style float32 forward.

The baseline is how a Monodepth2-style implementation runs the deployed student (ResNet-50 +
depth decoder): eager float32, contiguous NCHW, every decoder scale computed, batch 1. Each
monopp path (:data:`monopp.deploy.paths.INFERENCE_PATHS`, plus torch.compile, ONNX Runtime and,
on CUDA, CUDA graphs) is first checked against plain float32 (median relative depth
difference, :func:`monopp.deploy.paths.median_relative_difference`) on rendered street frames,
then every path is timed round-robin with the baseline (:func:`time_round_robin`), so the
ratios hold on a machine whose speed drifts. Set-up costs (folding, compiling, exporting,
graph capture) are measured separately and never count as latency.

Efficiency: every path runs the deployed forward (scale 0 only), so each is credited with the
convolution + matrix-product FLOPs of that forward (:func:`monopp.perf.flops.count_flops` on
the eager float32 student, 2 per multiply-accumulate; the baseline with its own, all four
scales) and its achieved FLOP/s is divided by the machine's GEMM peak in the path's precision
(:func:`monopp.perf.flops.measure_peaks`).
"""

from __future__ import annotations

import copy
import math
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from monopp.deploy.model import DepthModel, load_depth_model
from monopp.deploy.paths import (
    DEFAULT_TOLERANCE,
    INFERENCE_PATHS,
    auto_paths,
    cpu_has_bf16,
    median_relative_difference,
    prepare_path,
    probe_images,
)
from monopp.networks import disp_to_depth
from monopp.perf.flops import count_flops, efficiency, precision_name
from monopp.perf.training import paired_ratio, time_round_robin

__all__ = [
    "BASELINE",
    "PathCandidate",
    "baseline_forward",
    "benchmark_inference",
    "best_path",
    "build_candidates",
    "check_parity",
    "path_efficiency",
    "stand_in_student",
]

BASELINE = "baseline"
"""The name of the Monodepth2-style forward in results."""


def stand_in_student(
    num_layers: int = 50, height: int = 192, width: int = 640, seed: int = 0
) -> DepthModel:
    """An untrained student whose activations and depths look like a trained one's.

    BatchNorm statistics are those of rendered street frames (so no layer's activations
    explode or vanish, as with the unit statistics of a fresh network) and the disparity head
    is rescaled so that the depth spreads over about 4 to 27 m on them: parity checks then
    compare depths that matter, not values pinned near one depth.
    """
    torch.manual_seed(seed)
    model = DepthModel(num_layers, 0.1, 100.0, height, width)
    frames = probe_images(height, width, seed=seed + 1)
    for module in model.modules():
        if isinstance(module, nn.BatchNorm2d):
            module.reset_running_stats()
            module.momentum = None  # cumulative average over the calibration pass
    model.train()
    with torch.no_grad():
        model(frames)
    model.eval()
    # Rescale the full-resolution head so that its logits on the frames have mean
    # logit(disparity of 10 m) and standard deviation 1: depths of about 4 to 27 m.
    head = model.depth_decoder.heads["0"]
    logits = []
    handle = head.register_forward_hook(lambda _m, _i, out: logits.append(out))
    with torch.no_grad():
        model(frames)
    handle.remove()
    mean, std = logits[0].mean(), logits[0].std().clamp(min=1e-6)
    s = (1 / 10.0 - 1 / model.max_depth) / (1 / model.min_depth - 1 / model.max_depth)
    with torch.no_grad():
        head.weight.div_(std)
        head.bias.sub_(mean).div_(std).add_(math.log(s / (1 - s)))
    return model


def baseline_forward(model: DepthModel) -> Callable[[Tensor], Tensor]:
    """The Monodepth2-style forward: fp32, NCHW, all decoder scales, depth from scale 0."""

    def forward(image: Tensor) -> Tensor:
        disps = model.depth_decoder(model.mono_encoder(image))  # every head the decoder has
        return disp_to_depth(disps[0], model.min_depth, model.max_depth)

    return forward


@dataclass
class PathCandidate:
    """A way of running the student, prepared and ready to time.

    Attributes:
        name: result key.
        description: one line for the table.
        run: images [B,3,H,W] on the device -> depth [B,1,H,W] float32.
        setup_s: seconds spent preparing it (folding, compiling, exporting, capturing).
        notes: remarks for the report (e.g. what the setup time covers).
        precision: the precision its convolutions run in ("fp32", "bf16", "fp16"), whose
            GEMM peak its efficiency is measured against.
    """

    name: str
    description: str
    run: Callable[[Tensor], Tensor]
    setup_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    precision: str = "fp32"


class _CudaGraphs:
    """Replays one captured CUDA graph per input shape (captured at the first call)."""

    def __init__(self, runner: nn.Module):
        self.runner = runner
        self.graphs: dict[tuple[int, ...], tuple[Any, Tensor, Tensor]] = {}

    def __call__(self, image: Tensor) -> Tensor:
        key = tuple(image.shape)
        if key not in self.graphs:
            static_in = image.clone()
            stream = torch.cuda.Stream()
            stream.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(stream), torch.inference_mode():
                for _ in range(3):  # allocations and cuDNN choices happen outside the graph
                    self.runner(static_in)
            torch.cuda.current_stream().wait_stream(stream)
            graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(graph), torch.inference_mode():
                static_out = self.runner(static_in)
            self.graphs[key] = (graph, static_in, static_out)
        graph, static_in, static_out = self.graphs[key]
        static_in.copy_(image)
        graph.replay()
        return static_out.clone()


def _onnx_candidate(model: DepthModel, folder: Path, threads: int) -> PathCandidate:
    import onnxruntime as ort

    from monopp.export import export_onnx

    start = time.perf_counter()
    path = export_onnx(
        copy.deepcopy(model).cpu(), folder / "student.onnx", model.height, model.width
    )
    options = ort.SessionOptions()
    options.log_severity_level = 3
    options.intra_op_num_threads = threads
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    setup = time.perf_counter() - start

    def run(image: Tensor) -> Tensor:
        (depth,) = session.run(["depth"], {"image": image.cpu().numpy()})
        return torch.from_numpy(depth)

    return PathCandidate(
        "onnxruntime",
        f"ONNX Runtime {ort.__version__} CPU, float32, {threads} threads",
        run,
        setup,
        ["setup = export + session"],
    )


def _compiled(runner: nn.Module, name: str, description: str) -> PathCandidate:
    """torch.compile (inductor, weights frozen as constants); compiled at the first call."""
    compiled = torch.compile(runner, dynamic=False)
    shapes_done: set[tuple[int, ...]] = set()
    candidate = PathCandidate(name, description, lambda x: x, 0.0, ["setup = compile time"])

    def run(image: Tensor) -> Tensor:
        key = tuple(image.shape)
        if key in shapes_done:
            return compiled(image)
        import torch._inductor.config as inductor_config

        start = time.perf_counter()
        with inductor_config.patch(freezing=True), torch.inference_mode():
            out = compiled(image)
        candidate.setup_s += time.perf_counter() - start
        shapes_done.add(key)
        return out

    candidate.run = run
    return candidate


def build_candidates(
    model: DepthModel,
    device: torch.device | str = "cpu",
    compile_paths: bool = True,
    onnx: bool = True,
    workdir: str | Path | None = None,
) -> tuple[dict[str, PathCandidate], dict[str, str]]:
    """Every inference path that can run here, and why the others cannot.

    Args:
        model: The student (eval mode) on ``device``.
        device: Where to run.
        compile_paths: Include torch.compile paths (compiled at their first call).
        onnx: Include ONNX Runtime (CPU only; needs ``workdir``).
        workdir: A folder for the ONNX file.

    Returns:
        (name -> candidate, name -> reason it was skipped).
    """
    device = torch.device(device)
    candidates: dict[str, PathCandidate] = {}
    skipped: dict[str, str] = {}
    for name, path in INFERENCE_PATHS.items():
        if device.type not in path.devices:
            continue
        start = time.perf_counter()
        runner = prepare_path(model, name)
        notes = []
        if path.autocast == torch.bfloat16 and device.type == "cpu" and not cpu_has_bf16():
            notes.append("this CPU has no native bf16 (emulated, slow)")
        candidates[name] = PathCandidate(
            name,
            path.description,
            runner,
            time.perf_counter() - start,
            notes,
            precision_name(path.autocast),
        )
    if device.type == "cuda":
        for name in ("fp16_cl", "bf16_cl"):
            start = time.perf_counter()
            graphs = _CudaGraphs(prepare_path(model, name))
            candidates[f"{name}_graph"] = PathCandidate(
                f"{name}_graph",
                f"{INFERENCE_PATHS[name].description}, CUDA graph",
                graphs,
                time.perf_counter() - start,
                ["setup excludes the capture (first call of each shape)"],
                precision_name(INFERENCE_PATHS[name].autocast),
            )
    compiled = ["fp16_cl", "fp32_cl"] if device.type == "cuda" else ["fp32_cl"]
    if device.type == "cpu" and cpu_has_bf16():
        compiled.insert(0, "bf16_cl")
    for name in compiled:
        key = f"compile_{name}"
        if not compile_paths:
            skipped[key] = "torch.compile not requested (--compile; minutes on a small CPU)"
            continue
        candidates[key] = _compiled(
            prepare_path(model, name),
            key,
            f"torch.compile (inductor, frozen weights) of {name}",
        )
        candidates[key].precision = precision_name(INFERENCE_PATHS[name].autocast)
    if onnx and device.type == "cpu":
        try:
            import onnxruntime  # noqa: F401
        except ImportError:
            skipped["onnxruntime"] = "onnxruntime is not installed (pip install onnxruntime)"
        else:
            if workdir is None:
                raise ValueError("the ONNX Runtime path needs a workdir for its file")
            candidates["onnxruntime"] = _onnx_candidate(
                model, Path(workdir), torch.get_num_threads()
            )
    elif onnx:
        skipped["onnxruntime"] = "ONNX Runtime is timed on the CPU only"
    return candidates, skipped


def check_parity(
    candidates: dict[str, PathCandidate], model: DepthModel, probe: Tensor
) -> dict[str, dict[str, float]]:
    """Each candidate's depth against plain float32 on ``probe``, one image at a time.

    Returns:
        name -> {"rel_diff": median relative difference, "max_rel_diff": largest}.
    """
    device = next(model.parameters()).device
    frames = [probe[k : k + 1].to(device) for k in range(probe.shape[0])]
    with torch.inference_mode():
        reference = torch.cat([model(f).float().cpu() for f in frames])
    out = {}
    for name, candidate in candidates.items():
        with torch.inference_mode():
            depth = torch.cat([candidate.run(f).float().cpu() for f in frames])
        rel = (depth.double() - reference.double()).abs() / reference.double().clamp(min=1e-12)
        out[name] = {
            "rel_diff": median_relative_difference(depth, reference),
            "max_rel_diff": float(rel.max()),
        }
    return out


def best_path(paths: dict[str, dict[str, Any]], precision: str | None = None) -> str | None:
    """The valid path with the lowest batch-1 latency (None when no path is valid).

    With ``precision`` ("fp32", ...), only the paths of that precision compete.
    """
    valid = {
        n: p
        for n, p in paths.items()
        if p.get("valid")
        and p.get("ms") is not None
        and (precision is None or p.get("precision", "fp32") == precision)
    }
    return min(valid, key=lambda n: valid[n]["ms"]) if valid else None


def path_efficiency(
    gflop: float | None, ms: float | None, peaks: dict[str, float | None] | None, precision: str
) -> float | None:
    """Achieved FLOP/s of ``gflop`` GFLOP in ``ms`` milliseconds / the peak of ``precision``.

    None where the machine has no (native) peak in that precision or nothing was measured.
    """
    peak = (peaks or {}).get(precision)
    if gflop is None or ms is None:
        return None
    return efficiency(gflop * 1e9, ms / 1000, peak)


def _inference_mode(call: Callable[[], Any]) -> Callable[[], Any]:
    def run() -> Any:
        with torch.inference_mode():
            return call()

    return run


def benchmark_inference(
    model: DepthModel | None = None,
    height: int = 192,
    width: int = 640,
    device: torch.device | str = "cpu",
    repeats: int = 10,
    repeats_b8: int = 3,
    batch: int = 8,
    warmup: int = 1,
    compile_paths: bool = True,
    onnx: bool = True,
    tolerance: float = DEFAULT_TOLERANCE,
    checkpoint: str | Path | None = None,
    num_layers: int = 50,
    peaks: dict[str, float | None] | None = None,
) -> dict[str, Any]:
    """Time the baseline and every inference path; check each path's depth.

    Args:
        model: The student; None = ``checkpoint``'s, else :func:`stand_in_student`.
        height: Input height (when no model is given).
        width: Input width (when no model is given).
        device: Where to run.
        repeats: Timed rounds at batch 1 (every path once per round).
        repeats_b8: Timed rounds at ``batch``.
        batch: The larger batch size (0 = skip).
        warmup: Untimed rounds before each timing (after the set-up).
        compile_paths: Include torch.compile.
        onnx: Include ONNX Runtime.
        tolerance: Largest median relative difference of a valid path.
        checkpoint: A monopp checkpoint whose student to use.
        num_layers: ResNet depth of the stand-in student.
        peaks: This device's GEMM peak in GFLOP/s per precision
            (:func:`monopp.perf.flops.measure_peaks`); None = efficiencies are None.

    Returns:
        The ``inference`` section of the benchmark JSON: ``baseline_ms``, ``paths`` (name ->
        ``ms`` (median), ``ratio`` = baseline / path (median of the rounds' ratios),
        ``rel_diff``, ``max_rel_diff``, ``valid``, ``images_per_s``, ``ms_b8``,
        ``images_per_s_b8``, ``ratio_b8``, ``setup_s``, ``description``, ``notes``,
        ``precision``, ``efficiency`` and ``efficiency_b8`` (achieved FLOP/s / the peak of
        its precision)), ``best_path``, ``best_ratio``, ``best_efficiency``, ``fp32_path``
        (the fastest valid float32 path), ``fp32_efficiency``, ``gflop_per_image`` (the
        deployed forward's), ``baseline_gflop_per_image``, ``baseline_efficiency``,
        ``peak_gflops``, ``infer_default`` (what ``monopp.infer`` picks), ``skipped`` and
        the settings.
    """
    device = torch.device(device)
    if model is None:
        if checkpoint is not None:
            model, _ = load_depth_model(checkpoint, device)
        else:
            model = stand_in_student(num_layers, height, width)
    model = model.to(device).eval()
    height, width = model.height, model.width
    probe = probe_images(height, width)
    with tempfile.TemporaryDirectory(prefix="monopp_bench_") as tmp:
        candidates, skipped = build_candidates(model, device, compile_paths, onnx, tmp)
        parity = check_parity(candidates, model, probe)  # first calls: compiles, captures
        x1 = probe[:1].to(device)
        calls = {BASELINE: _inference_mode(lambda: baseline_forward(model)(x1))}
        calls.update({n: _inference_mode(lambda c=c: c.run(x1)) for n, c in candidates.items()})
        times_b1 = time_round_robin(calls, repeats, warmup, device)
        times_b8: dict[str, list[float]] = {}
        if batch and repeats_b8:
            xb = probe[torch.arange(batch) % probe.shape[0]].to(device)
            calls = {BASELINE: _inference_mode(lambda: baseline_forward(model)(xb))}
            calls.update({n: _inference_mode(lambda c=c: c.run(xb)) for n, c in candidates.items()})
            times_b8 = time_round_robin(calls, repeats_b8, warmup, device)
    with torch.inference_mode():
        baseline_diff = median_relative_difference(
            baseline_forward(model)(x1).float(), model(x1).float()
        )
        # Per image: every counted operation (convolutions, products) is per image, so the
        # FLOPs of a batch are exactly ``batch`` times these.
        gflop = count_flops(lambda: model(x1)) / 1e9
        base_gflop = count_flops(lambda: baseline_forward(model)(x1)) / 1e9
    base_ms = 1000 * statistics.median(times_b1[BASELINE])
    base_b8 = 1000 * statistics.median(times_b8[BASELINE]) if times_b8 else None
    paths: dict[str, dict[str, Any]] = {}
    for name, candidate in candidates.items():
        ms = 1000 * statistics.median(times_b1[name])
        ms_b8 = 1000 * statistics.median(times_b8[name]) if times_b8 else None
        paths[name] = {
            "description": candidate.description,
            "ms": ms,
            "ratio": paired_ratio(times_b1[BASELINE], times_b1[name]),
            "images_per_s": 1000 / ms,
            "ms_b8": ms_b8,
            "images_per_s_b8": batch * 1000 / ms_b8 if ms_b8 else None,
            "ratio_b8": paired_ratio(times_b8[BASELINE], times_b8[name]) if ms_b8 else None,
            **parity[name],
            "valid": parity[name]["rel_diff"] <= tolerance,
            "setup_s": candidate.setup_s,
            "notes": candidate.notes,
            "precision": candidate.precision,
            "efficiency": path_efficiency(gflop, ms, peaks, candidate.precision),
            "efficiency_b8": path_efficiency(gflop * batch, ms_b8, peaks, candidate.precision),
        }
    best = best_path(paths)
    best_fp32 = best_path(paths, "fp32")
    return {
        "device": str(device),
        "height": height,
        "width": width,
        "batch": batch,
        "repeats": repeats,
        "repeats_b8": repeats_b8,
        "tolerance": tolerance,
        "student": str(checkpoint) if checkpoint else f"stand-in ResNet-{num_layers} (untrained)",
        "baseline": "eager float32, NCHW, all 4 decoder scales (Monodepth2-style)",
        "baseline_ms": base_ms,
        "baseline_images_per_s": 1000 / base_ms,
        "baseline_ms_b8": base_b8,
        "baseline_images_per_s_b8": batch * 1000 / base_b8 if base_b8 else None,
        "baseline_rel_diff": baseline_diff,
        "baseline_efficiency": path_efficiency(base_gflop, base_ms, peaks, "fp32"),
        "baseline_efficiency_b8": path_efficiency(base_gflop * batch, base_b8, peaks, "fp32"),
        "gflop_per_image": gflop,
        "baseline_gflop_per_image": base_gflop,
        "peak_gflops": dict(peaks) if peaks else None,
        "paths": paths,
        "best_path": best,
        "best_ratio": paths[best]["ratio"] if best else None,
        "best_efficiency": paths[best]["efficiency"] if best else None,
        "fp32_path": best_fp32,
        "fp32_efficiency": paths[best_fp32]["efficiency"] if best_fp32 else None,
        "infer_default": _infer_default(paths, device),
        "skipped": skipped,
    }


def _infer_default(paths: dict[str, dict[str, Any]], device: torch.device) -> str:
    """The path ``monopp.infer`` runs by default here: the first valid one of auto_paths."""
    for name in auto_paths(device):
        if name == "fp32" or paths.get(name, {}).get("valid"):
            return name
    return "fp32"
