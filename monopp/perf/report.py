"""The benchmark's machine description, targets, console table and markdown.

Everything here reads the result dictionary that ``python -m monopp.benchmark --json`` writes,
so a table can be remade from a saved JSON file (:func:`markdown`).
"""

from __future__ import annotations

import os
import platform
import re
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "SUPERSEDED",
    "TARGETS",
    "cpu_flags",
    "evaluate_targets",
    "format_report",
    "machine_info",
    "markdown",
]

TARGETS = {
    "fp32_efficiency_min": 0.7,
    "stage1_overhead_max": 1.15,
    "stage3_overhead_max": 1.15,
    "loader_ratio_min": 1.5,
    "peak_agreement_max": 0.3,
    "rel_diff_max": 0.01,
    "inference_best_ratio_min": 3.0,
    "stage1_ratio_max": 2.3,
    "stage3_ratio_max": 1.5,
    "stage1_amp_ratio_max": 1.3,
    "stage3_amp_ratio_max": 0.8,
}
"""The targets. "Done when" (relative to this machine, so they hold on any CPU): the fastest
valid float32 inference path reaches >= 70 % of the machine's float32 GEMM peak; each stage's
overhead (time ratio / FLOP ratio to the baseline step) is <= 1.15; the loader delivers
>= 1.5x what training consumes; every path that counts is within 1 % of fp32 (the validity
tolerance of :mod:`monopp.perf.inference`); the GEMM peak agrees with numpy's float32 matmul
within 30 % (``peak_agreement_max``). Reported only (:data:`SUPERSEDED`): the earlier
fixed ratios, fastest path >= 3x the baseline and stage 1 <= 2.3x / stage 3 <= 1.5x the
baseline step. Reported where bf16 is native (:data:`REPORTED`, not "done when" checks):
the whole step under ``train.precision = "bf16"``, stage 1 <= 1.3x and stage 3 <= 0.8x the
float32 baseline step."""

REPORTED = ("stage1_amp_ratio", "stage3_amp_ratio")
"""Targets the benchmark reports that are not "done when" checks and replace nothing."""

SUPERSEDED = {
    "inference_best_ratio": "fp32_efficiency",
    "stage1_ratio": "stage1_overhead",
    "stage3_ratio": "stage3_overhead",
    "stage3_bf16_ratio": "stage3_overhead",
}
"""Fixed-ratio targets kept in the report but not "done when" checks, and what replaced them:
a speed-up over a float32 baseline depends on whether the CPU has bf16 matrix units (an
AVX2-only CPU has no faster precision to switch to), and a fixed step ratio includes the
method's own extra FLOPs (stage 1's FLOP ratio alone is above 2.3)."""

_MATRIX_FLAGS = ("avx512_bf16", "amx_bf16", "amx_tile", "amx_int8", "avx512_fp16", "avx512f")


