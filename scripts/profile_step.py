"""Where a training step spends its time, by kind of op (torch.profiler).

    python scripts/profile_step.py [--height 192] [--width 640] [--batch 1]
        [--layers 50 50 18] [--kinds baseline stage1] [--warmup 1] [--threads 1]
        [--json FILE]

Builds the steps of ``monopp.benchmark``'s training section (:func:`monopp.perf.training.
make_runners`: the Monodepth2-style baseline, MonoPP stage 1 and stage 3) at the given size,
runs each ``--warmup`` times untimed (Adam state, oneDNN primitives), then profiles one more
step of each and prints a markdown table: milliseconds and share of the step per category.

Every profiled op's *self* time (its time minus its children's) is given to one category, so
the categories add up to the profiled op time exactly; what the profiler saw of the step
beyond its ops (Python, the autograd engine's bookkeeping) is the "untracked" row, so all the
rows add up to the step's wall time under the profiler. The category of an op is decided by,
in this order:

1. ``optimizer``: anything under ``Optimizer.step`` (Adam's update);
2. ``ssim``: anything under :func:`monopp.losses.photometric.ssim_error` (its avg_pool2d and
   element-wise maths, forward; the backward of those ops lands in their own categories);
   ``masks``: anything under the mask builders (M_auto, M_cert, M_static, M_flat), which
   the script wraps in ``record_function`` regions for the profile only;
3. the op itself or the nearest op above it: convolution, matmul, grid_sample, avg_pool,
   interpolate, batch_norm, copy (copies, cat, layout changes), sync (``item()``: a
   host-device sync on a GPU), elementwise (point-wise maths and reductions), else
   ``other``;
4. convolution, grid_sample, avg_pool, interpolate, batch_norm and elementwise are split
   into ``fwd`` and ``bwd`` (under the autograd engine).

The profiler's overhead per op inflates the small ops (element-wise, masks) against the
large ones: read the shares as where the time goes, and the benchmark's step times as what
it is.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import platform
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any

import torch
from torch.profiler import ProfilerActivity, profile, record_function

ORDER = (
    "convolution fwd",
    "convolution bwd",
    "matmul",
    "batch_norm fwd",
    "batch_norm bwd",
    "grid_sample fwd",
    "grid_sample bwd",
    "ssim",
    "avg_pool fwd",
    "avg_pool bwd",
    "interpolate fwd",
    "interpolate bwd",
    "masks",
    "elementwise fwd",
    "elementwise bwd",
    "copy",
    "sync",
    "optimizer",
    "other",
    "untracked",
)

_OP_KINDS = (
    ("convolution", ("conv", "mkldnn_convolution", "slow_conv")),
    ("matmul", ("aten::mm", "aten::bmm", "aten::addmm", "aten::matmul", "aten::linear",
                "aten::baddbmm", "aten::linalg_")),
    ("grid_sample", ("grid_sampler",)),
    ("avg_pool", ("avg_pool",)),
    ("interpolate", ("upsample", "interpolate", "adaptive_avg_pool")),
    ("batch_norm", ("batch_norm",)),
    ("sync", ("aten::item", "aten::_local_scalar_dense", "aten::is_nonzero")),
    ("copy", ("aten::copy_", "aten::cat", "aten::clone", "aten::contiguous", "aten::to",
              "aten::_to_copy", "aten::stack", "aten::repeat", "aten::pad", "reflection_pad",
              "aten::constant_pad", "aten::expand", "aten::view", "aten::reshape",
              "aten::permute", "aten::slice", "aten::select", "aten::index", "aten::gather",
              "aten::unsqueeze", "aten::squeeze", "aten::transpose", "aten::t",
              "aten::as_strided", "aten::empty", "aten::zeros", "aten::ones", "aten::full",
              "aten::new_", "aten::resize_", "aten::fill_", "aten::zero_", "aten::detach",
              "aten::narrow", "aten::split", "aten::chunk", "aten::unbind", "aten::alias",
              "aten::_unsafe_view")),
    ("elementwise", ("aten::",)),
)  # fmt: skip
_SPLIT = {"convolution", "grid_sample", "avg_pool", "interpolate", "batch_norm", "elementwise"}
_MASK_FUNCTIONS = (
    ("monopp.method", "certainty_mask"),
    ("monopp.method", "static_mask"),
    ("monopp.method", "flat_area_mask"),
    ("monopp.losses.terms", "automask"),
)


def _op_kind(name: str) -> str | None:
    if name.startswith("aten::") or "conv" in name:
        for kind, keys in _OP_KINDS:
            if any(name.startswith(k) if k.startswith("aten::") else k in name for k in keys):
                return kind
    return None


def _category(event) -> str:
    """The category of one profiled event (see the module docstring)."""
    backward = False
    region = kind = None
    node = event
    while node is not None:
        name = node.name
        if name.startswith("Optimizer.step") or name.startswith("Optimizer.zero_grad"):
            return "optimizer"
        if name.startswith("autograd::engine::evaluate_function"):
            backward = True
        if name == "monopp::ssim" and region is None:
            region = "ssim"
        elif name == "monopp::masks" and region is None:
            region = "masks"
        # the outermost op decides: conv2d over its as_strided / copies is convolution
        op = _op_kind(name)
        if op is not None:
            kind = op
        node = node.cpu_parent
    if region is not None and not backward:
        return region
    if kind is None:
        return "other"
    if kind in _SPLIT:
        return f"{kind} {'bwd' if backward else 'fwd'}"
    return kind


def _labelled(fn: Callable, label: str) -> Callable:
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with record_function(label):
            return fn(*args, **kwargs)

    return wrapper


@contextlib.contextmanager
def labelled_regions() -> Iterator[None]:
    """SSIM and the mask builders inside ``record_function`` regions, for the profile only."""
    import importlib

    patches = [("monopp.losses.photometric", "ssim_error", "monopp::ssim")]
    patches += [(mod, fn, "monopp::masks") for mod, fn in _MASK_FUNCTIONS]
    saved = []
    try:
        for mod_name, fn_name, label in patches:
            module = importlib.import_module(mod_name)
            original = getattr(module, fn_name)
            saved.append((module, fn_name, original))
            setattr(module, fn_name, _labelled(original, label))
        yield
    finally:
        for module, fn_name, original in reversed(saved):
            setattr(module, fn_name, original)


def categorise(events) -> dict[str, float]:
    """Milliseconds of self CPU time per category over a profiler's function events."""
    out: dict[str, float] = {}
    for event in events:
        if event.device_type != torch.autograd.DeviceType.CPU:
            continue
        cat = _category(event)
        out[cat] = out.get(cat, 0.0) + event.self_cpu_time_total / 1e3
    return out


