"""Markdown tables of evaluation results, the metric-scale check of the demo, Table 3 flags.

Everything here reads the ``metrics.json`` that ``python -m monopp.evaluate`` writes (rows
``metric`` and ``median`` with :data:`METRIC_NAMES`; ``median`` also ``ratio_median`` and
``ratio_std``; non-finite numbers stored as null) and formats it; no number is computed
that the evaluation did not write, except the ratio of two of its AbsRel values.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from monopp.config import Config
from monopp.evaluation.metrics import METRIC_NAMES

__all__ = [
    "ABLATION_COLUMNS",
    "METRIC_LABELS",
    "ablation_flags",
    "MetricClaim",
    "check_metric_claim",
    "class_rows",
    "format_value",
    "markdown_table",
    "metrics_rows",
    "read_metrics",
]

METRIC_LABELS = {
    "abs_rel": "AbsRel",
    "sq_rel": "SqRel",
    "rmse": "RMSE",
    "rmse_log": "RMSElog",
    "a1": "d1",
    "a2": "d2",
    "a3": "d3",
}
"""Column names of the paper's tables (d1 = delta < 1.25, d2 < 1.25^2, d3 < 1.25^3)."""

ABLATION_COLUMNS = ("L_res", "L_pp", "L_consist", "L_homo", "M_static", "M_cert")
"""The component columns of the paper's Table 3, in its order."""

RATIO_TOLERANCE = 0.1
"""The demo's claim: the median ratio GT/pred lies within 1 +- this."""

ABS_REL_FACTOR = 1.3
"""The demo's claim: metric AbsRel <= this x the median-scaled AbsRel."""


def read_metrics(path: str | Path) -> dict[str, Any]:
    """Read ``metrics.json`` (a file, or the folder holding it) and check it has both rows.

    Raises:
        FileNotFoundError: The file does not exist.
        ValueError: It is not the JSON of ``monopp.evaluate`` with the metric and median rows.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "metrics.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    try:
        summary = json.loads(path.read_text())
    except ValueError as error:
        raise ValueError(f"{path} is not valid JSON: {error}") from None
    missing = [row for row in ("metric", "median") if not isinstance(summary.get(row), dict)]
    if missing:
        raise ValueError(
            f"{path} has no {' and '.join(missing)} row (evaluate with --scaling both)"
        )
    return summary


def format_value(value: Any, digits: int = 3) -> str:
    """A number with ``digits`` decimals; "n/a" for None, NaN or infinity."""
    if value is None or isinstance(value, bool):
        return "n/a"
    try:
        number = float(value)
    except (TypeError, ValueError):
        return "n/a"
    return f"{number:.{digits}f}" if math.isfinite(number) else "n/a"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub markdown table (cells converted with ``str``; ``|`` escaped)."""

    def cell(value: Any) -> str:
        return str(value).replace("|", "\\|").replace("\n", " ")

    lines = [
        "| " + " | ".join(cell(h) for h in header) + " |",
        "| " + " | ".join("---" for _ in header) + " |",
    ]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def metrics_rows(summary: dict[str, Any], rows: Sequence[str] = ("metric", "median")) -> str:
    """The community table of one evaluation as markdown: a line per scaling row.

    Columns: the row, then AbsRel ... d3 (3 decimals), then the median ratio GT/pred and its
    standard deviation on the ``median`` line.
    """
    header = ["scaling", *(METRIC_LABELS[k] for k in METRIC_NAMES), "ratio GT/pred", "std"]
    body = []
    for row in rows:
        values = summary.get(row)
        if not isinstance(values, dict):
            continue
        ratio = [format_value(values.get("ratio_median")), format_value(values.get("ratio_std"))]
        body.append(
            [row, *(format_value(values.get(k)) for k in METRIC_NAMES)]
            + (ratio if "ratio_median" in values else ["", ""])
        )
    return markdown_table(header, body)


def class_rows(summaries: Sequence[tuple[str, dict[str, Any]]], row: str = "median") -> str | None:
    """Where the error lies: one line per label class, AbsRel and d1 of each evaluation.

    Args:
        summaries: (label, ``metrics.json`` content) pairs, e.g. the model and its control.
        row: The scaling row whose per-class numbers are shown.

    Returns:
        A markdown table (class, its share of the first evaluation's scored pixels, then
        AbsRel and d1 per evaluation), or None when the first evaluation has no per-class
        numbers (no label maps).
    """
    first = (summaries[0][1].get("classes") or {}).get(row) if summaries else None
    if not first:
        return None
    header = ["class", "pixels"]
    for label, _ in summaries:
        header += [f"{label}: AbsRel", f"{label}: d1"]
    body = []
    for name, entry in first.items():
        line = [name.replace("_", " "), f"{100 * entry['pixel_share']:.1f}%"]
        for _, summary in summaries:
            other = ((summary.get("classes") or {}).get(row) or {}).get(name) or {}
            line += [format_value(other.get("abs_rel")), format_value(other.get("a1"))]
        body.append(line)
    return markdown_table(header, body)