def cpu_flags() -> list[str]:
    """This CPU's bf16 / AMX / AVX-512 feature flags (Linux /proc/cpuinfo; [] elsewhere)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return []
    match = re.search(r"^flags\s*:\s*(.*)$", text, re.MULTILINE)
    flags = set(match.group(1).split()) if match else set()
    return [f for f in _MATRIX_FLAGS if f in flags]


def _cpu_model() -> str:
    try:
        text = Path("/proc/cpuinfo").read_text()
        match = re.search(r"^model name\s*:\s*(.*)$", text, re.MULTILINE)
        if match:
            return match.group(1).strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict[str, Any]:
    """What the numbers were measured on."""
    from monopp.deploy.paths import cpu_has_bf16

    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count()
    info: dict[str, Any] = {
        "cpu": _cpu_model(),
        "cores": cores,
        "cpu_flags": cpu_flags(),
        "cpu_bf16": cpu_has_bf16(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    try:
        import onnxruntime

        info["onnxruntime"] = onnxruntime.__version__
    except ImportError:
        info["onnxruntime"] = None
    info["gpu"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return info


def _target(name: str, value: float, bound: float, at_least: bool) -> dict[str, Any]:
    entry: dict[str, Any] = {
        "value": value,
        "target": f"{'>=' if at_least else '<='} {bound}",
        "met": value >= bound if at_least else value <= bound,
        "done_when": name not in SUPERSEDED and name not in REPORTED,
    }
    if name in SUPERSEDED:
        entry["superseded_by"] = SUPERSEDED[name]
    return entry


def evaluate_targets(result: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each target that the result measured: its value, the bound and whether it is met.

    Every entry also says whether it is a "done when" check (``done_when``); the superseded
    fixed ratios are reported with ``done_when`` false and what replaced them.
    """
    out: dict[str, dict[str, Any]] = {}
    check = (result.get("machine") or {}).get("peak_check") or {}
    if check.get("ratio") is not None:
        # the reported fp32 peak against numpy's GEMM: within 30 % either way
        bound = TARGETS["peak_agreement_max"]
        ratio = check["ratio"]
        out["peak_vs_plain_gemm"] = {
            "value": ratio,
            "target": f"within {bound:.0%} of numpy.matmul",
            "met": 1 / (1 + bound) <= ratio <= 1 + bound,
            "done_when": True,
        }
    inf = result.get("inference") or {}
    if inf.get("fp32_efficiency") is not None:
        out["fp32_efficiency"] = _target(
            "fp32_efficiency", inf["fp32_efficiency"], TARGETS["fp32_efficiency_min"], True
        )
    if inf.get("best_ratio") is not None:
        out["inference_best_ratio"] = _target(
            "inference_best_ratio", inf["best_ratio"], TARGETS["inference_best_ratio_min"], True
        )
    train = result.get("train") or {}
    for stage in ("stage1", "stage3"):
        if train.get(f"{stage}_overhead") is not None:
            out[f"{stage}_overhead"] = _target(
                f"{stage}_overhead", train[f"{stage}_overhead"],
                TARGETS[f"{stage}_overhead_max"], False,
            )  # fmt: skip
    for stage in ("stage1", "stage3", "stage3_bf16", "stage1_amp", "stage3_amp"):
        if train.get(f"{stage}_ratio") is not None:
            bound = TARGETS[f"{stage.removesuffix('_bf16')}_ratio_max"]
            out[f"{stage}_ratio"] = _target(f"{stage}_ratio", train[f"{stage}_ratio"], bound, False)
    loader = result.get("loader") or {}
    if loader.get("ratio_to_training") is not None:
        out["loader_ratio"] = _target(
            "loader_ratio", loader["ratio_to_training"], TARGETS["loader_ratio_min"], True
        )
    return out


def _f(value: Any, digits: int = 1, suffix: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "NO"
    return f"{value:.{digits}f}{suffix}"


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.2f}%"


def _eff(value: float | None, precision: str | None) -> str:
    """An efficiency as "% of the peak (precision)", e.g. "41.3 (fp32)"."""
    return "-" if value is None else f"{100 * value:.1f} ({precision or 'fp32'})"


def _machine_line(m: dict[str, Any]) -> str:
    flags = " ".join(m.get("cpu_flags") or []) or "none"
    gpu = f", GPU {m['gpu']}" if m.get("gpu") else ", no GPU"
    load = m.get("load_average")
    load_text = f", load average {load[0]:.2f}" if load else ""
    peaks = ""
    for key, where in (("peak_gflops", "CPU"), ("peak_gflops_cuda", "CUDA")):
        if m.get(key):
            n = (m.get("peak_gemm") or {}).get("n_cuda" if where == "CUDA" else "n")
            measured = ", ".join(
                f"{v:.0f} {k}" if v is not None else f"- {k} (not native)"
                for k, v in m[key].items()
            )
            peaks += f"; {where} GEMM peak (GFLOP/s, n={n}): {measured}"
    check = m.get("peak_check")
    if check:
        peaks += (
            f" (numpy.matmul {check['numpy_fp32_gflops']:.0f} fp32: peak / numpy "
            f"{check['ratio']:.2f})"
        )
    return (
        f"{m['cpu']}, {m['cores']} cores (bf16/AMX flags: {flags}), torch {m['torch']}, "
        f"{m['torch_threads']} threads, onnxruntime {m.get('onnxruntime') or 'absent'}"
        f"{gpu}{load_text}{peaks}"
    )