def profile_step(step: Callable[[], Any]) -> dict[str, Any]:
    """Profile one call of ``step``: wall ms, profiled op ms and ms per category."""
    with labelled_regions():
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            start = time.perf_counter()
            step()
            wall_ms = (time.perf_counter() - start) * 1e3
    events = prof.events()
    cats = categorise(events)
    op_ms = sum(cats.values())
    cats["untracked"] = max(wall_ms - op_ms, 0.0)
    return {"wall_ms": wall_ms, "op_ms": op_ms, "categories": cats, "ops": len(events)}


def run(
    height: int,
    width: int,
    batch: int = 1,
    layers: tuple[int, int, int] = (50, 50, 18),
    kinds: tuple[str, ...] = ("baseline", "stage1"),
    warmup: int = 1,
    seed: int = 0,
) -> dict[str, Any]:
    """Profile one step of each kind after ``warmup`` untimed steps (see the module docstring)."""
    from monopp.perf.training import make_runners, monopp_config, synthetic_batch

    cfg = monopp_config(height, width, *layers)
    data = synthetic_batch(height, width, batch, seed)
    runners = make_runners(cfg, "cpu", kinds, seed)
    for _ in range(warmup):
        for runner in runners.values():
            runner.step(data)
    steps = {}
    for name, runner in runners.items():
        steps[name] = profile_step(lambda r=runner: r.step(data))
    return {
        "height": height,
        "width": width,
        "batch": batch,
        "layers": list(layers),
        "threads": torch.get_num_threads(),
        "cpu": _cpu_name(),
        "torch": torch.__version__,
        "steps": steps,
    }


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def markdown(result: dict[str, Any]) -> str:
    """The table: one row per category, ms and share of each step's wall time."""
    steps = result["steps"]
    names = list(steps)
    lines = [
        f"{result['width']}x{result['height']}, batch {result['batch']}, layers "
        f"{'/'.join(map(str, result['layers']))}, {result['cpu']}, {result['threads']} "
        f"thread(s), torch {result['torch']}; ms of one step under torch.profiler",
        "",
        "| category | " + " | ".join(f"{n} ms | {n} %" for n in names) + " |",
        "|---|" + "---|---|" * len(names),
    ]
    cats = [c for c in ORDER if any(c in s["categories"] for s in steps.values())]
    cats += sorted({c for s in steps.values() for c in s["categories"]} - set(cats))
    for cat in cats:
        cells = []
        for n in names:
            ms = steps[n]["categories"].get(cat, 0.0)
            cells.append(f"{ms:.1f} | {100 * ms / steps[n]['wall_ms']:.1f}")
        lines.append(f"| {cat} | " + " | ".join(cells) + " |")
    lines.append(
        "| **step (wall)** | "
        + " | ".join(f"**{steps[n]['wall_ms']:.1f}** | 100" for n in names)
        + " |"
    )
    if "baseline" in steps:
        base = steps["baseline"]["categories"]
        for n in names:
            if n == "baseline":
                continue
            extra = {
                c: steps[n]["categories"].get(c, 0.0) - base.get(c, 0.0)
                for c in set(base) | set(steps[n]["categories"])
            }
            top = sorted(extra.items(), key=lambda kv: -kv[1])[:6]
            lines.append("")
            lines.append(
                f"{n} - baseline, largest differences (ms): "
                + ", ".join(f"{c} {ms:+.0f}" for c, ms in top)
            )
    return "\n".join(lines) + "\n"


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Profile the benchmark's training steps and sum the time by op category.",
        epilog="example: OMP_NUM_THREADS=1 python scripts/profile_step.py --json prof.json",
    )
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--batch", type=int, default=1, help="samples per step (--quick: 1)")
    parser.add_argument(
        "--layers", type=int, nargs=3, default=(50, 50, 18), metavar=("MONO", "WARP", "POSE")
    )
    parser.add_argument(
        "--kinds",
        nargs="+",
        default=("baseline", "stage1"),
        choices=("baseline", "stage1", "stage3"),
        help="which steps to profile",
    )
    parser.add_argument("--warmup", type=int, default=1, help="untimed steps of each kind first")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = _parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    result = run(
        args.height, args.width, args.batch, tuple(args.layers), tuple(args.kinds), args.warmup
    )
    result["omp_num_threads"] = os.environ.get("OMP_NUM_THREADS")
    sys.stdout.write(markdown(result))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