@dataclass(frozen=True)
class MetricClaim:
    """Whether an evaluation's depth is metric by the demo's criterion.

    Attributes:
        passed: both conditions hold (False when a number is missing).
        ratio: the median over images of median(GT) / median(pred) (1 = metric).
        ratio_std: its standard deviation over images.
        abs_rel_metric: AbsRel without any scaling.
        abs_rel_median: AbsRel after per-image median scaling.
        ratio_ok: ``|ratio - 1| <= ratio_tolerance``.
        abs_rel_ok: ``abs_rel_metric <= abs_rel_factor * abs_rel_median``.
        ratio_tolerance: the allowed distance of the ratio from 1.
        abs_rel_factor: the allowed factor between the two AbsRel values.
    """

    passed: bool
    ratio: float | None
    ratio_std: float | None
    abs_rel_metric: float | None
    abs_rel_median: float | None
    ratio_ok: bool
    abs_rel_ok: bool
    ratio_tolerance: float
    abs_rel_factor: float

    @property
    def verdict(self) -> str:
        """PASS or FAIL."""
        return "PASS" if self.passed else "FAIL"

    @property
    def abs_rel_ratio(self) -> float | None:
        """Metric AbsRel / median-scaled AbsRel (None when either is missing or 0)."""
        if self.abs_rel_metric is None or not self.abs_rel_median:
            return None
        return self.abs_rel_metric / self.abs_rel_median

    def explain(self) -> str:
        """One line with the numbers and which condition failed."""
        ratio = (
            f"ratio GT/pred {format_value(self.ratio)} (std {format_value(self.ratio_std)}) "
            f"{'within' if self.ratio_ok else 'outside'} 1 +- {self.ratio_tolerance:g}"
        )
        abs_rel = (
            f"metric AbsRel {format_value(self.abs_rel_metric)} "
            f"{'<=' if self.abs_rel_ok else '>'} {self.abs_rel_factor:g} x median-scaled AbsRel "
            f"{format_value(self.abs_rel_median)}"
        )
        if self.abs_rel_ratio is not None:
            abs_rel += f" (x{self.abs_rel_ratio:.2f})"
        return f"{self.verdict}: {ratio}; {abs_rel}"


def _number(value: Any) -> float | None:
    if value is None or isinstance(value, bool):
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def check_metric_claim(
    summary: dict[str, Any],
    ratio_tolerance: float = RATIO_TOLERANCE,
    abs_rel_factor: float = ABS_REL_FACTOR,
) -> MetricClaim:
    """The demo's claim on one evaluation: the depth comes out in metres, unscaled.

    Both must hold: the median ratio GT/pred lies within ``1 +- ratio_tolerance`` (the scale
    is right), and the metric AbsRel is at most ``abs_rel_factor`` times the median-scaled
    AbsRel (not only the median scale is right, every image's scale is: scaling each image
    by its own ratio would not help much).

    Args:
        summary: ``metrics.json`` of ``monopp.evaluate`` (rows ``metric`` and ``median``).
        ratio_tolerance: Allowed distance of the median ratio from 1.
        abs_rel_factor: Allowed factor between metric and median-scaled AbsRel.

    Returns:
        The :class:`MetricClaim`.
    """
    median = summary.get("median") or {}
    metric = summary.get("metric") or {}
    ratio = _number(median.get("ratio_median"))
    abs_metric, abs_median = _number(metric.get("abs_rel")), _number(median.get("abs_rel"))
    eps = 1e-9  # the limits are inclusive, whatever the rounding of 1 +- 0.1 or 1.3 x
    ratio_ok = ratio is not None and abs(ratio - 1.0) <= ratio_tolerance + eps
    abs_rel_ok = (
        abs_metric is not None
        and abs_median is not None
        and abs_metric <= abs_rel_factor * abs_median + eps
    )
    return MetricClaim(
        passed=ratio_ok and abs_rel_ok,
        ratio=ratio,
        ratio_std=_number(median.get("ratio_std")),
        abs_rel_metric=abs_metric,
        abs_rel_median=abs_median,
        ratio_ok=ratio_ok,
        abs_rel_ok=abs_rel_ok,
        ratio_tolerance=ratio_tolerance,
        abs_rel_factor=abs_rel_factor,
    )


def ablation_flags(cfg: Config) -> dict[str, bool]:
    """Which of the Table 3 components a resolved config trains with.

    A loss counts when some stage that has epochs gives it a positive weight; the teacher's
    terms and masks count only when the teacher exists (``model.teacher``). M_static counts
    when it masks L_mono in some stage or restricts L_consist; M_cert when it masks L_pp or
    the selection of M_static's teacher depth (``loss.certainty_mask``).

    Args:
        cfg: The resolved config.

    Returns:
        {column: on} for every column of :data:`ABLATION_COLUMNS`.
    """
    stages = [stage for _, stage in cfg.schedule.stages if stage.epochs > 0]
    teacher = bool(cfg.model.teacher)
    res = teacher and any(s.res > 0 for s in stages)
    pp = teacher and any(s.pp > 0 for s in stages)
    consist = teacher and any(s.consist > 0 for s in stages)
    masks_mono = teacher and any(s.static_mask for s in stages)
    static = masks_mono or (consist and cfg.loss.consist_static_mask)
    cert = teacher and cfg.loss.certainty_mask and (pp or masks_mono or consist)
    return {
        "L_res": res,
        "L_pp": pp,
        "L_consist": consist,
        "L_homo": any(s.homo > 0 for s in stages),
        "M_static": static,
        "M_cert": cert,
    }
