"""The output of a depth evaluation: the printed table and the result files.

:func:`format_table` gives the community's table (LaTeX-ready); :func:`write_results` writes
``metrics.json`` (:func:`monopp.evaluation.scoring.summarize`'s dict), ``metrics.csv`` (the
means, overall, per distance bin and per label class where there are label maps) and
``per_image.csv``.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from monopp.evaluation.metrics import METRIC_NAMES
from monopp.evaluation.scoring import ROWS, ImageResult

__all__ = ["format_table", "write_results"]


def format_table(summary: dict[str, Any]) -> str:
    """The community's table: one row per scaling, abs_rel ... a3 with 3 decimals.

    Columns are separated by ``&`` and rows end in a double backslash (LaTeX-ready).
    """
    rows = [r for r in ROWS if r in summary]
    pp = "with" if summary.get("post_process") else "without"
    lines = [
        f"{summary['split']}: {summary['num_images']} images, {pp} post-processing",
        (f"{'':<14}" + "".join(f"| {name:>8} " for name in METRIC_NAMES)).rstrip(),
    ]
    for row in rows:
        values = "".join(f"& {summary[row][k]:8.3f} " for k in METRIC_NAMES)
        lines.append(f"{row:<14}{values}\\\\")
    if "median" in summary:
        m = summary["median"]
        lines.append(
            f"median scaling ratios | med: {m['ratio_median']:.3f} | std: {m['ratio_std']:.3f}"
        )
    if "camera_height" in summary:
        c = summary["camera_height"]
        lines.append(
            f"camera-height scales ({c['method']}) | med: {c['scale_median']:.3f} | "
            f"std: {c['scale_std']:.3f} | no estimate: {c['failures']} | "
            f"trapezoid fallback: {c['fallbacks']}"
        )
    for row in rows:
        classes = summary.get("classes", {}).get(row)
        if classes:
            parts = [
                f"{name} {e['abs_rel']:.3f} / {e['a1']:.3f} / x{e['depth_scale']:.2f} "
                f"({100 * e['pixel_share']:.0f}%)"
                for name, e in classes.items()
            ]
            lines.append(
                f"per class, {row}: abs_rel / a1 / pred:GT (pixels) | " + " | ".join(parts)
            )
    return "\n".join(lines)


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def write_results(
    output: str | Path,
    summary: dict[str, Any],
    results: Sequence[ImageResult],
    rows: Sequence[str],
) -> dict[str, Path]:
    """Write ``metrics.json``, ``metrics.csv`` and ``per_image.csv`` into ``output``.

    ``metrics.csv`` has one line per (row, bin) with ``bin`` = "all" for the overall means and
    ``class:<name>`` for a label class's;
    ``per_image.csv`` one line per image with every row's metrics, the median ratio and the
    camera-height scale. Non-finite numbers are written as JSON null / empty CSV cells.

    Args:
        output: Folder (created).
        summary: :func:`monopp.evaluation.scoring.summarize`'s result.
        results: The per-image results.
        rows: The rows computed.

    Returns:
        {"json", "csv", "per_image"} paths.
    """
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    paths = {
        "json": output / "metrics.json",
        "csv": output / "metrics.csv",
        "per_image": output / "per_image.csv",
    }
    paths["json"].write_text(json.dumps(_json_safe(summary), indent=2) + "\n")

    def cell(value: Any) -> Any:
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            return ""
        return f"{value:.6g}" if isinstance(value, float) else value

    with paths["csv"].open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["row", "bin", "num_images", "num_pixels", *METRIC_NAMES])
        for row in rows:
            pixels = sum(r.num_pixels for r in results)
            writer.writerow(
                [row, "all", summary["num_images"], pixels]
                + [cell(summary[row][k]) for k in METRIC_NAMES]
            )
            for label, entry in summary["bins"][row].items():
                writer.writerow(
                    [row, label, entry["num_images"], entry["num_pixels"]]
                    + [cell(entry[k]) for k in METRIC_NAMES]
                )
            for name, entry in summary.get("classes", {}).get(row, {}).items():
                writer.writerow(
                    [row, f"class:{name}", entry["num_images"], entry["num_pixels"]]
                    + [cell(entry[k]) for k in METRIC_NAMES]
                )
    with paths["per_image"].open("w", newline="") as f:
        writer = csv.writer(f)
        header = ["index", "name", "num_pixels"]
        header += [f"{row}_{k}" for row in rows for k in METRIC_NAMES]
        if "median" in rows:
            header.append("median_ratio")
        if "camera_height" in rows:
            header += ["camera_height_scale", "estimated_height", "known_height", "fallback"]
        writer.writerow(header)
        for r in results:
            line = [r.index, r.name, r.num_pixels]
            line += [cell(r.metrics[row][k]) for row in rows for k in METRIC_NAMES]
            if "median" in rows:
                line.append(cell(r.ratio))
            if "camera_height" in rows:
                line += [
                    cell(r.scale),
                    cell(r.estimated_height),
                    cell(r.known_height),
                    int(r.fallback),
                ]
            writer.writerow(line)
    return paths