def _efficiency_line(inf: dict[str, Any]) -> str:
    peaks = inf.get("peak_gflops") or {}
    text = (
        f"efficiency = achieved conv + matmul FLOP/s (2 per multiply-accumulate; "
        f"{inf['gflop_per_image']:.2f} GFLOP per image, baseline "
        f"{inf['baseline_gflop_per_image']:.2f}) / the GEMM peak of the path's precision"
    )
    if inf.get("fp32_efficiency") is not None:
        text += (
            f"; fastest valid fp32 path {inf['fp32_path']}: {100 * inf['fp32_efficiency']:.1f} % "
            f"of {peaks.get('fp32', 0):.0f} GFLOP/s"
        )
    best = inf.get("best_path")
    if inf.get("best_efficiency") is not None and best:
        precision = inf["paths"][best].get("precision", "fp32")
        text += (
            f"; fastest valid path {best}: {100 * inf['best_efficiency']:.1f} % of the "
            f"{precision} peak"
        )
    return text


def _inference_rows(inf: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    header = [
        "path",
        "ms b1",
        "img/s b1",
        "x baseline b1",
        f"ms b{inf['batch']}",
        f"img/s b{inf['batch']}",
        f"x baseline b{inf['batch']}",
        "median rel. diff",
        "valid",
        "setup s",
        "% peak b1",
        f"% peak b{inf['batch']}",
    ]
    rows = [
        [
            "baseline (fp32, NCHW, 4 scales)",
            _f(inf["baseline_ms"]),
            _f(inf["baseline_images_per_s"]),
            "1.00",
            _f(inf.get("baseline_ms_b8")),
            _f(inf.get("baseline_images_per_s_b8")),
            "1.00",
            _pct(inf.get("baseline_rel_diff")),
            "-",
            "-",
            _eff(inf.get("baseline_efficiency"), "fp32"),
            _eff(inf.get("baseline_efficiency_b8"), "fp32"),
        ]
    ]
    for name, p in sorted(inf["paths"].items(), key=lambda kv: kv[1]["ms"]):
        rows.append(
            [
                name,
                _f(p["ms"]),
                _f(p["images_per_s"]),
                _f(p["ratio"], 2),
                _f(p.get("ms_b8")),
                _f(p.get("images_per_s_b8")),
                _f(p.get("ratio_b8"), 2),
                _pct(p["rel_diff"]),
                _f(p["valid"]),
                _f(p.get("setup_s"), 1),
                _eff(p.get("efficiency"), p.get("precision")),
                _eff(p.get("efficiency_b8"), p.get("precision")),
            ]
        )
    return header, rows


def _train_rows(train: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    header = [
        "size", "batch", "step", "s/step", "x baseline", "overhead", "samples/s", "peak MiB",
        "state MiB",
    ]  # fmt: skip
    rows = []
    for key, t in train.get("sizes", {}).items():
        for kind in ("baseline", "stage1", "stage3", "stage3_bf16", "stage1_amp", "stage3_amp"):
            if f"{kind}_step_s" not in t:
                continue
            flops = t.get("flops", {}).get(f"{kind}_ratio")
            ratio = "1.00" if kind == "baseline" else _f(t.get(f"{kind}_ratio"), 2)
            if kind.endswith("_amp"):
                # the FLOPs run at bf16 speed: the fp32 stage's time / this one's instead
                if t.get(f"{kind}_speedup") is not None:
                    ratio += f" ({t[f'{kind}_speedup']:.2f}x faster than fp32)"
            elif flops is not None:
                ratio += f" (FLOPs {flops:.2f})"
            rows.append(
                [
                    key,
                    str(t["batch_size"]),
                    {"baseline": "baseline (Monodepth2)", "stage1": "stage 1 (teacher trains)",
                     "stage3": "stage 3 (teacher frozen)",
                     "stage3_bf16": "stage 3, frozen teacher in bf16",
                     "stage1_amp": "stage 1, train.precision=bf16",
                     "stage3_amp": "stage 3, train.precision=bf16"}[kind],
                    _f(t[f"{kind}_step_s"], 3),
                    ratio,
                    "1.00" if kind == "baseline" else _f(t.get(f"{kind}_overhead"), 2),
                    _f(t[f"{kind}_samples_per_s"], 2),
                    _f(t.get(f"{kind}_peak_mib"), 0),
                    _f(t.get(f"{kind}_state_mib"), 0),
                ]
            )  # fmt: skip
    return header, rows


def _text_table(header: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(row: list[str]) -> str:
        return "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip()

    return [line(header), line(["-" * w for w in widths]), *map(line, rows)]


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return out + ["| " + " | ".join(r) + " |" for r in rows]


def _sections(result: dict[str, Any], table) -> list[str]:
    lines = [f"machine: {_machine_line(result['machine'])}"]
    settings = result.get("settings", {})
    if settings:
        lines.append(
            "settings: " + ", ".join(f"{k}={v}" for k, v in settings.items() if v is not None)
        )
    gpu = result["machine"].get("gpu")
    for key in ("inference", "inference_cuda"):
        inf = result.get(key)
        if not inf:
            continue
        where = f"{inf['device']} ({gpu})" if inf["device"].startswith("cuda") else inf["device"]
        lines += [
            "",
            f"inference on {where}: {inf['student']}, {inf['width']}x"
            f"{inf['height']}, median of {inf['repeats']} rounds at batch 1 and "
            f"{inf['repeats_b8']} at batch {inf['batch']}, paths timed in turn with the "
            "baseline",
        ]
        lines += table(*_inference_rows(inf))
        best = inf.get("best_path")
        if best:
            lines.append(
                f"fastest valid path: {best}, {inf['best_ratio']:.2f}x the baseline at batch 1; "
                f"monopp.infer default: {inf['infer_default']} "
                f"({inf['paths'].get(inf['infer_default'], {}).get('ratio', 1.0):.2f}x)"
            )
        if "gflop_per_image" in inf:
            lines.append(_efficiency_line(inf))
        for name, reason in inf.get("skipped", {}).items():
            lines.append(f"skipped {name}: {reason}")
        for name, p in inf["paths"].items():
            for note in p.get("notes", []):
                lines.append(f"note {name}: {note}")
    train = result.get("train")
    if train:
        lines += ["", f"training step ({train['device']}, {train['note']})"]
        lines += table(*_train_rows(train))
    loader = result.get("loader")
    if loader:
        lines.append("")
        if loader.get("skipped"):
            lines.append(f"loader: skipped ({loader['skipped']})")
        else:
            text = (
                f"loader: {loader['source']}, {loader['image_ext']}, {loader['width']}x"
                f"{loader['height']}, {loader['workers']} workers, batch {loader['batch_size']}: "
                f"{loader['samples_per_s']:.1f} samples/s"
            )
            if loader.get("training_samples_per_s"):
                text += (
                    f"; training consumes {loader['training_samples_per_s']:.2f} samples/s "
                    f"({loader['training_reference']}): {loader['ratio_to_training']:.1f}x"
                )
            lines.append(text)
    targets = result.get("targets") or {}
    if targets:
        done = {n: t for n, t in targets.items() if t.get("done_when")}
        met = sum(bool(t["met"]) for t in done.values())
        lines += [
            "",
            f"targets ({met} of {len(done)} done-when checks met):" if done else "targets:",
        ]
        for name, t in targets.items():
            text = f"  {name}: {t['value']:.2f} (target {t['target']}): " + (
                "met" if t["met"] else "NOT met"
            )
            if not t.get("done_when", True):
                replaced = t.get("superseded_by")
                text += f" (reported only, superseded by {replaced})" if replaced else (
                    " (reported only)"
                )
            lines.append(text)
    for note in result.get("notes", []):
        lines.append(f"note: {note}")
    return lines


def format_report(result: dict[str, Any]) -> list[str]:
    """The console report: machine, inference table(s), training table, loader, targets."""
    return _sections(result, _text_table)


def markdown(result: dict[str, Any], command: str | None = None) -> str:
    """The same report as markdown tables (for BENCHMARKS.md), measured numbers only."""
    out: list[str] = []
    kind = ""  # of the previous line: "table", "list" or "text"
    lines = ([f"Measured with `{command}`."] if command else []) + _sections(result, _md_table)
    for line in lines:
        if not line:
            kind = ""
            continue
        now = "table" if line.startswith("|") else "text"
        if line.startswith(("skipped", "note", "  ")):
            now, line = "list", "- " + line.strip()
        if out and (now != kind or now == "text"):
            out.append("")
        out.append(line)
        kind = now
    return "\n".join(out) + "\n"
