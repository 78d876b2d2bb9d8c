"""Measure monopp against the Monodepth2-style baseline, everything in one process and one run.

``python -m monopp.benchmark [--quick] [--json FILE] [--markdown FILE]``

* Inference (the deployed student, ResNet-50 + depth decoder, 640x192): the baseline is the
  eager float32 NCHW forward with all four decoder scales at batch 1; every monopp path
  (:mod:`monopp.perf.inference`) is checked against plain float32 (median relative depth
  difference <= 1 %) and timed in turn with the baseline at batch 1 and 8.
* Training (:mod:`monopp.perf.training`): the step time and peak memory of MonoPP's stage 1
  (the teacher trains) and stage 3 (the teacher frozen) against a Monodepth2-style step
  (ResNet-50 depth + ResNet-18 pose, one min-reprojection loss), at 640x192 and at the demo
  size, plus the FLOP ratios and each stage's overhead (time ratio / FLOP ratio).
* Machine peak (:mod:`monopp.perf.flops`): the best-of-a-few GFLOP/s of a square float32
  ``torch.mm`` (and bfloat16 where native) at the benchmark's thread count; each inference
  path's efficiency is its achieved convolution + matrix FLOP/s over the peak of its
  precision.
* Data loading (:mod:`monopp.perf.loader`): samples/s of the KITTI-layout loader with 2
  workers at 640x192 against what the training step consumes.

Ratios are baseline time / path time for inference and step time / baseline time for
training, each the median over rounds of the ratio of two calls timed in the same round.
``--quick`` runs fewer rounds, a smaller batch and no torch.compile (which takes minutes to
compile on a 2-core CPU; its compile time is always reported apart from latency).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import torch

from monopp.utils.cli import OneLineParser

__all__ = ["Settings", "demo_size", "main", "run_benchmark"]

PROG = "monopp.benchmark"
SECTIONS = ("inference", "train", "loader")
REPO = Path(__file__).resolve().parents[1]


def demo_size() -> tuple[int, int]:
    """(height, width) of configs/synthetic_demo.yaml, else 64x192 (the demo's size)."""
    path = REPO / "configs" / "synthetic_demo.yaml"
    if path.is_file():
        try:
            from monopp.config import load_config

            data = load_config([path]).data
            return data.height, data.width
        except Exception:  # noqa: BLE001 - a broken config must not stop a benchmark
            pass
    return 64, 192


@dataclass(frozen=True)
class Settings:
    """What one benchmark run measures, and how often.

    Attributes:
        height, width: the inference and main training size (640x192).
        demo_height, demo_width: the second training size (the demo's).
        sections: which of "inference", "train", "loader" to run.
        device: "cpu", "cuda" or "auto"; CPU inference is always measured, CUDA adds GPU rows.
        threads: torch intra-op threads (0 = torch's default).
        checkpoint: a monopp checkpoint whose student to time (None = an untrained stand-in).
        repeats, repeats_b8, batch: inference rounds at batch 1, rounds at ``batch``.
        compile: include torch.compile paths.
        onnx: include ONNX Runtime.
        train_batch: samples per training step.
        train_repeats, demo_repeats: timed training rounds at each size.
        memory: measure peak memory per training step.
        loader_workers, loader_batch, loader_batches: the loader run.
        shared: the shared sample folder with the real KITTI frames (None = ../shared).
        loader_synthetic_size: (height, width) of the frames rendered when the shared
            frames are absent (KITTI's raw size).
        layers: ResNet depths of the student, the warping encoder and the pose net (the
            paper's 50, 50, 18; smaller only for tests).
        peak_n, peak_repeats: the square matrix size and timings of the CPU GEMM peak.
        peak_n_cuda: the matrix size of the CUDA GEMM peak (a GPU needs larger ones).
    """

    height: int = 192
    width: int = 640
    demo_height: int = 64
    demo_width: int = 192
    sections: tuple[str, ...] = SECTIONS
    device: str = "auto"
    threads: int = 0
    checkpoint: str | None = None
    repeats: int = 20
    repeats_b8: int = 5
    batch: int = 8
    compile: bool = True
    onnx: bool = True
    train_batch: int = 2
    train_repeats: int = 5
    demo_repeats: int = 5
    memory: bool = True
    loader_workers: int = 2
    loader_batch: int = 12
    loader_batches: int = 40
    shared: str | None = None
    loader_synthetic_size: tuple[int, int] = (375, 1242)
    layers: tuple[int, int, int] = (50, 50, 18)
    peak_n: int = 2048
    peak_repeats: int = 5
    peak_n_cuda: int = 8192

    @classmethod
    def quick(cls, **changes: Any) -> Settings:
        """Fewer rounds, batch-1 training, no torch.compile: under 3 minutes on 2 cores."""
        base = cls(
            repeats=5,
            repeats_b8=2,
            compile=False,
            train_batch=1,
            train_repeats=3,
            demo_repeats=3,
            loader_batch=4,
            loader_batches=10,
            peak_n=1024,
            peak_repeats=3,
            peak_n_cuda=4096,
        )
        return replace(base, **changes)


def _log(message: str, quiet: bool) -> None:
    if not quiet:
        print(f"[{PROG}] {message}", file=sys.stderr, flush=True)


def _train_section(s: Settings, device: torch.device, quiet: bool) -> dict[str, Any]:
    from monopp.perf.training import AMP_KINDS, benchmark_training

    sizes = {}
    plan = [(s.height, s.width, s.train_repeats)]
    if (s.demo_height, s.demo_width) != (s.height, s.width):
        plan.append((s.demo_height, s.demo_width, s.demo_repeats))
    for height, width, repeats in plan:
        _log(f"training steps at {width}x{height}, batch {s.train_batch}", quiet)
        sizes[f"{width}x{height}"] = benchmark_training(
            height,
            width,
            s.train_batch,
            repeats,
            device=device,
            layers=s.layers,
            memory=s.memory,
            flops=True,  # at every size: an overhead compares times and FLOPs of one size
            kinds=_train_kinds(device),
        )
    main = sizes[f"{s.width}x{s.height}"]
    mono, warp, pose = s.layers
    flops = main.get("flops", {})
    return {
        "device": str(device),
        "note": f"zero_grad + forward + backward + Adam; baseline = ResNet-{mono} depth + "
        f"ResNet-{pose} pose, one min-reprojection loss, 4 scales; MonoPP = ResNet-{mono} "
        f"student, ResNet-{warp} warping encoder, ResNet-{pose} pose; stage 1 = warm-up, "
        "stage 3 = distillation with the teacher frozen; ratio = step / baseline step; "
        "FLOPs = convolution + matrix FLOPs of forward and backward as run (about 3x the "
        "forward for a trained network, 1x for a frozen one); overhead = ratio / FLOP ratio",
        "baseline_step_s": main["baseline_step_s"],
        "stage1_step_s": main["stage1_step_s"],
        "stage1_ratio": main["stage1_ratio"],
        "stage1_overhead": main.get("stage1_overhead"),
        "stage3_step_s": main["stage3_step_s"],
        "stage3_ratio": main["stage3_ratio"],
        "stage3_overhead": main.get("stage3_overhead"),
        **{
            f"{kind}_{k}": main[f"{kind}_{k}"]
            for kind in ("stage3_bf16", *AMP_KINDS)
            for k in ("step_s", "ratio", "overhead", "speedup")
            if f"{kind}_{k}" in main
        },
        **(
            {"amp": {"precision": "bf16", "memory_format": "channels_last",
                     "note": "train.precision=bf16: the networks under bfloat16 autocast, "
                     "the geometry and losses in float32; stage 3 with the frozen teacher's "
                     "weights in bf16; ratio = step / the float32 baseline step; speedup = "
                     "the float32 stage's step / this one"}}
            if any(f"{k}_step_s" in main for k in AMP_KINDS)
            else {}
        ),  # fmt: skip
        "peak_mib": {
            k: main.get(f"{k}_peak_mib")
            for k in ("baseline", "stage1", "stage3", "stage3_bf16", *AMP_KINDS)
        },
        "flops_ratio": {k: flops.get(f"{k}_ratio") for k in ("stage1", "stage3")},
        "sizes": sizes,
    }


def _train_kinds(device: str | torch.device) -> tuple[str, ...]:
    """The step kinds to time; where bf16 is fast, also the bf16 kinds.

    Those are stage 3 with a bf16 frozen teacher and both stages under bf16 mixed precision
    (``train.precision = "bf16"``).
    """
    from monopp.deploy.paths import cpu_has_bf16
    from monopp.perf.training import AMP_KINDS, STEP_KINDS

    device = torch.device(device)
    if device.type == "cuda":
        fast = torch.cuda.is_bf16_supported()
    else:
        fast = cpu_has_bf16()
    return STEP_KINDS + (("stage3_bf16", *AMP_KINDS) if fast else ())


def _loader_section(s: Settings, train: dict[str, Any] | None, quiet: bool) -> dict[str, Any]:
    from monopp.perf.loader import fake_kitti, loader_throughput, synthetic_kitti

    shared = Path(s.shared) if s.shared else REPO.parent / "shared"
    with tempfile.TemporaryDirectory(prefix="monopp_bench_loader_") as tmp:
        root = Path(tmp)
        try:
            split = fake_kitti(root, shared)
            source = "the 40 shared KITTI raw frames (1242x375 PNG)"
        except FileNotFoundError:
            _log("no shared KITTI frames: rendering a synthetic KITTI sequence", quiet)
            height, width = s.loader_synthetic_size
            split = synthetic_kitti(root, width=width, height=height)
            source = "a rendered synthetic KITTI sequence (1242x375 PNG)"
        _log(f"loader, {s.loader_workers} workers, batch {s.loader_batch}", quiet)
        out = loader_throughput(
            root,
            split,
            s.loader_workers,
            s.loader_batch,
            s.loader_batches,
            s.height,
            s.width,
            uint8_images=True,  # as the trainer sends them
        )
    out["source"] = source
    if train:
        stages = {k: train["sizes"][f"{s.width}x{s.height}"][f"{k}_samples_per_s"] for k in (
            "stage1", "stage3"
        )}  # fmt: skip
        fastest = max(stages, key=stages.get)
        out["training_samples_per_s"] = stages[fastest]
        out["training_reference"] = f"MonoPP {fastest} at {s.width}x{s.height}, the fastest stage"
        out["ratio_to_training"] = out["samples_per_s"] / stages[fastest]
        out["note"] = (
            "measured alone: during training the workers share the same cores with the step"
        )
    return out


def run_benchmark(settings: Settings, quiet: bool = False) -> dict[str, Any]:
    """Run the sections of ``settings``; the result dictionary (what ``--json`` writes)."""
    from monopp.perf.flops import measure_peaks, numpy_gemm_gflops
    from monopp.perf.report import evaluate_targets, machine_info

    if settings.threads:
        torch.set_num_threads(settings.threads)
    device = settings.device
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(device)
    started = time.perf_counter()
    result: dict[str, Any] = {"machine": machine_info(), "settings": asdict(settings)}
    notes = []
    machine = result["machine"]
    threads = torch.get_num_threads()
    _log(f"GEMM peak: torch.mm and a 1x1 convolution, n={settings.peak_n}, {threads} threads",
         quiet)
    kernels: dict[str, dict[str, float]] = {}
    machine["peak_gflops"] = measure_peaks(
        "cpu", settings.peak_n, settings.peak_repeats, kernels=kernels
    )
    machine["peak_gemm"] = {
        "n": settings.peak_n,
        "repeats": settings.peak_repeats,
        "threads": threads,
        "flops": "2 n^3 per n x n x n product, best of the repeats; the faster of torch.mm "
        "and a 1x1 channels-last convolution",
        "kernels": kernels,
    }
    # the same square float32 GEMM through numpy's own BLAS: an independent check of the peak
    plain = numpy_gemm_gflops(settings.peak_n, settings.peak_repeats)
    machine["peak_check"] = {
        "numpy_fp32_gflops": plain,
        "ratio": machine["peak_gflops"]["fp32"] / plain,
        "method": "square float32 numpy.matmul, same n and timing (numpy's BLAS threads)",
    }
    if device.type == "cuda":
        machine["peak_gflops_cuda"] = measure_peaks(
            device, settings.peak_n_cuda, settings.peak_repeats
        )
        machine["peak_gemm"]["n_cuda"] = settings.peak_n_cuda
        if torch.backends.cudnn.allow_tf32 and not torch.backends.cuda.matmul.allow_tf32:
            notes.append(
                "CUDA: cuDNN may run float32 convolutions in TF32 (torch.backends.cudnn."
                "allow_tf32) while the float32 GEMM peak is plain float32: a float32 path's "
                "CUDA efficiency can exceed 1"
            )
    if "inference" in settings.sections:
        from monopp.perf.inference import benchmark_inference

        kw = dict(
            height=settings.height,
            width=settings.width,
            repeats=settings.repeats,
            repeats_b8=settings.repeats_b8,
            batch=settings.batch,
            compile_paths=settings.compile,
            onnx=settings.onnx,
            checkpoint=settings.checkpoint,
            num_layers=settings.layers[0],
        )
        _log(f"inference on the CPU at {settings.width}x{settings.height}", quiet)
        result["inference"] = benchmark_inference(device="cpu", peaks=machine["peak_gflops"], **kw)
        if device.type == "cuda":
            _log("inference on CUDA", quiet)
            result["inference_cuda"] = benchmark_inference(
                device=device, peaks=machine["peak_gflops_cuda"], **kw
            )
        if not settings.checkpoint:
            notes.append(
                "inference used an untrained stand-in student (BatchNorm statistics of rendered "
                "frames, depths of a few to tens of metres); --checkpoint times a trained one"
            )
    if "train" in settings.sections:
        result["train"] = _train_section(settings, device, quiet)
    if "loader" in settings.sections:
        result["loader"] = _loader_section(settings, result.get("train"), quiet)
    result["targets"] = evaluate_targets(result)
    result["notes"] = notes
    result["seconds"] = time.perf_counter() - started
    return result


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``monopp.benchmark``."""
    parser = OneLineParser(
        prog=PROG,
        description="Inference paths, training steps and the loader of monopp against the "
        "Monodepth2-style baseline, measured in one process.",
        epilog="example: python -m monopp.benchmark --quick --json benchmarks/cpu.json",
    )
    parser.add_argument("--quick", action="store_true", help="fewer rounds, no torch.compile")
    parser.add_argument("--json", metavar="FILE", help="write the results as JSON")
    parser.add_argument("--markdown", metavar="FILE", help="write the tables as markdown")
    parser.add_argument(
        "--from-json", metavar="FILE", help="measure nothing: print (and --markdown) a saved run"
    )
    parser.add_argument(
        "--sections",
        default=",".join(SECTIONS),
        help=f"comma-separated subset of {','.join(SECTIONS)} (default: all)",
    )
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    parser.add_argument(
        "--threads", type=int, default=0, help="torch intra-op threads (default: torch's)"
    )
    parser.add_argument("--checkpoint", metavar="CKPT", help="time this checkpoint's student")
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument(
        "--compile",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="include torch.compile (default: on, off with --quick)",
    )
    parser.add_argument(
        "--onnx", action=argparse.BooleanOptionalAction, default=True, help="ONNX Runtime path"
    )
    parser.add_argument("--repeats", type=int, help="inference rounds at batch 1")
    parser.add_argument("--train-batch", type=int, help="samples per training step")
    parser.add_argument("--train-repeats", type=int, help="timed training rounds")
    parser.add_argument("--shared", metavar="DIR", help="shared folder with the KITTI frames")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return parser


def _settings(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Settings:
    sections = tuple(x.strip() for x in args.sections.split(",") if x.strip())
    unknown = [x for x in sections if x not in SECTIONS]
    if unknown or not sections:
        parser.error(f"--sections: unknown {unknown or 'empty'}; choose from {','.join(SECTIONS)}")
    for name in ("height", "width"):
        value = getattr(args, name)
        if value < 64 or value % 32:
            parser.error(f"--{name} must be a multiple of 32, at least 64, got {value}")
    for name in ("repeats", "train_batch", "train_repeats", "threads"):
        value = getattr(args, name)
        if value is not None and value < (0 if name == "threads" else 1):
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: CUDA is not available")
    if args.checkpoint and not Path(args.checkpoint).is_file():
        parser.error(f"--checkpoint {args.checkpoint} does not exist")
    dh, dw = demo_size()
    changes: dict[str, Any] = dict(
        height=args.height,
        width=args.width,
        demo_height=dh,
        demo_width=dw,
        sections=sections,
        device=args.device,
        threads=args.threads,
        checkpoint=args.checkpoint,
        onnx=args.onnx,
        shared=args.shared,
    )
    if args.compile is not None:
        changes["compile"] = args.compile
    for name, key in (
        ("repeats", "repeats"),
        ("train_batch", "train_batch"),
        ("train_repeats", "train_repeats"),
    ):
        if getattr(args, name) is not None:
            changes[key] = getattr(args, name)
    return Settings.quick(**changes) if args.quick else replace(Settings(), **changes)


def _write(path: str, text: str) -> None:
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(text)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0, or 2 for a usage error)."""
    from monopp.perf.report import format_report, markdown

    parser = build_parser()
    args = parser.parse_args(argv)
    command = "python -m monopp.benchmark " + " ".join(sys.argv[1:] if argv is None else argv)
    if args.from_json:
        try:
            result = json.loads(Path(args.from_json).read_text())
        except (OSError, ValueError) as error:
            parser.error(f"--from-json {args.from_json}: {error}")
        command = result.get("command", command)
    else:
        result = run_benchmark(_settings(parser, args), quiet=args.quiet)
        result["command"] = command.strip()
    for line in format_report(result):
        print(line)
    if args.json and not args.from_json:
        _write(args.json, json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.markdown:
        _write(args.markdown, markdown(result, result.get("command")))
        print(f"wrote {args.markdown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
