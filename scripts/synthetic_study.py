"""The paper's Table 3 on the synthetic world: the full model and every ablation, one budget.

    python scripts/synthetic_study.py --minutes-per-run 10 | --equal-steps [--seeds 0 1 2]
        [--out runs/study]
        [--only NAME[,NAME]] [--overwrite] [--config configs/synthetic_demo.yaml]
        [--ablations configs/ablations] [--probe-steps 3] [KEY=VALUE ...]

Rows: ``full`` (the ``--config`` alone) and one per ``ABLATIONS/*.yaml`` (named by the file,
layered on top: ``--config CONFIG --config ABLATIONS/NAME.yaml``), in the paper's order. Every
row is trained once per seed of ``--seeds`` (default 0 1 2; ``train.seed=S``), each (row, seed)
a run of its own in ``OUT/NAME/seed_S``, on the same data for about the same wall time:

1. probe: build the row's :class:`monopp.trainer.Trainer` in this process (nothing is written)
   and time ``--probe-steps`` training steps of each stage after a first, untimed one (data
   loading included, in the main process), one validation pass and one checkpoint write;
2. scale the config's stage epochs by one factor (keeping their proportions, each stage that
   has epochs keeps at least one) so that the estimated training time fits the minutes left
   after a fixed allowance for start-up and evaluation; a learning-rate milestone moves with
   the schedule (:func:`scale_epochs`, :func:`scale_milestones`). The row's other seeds take
   the same schedule (no probe of their own) when one of them has a plan for the same
   ``--minutes-per-run``, so the seeds of a row differ by their seed, not by their epochs;
3. train with the real CLI in a subprocess, ``python -m monopp.train --config ... --run-dir
   OUT/NAME/seed_S --overwrite ... train.seed=S schedule.warmup.epochs=...``;
4. evaluate the final checkpoint, ``python -m monopp.evaluate --checkpoint
   OUT/NAME/seed_S/checkpoints/last.pt --split synthetic --scaling both --output ...``.

The runs go seed by seed (every row's seed 0, then every row's seed 1, ...), so an
interrupted study has whole tables of its first seeds. After every run ``OUT/study.md`` and
``OUT/study.json`` are rewritten: Table 3's columns (the components, then AbsRel, SqRel, RMSE,
RMSElog, d1, d2, d3 without any scaling) and the scale columns (the median ratio GT/pred and
its spread, the median-scaled AbsRel, the metric claim's pass count, the epochs and times),
each cell the mean +- the sample standard deviation over the row's finished seeds, and
whether the full model beats ``homo_only`` by more than the seeds' spread
(:func:`compare`). ``study.json`` (``"version": 2``) has every run's plan and metrics and
each row's mean and std. A re-run skips the (row, seed) runs that have ``metrics.json``,
resumes (``--resume``) a run whose training was interrupted after its first checkpoint, and
starts the others afresh; ``--overwrite`` retrains every selected run. A study written by the
single-seed version (``OUT/study.json`` without a version, a row's results in ``OUT/NAME``)
is refused with exit status 2: give another ``--out``. Trailing ``KEY=VALUE`` tokens are
config overrides for every run (e.g. the data path; not ``train.seed``). The budget is per
run; the probe (well under a minute) comes on top of it.

``--equal-steps`` (instead of ``--minutes-per-run``) compares the rows at equal steps rather
than equal time: every run trains the config's own schedule (epochs and milestones as the
YAML has them), with no probe, so a row whose step is dearer gets the same steps and more
minutes; ``study_run.json`` says ``"equal_steps": true``.

Exit status: 0 = every selected run has metrics, 1 = a run failed (the others still ran),
2 = bad arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from monopp.evaluation.metrics import METRIC_NAMES
from monopp.evaluation.report import (
    ABLATION_COLUMNS,
    METRIC_LABELS,
    ablation_flags,
    check_metric_claim,
    format_value,
    markdown_table,
)

PROG = "synthetic_study"
TABLE3_ORDER = (
    "no_teacher",
    "homo_only",
    "consist_homo",
    "no_masks",
    "no_consist_no_static",
    "no_static",
    "no_pp",
    "full_no_static_last",
    "no_consist",
    "full",
)
"""The rows in the order of the paper's Table 3 (other ablation files go before ``full``)."""
STAGES = ("warmup", "homography", "distill")
OVERHEAD_S = 25.0
"""Seconds of a row's budget set aside for the CLIs' start-up, data checks and evaluation."""
METRICS_FILES = ("metrics.json", "metrics.csv", "per_image.csv")
PLAN = "study_run.json"
VERSION = 2
"""``study.json``'s format: 2 = one run per (row, seed) in ``OUT/NAME/seed_S``, with means and
standard deviations (the single-seed study.json had no version, one run per row in
``OUT/NAME``)."""
DEFAULT_SEEDS = (0, 1, 2)
BASELINE = "homo_only"
"""The row the full model is compared with (the paper's full model beats it, 0.107 against
0.124 AbsRel on KITTI; at this budget on one seed it did not)."""


class StudyError(Exception):
    """Bad arguments or configs (exit status 2)."""


@dataclass
class Row:
    """One row of the table: its name, its config files and what it switches."""

    name: str
    configs: list[Path]
    description: str = ""
    flags: dict[str, bool] = field(default_factory=dict)
    runs: dict[int, dict[str, Any]] = field(default_factory=dict)
    """{seed: that run's plan, metrics and status}."""


# ----------------------------------------------------------------------------------------------
# The schedule under a budget


def scale_epochs(
    epochs: dict[str, int], epoch_seconds: dict[str, float], budget_s: float
) -> tuple[dict[str, int], float]:
    """Scale stage lengths by one factor so that the training fits ``budget_s``.

    Each stage gets ``max(1, round(f * epochs))`` epochs (stages of 0 epochs stay off), with
    the largest factor ``f`` whose estimated time ``sum(epochs * epoch_seconds)`` is within
    the budget. When even one epoch per stage does not fit, that minimum is returned.

    Args:
        epochs: {stage: epochs} of the config.
        epoch_seconds: {stage: estimated seconds of one epoch}.
        budget_s: the seconds available for training.

    Returns:
        ({stage: epochs}, the estimated seconds of that schedule).

    Raises:
        ValueError: no stage has epochs, or a stage with epochs has no time estimate.
    """
    active = [s for s, e in epochs.items() if e > 0]
    if not active:
        raise ValueError("the schedule has 0 epochs in total")
    missing = [s for s in active if not epoch_seconds.get(s, 0) > 0]
    if missing:
        raise ValueError(f"no positive epoch time for stage(s) {missing}")

    def at(factor: float) -> dict[str, int]:
        return {
            s: (max(1, math.floor(e * factor + 0.5)) if e > 0 else 0) for s, e in epochs.items()
        }

    def cost(plan: dict[str, int]) -> float:
        return sum(plan[s] * epoch_seconds[s] for s in active)

    low, high = 0.0, 1.0
    if cost(at(low)) > budget_s:
        return at(low), cost(at(low))
    while cost(at(high)) <= budget_s:  # grows until the schedule no longer fits
        low, high = high, high * 2
    for _ in range(60):
        mid = (low + high) / 2
        low, high = (mid, high) if cost(at(mid)) <= budget_s else (low, mid)
    return at(low), cost(at(low))


def scale_milestones(milestones: Sequence[int], old_total: int, new_total: int) -> list[int]:
    """Learning-rate milestones (epochs) moved to the same place of a rescaled schedule."""
    if not milestones or old_total <= 0:
        return list(milestones)
    return sorted({max(0, math.floor(m * new_total / old_total + 0.5)) for m in milestones})


def probe(cfg, steps: int = 3) -> dict[str, Any]:
    """Time a config's training: seconds per step of each stage, validation, checkpoint.

    Builds the row's Trainer in this process without a run folder (nothing is written but a
    temporary checkpoint), loads batches in the main process, and times ``steps`` steps of
    each stage after one untimed step (stage entry: the first epoch of the stage; the
    teacher frozen where the stage freezes it).

    Returns:
        {"step_s": {stage: s}, "val_s", "save_s", "steps_per_epoch", "setup_s"}.
    """
    import tempfile

    from monopp.data.loader import build_dataset, build_loader, two_view_settings
    from monopp.data.splits import SplitError, split_path
    from monopp.trainer import Trainer

    start = time.perf_counter()
    if cfg.data.dataset == "synthetic":
        from monopp.data.synthetic import ensure_dataset

        ensure_dataset(cfg.data)
    two_view = two_view_settings(cfg)  # the pose prior's estimates, where a stage uses it
    train_set = build_dataset(cfg.data, mode="train", two_view=two_view)
    val_set = None
    if cfg.train.val_every_epochs:
        try:
            split_path(cfg.data.splits_dir, cfg.data.split, "val")
            val_set = build_dataset(cfg.data, mode="val", load_depth=True, two_view=two_view)
        except SplitError:
            val_set = None
    trainer = Trainer(cfg, train_set, val_set)
    setup_s = time.perf_counter() - start
    loader = build_loader(
        cfg.data, mode="train", batch_size=cfg.optim.batch_size, num_workers=0, dataset=train_set
    )

    def batches():
        while True:
            yield from loader

    stream = batches()
    step_s: dict[str, float] = {}
    first = 0
    for name, stage in cfg.schedule.stages:
        if stage.epochs == 0:
            continue
        trainer.epoch = first  # train_step reads the stage from the epoch
        if not stage.train_teacher:
            trainer.model.freeze_teacher()
        times = []
        for _ in range(steps + 1):
            tic = time.perf_counter()
            trainer.train_step(next(stream))
            times.append(time.perf_counter() - tic)
        step_s[name] = statistics.median(times[1:]) if steps else times[0]
        first += stage.epochs
    val_s = 0.0
    if val_set is not None:
        tic = time.perf_counter()
        trainer.validate()
        val_s = time.perf_counter() - tic
    with tempfile.TemporaryDirectory() as folder:
        tic = time.perf_counter()
        trainer.save(Path(folder) / "probe.pt")
        save_s = time.perf_counter() - tic
    return {
        "step_s": step_s,
        "val_s": val_s,
        "save_s": save_s,
        "steps_per_epoch": len(train_set) // cfg.optim.batch_size,
        "setup_s": setup_s,
    }


def epoch_seconds(cfg, timing: dict[str, Any]) -> dict[str, float]:
    """Estimated seconds of one epoch of each stage from a probe's timings."""
    steps = timing["steps_per_epoch"]
    every_val = cfg.train.val_every_epochs
    every_ckpt = cfg.train.checkpoint_every_steps
    saves = 1 + (steps / every_ckpt if every_ckpt else 0)  # the end-of-epoch checkpoint too
    val = timing["val_s"] / every_val if every_val else 0.0
    return {
        name: steps * seconds + val + saves * timing["save_s"]
        for name, seconds in timing["step_s"].items()
    }


# ----------------------------------------------------------------------------------------------
# Rows


def _description(path: Path) -> str:
    """The first sentence of the comment block at the top of a yaml file."""
    words = []
    for line in path.read_text().splitlines():
        if not line.startswith("#"):
            break
        words.append(line.lstrip("#").strip())
    text = " ".join(w for w in words if w)
    return re.split(r"(?<=[a-z0-9)])\.\s+(?=[A-Z])", text, maxsplit=1)[0].rstrip(".")


def discover_rows(config: Path, ablations: Path) -> list[Row]:
    """``full`` and one row per ablation file, in Table 3's order."""
    rows = {"full": Row("full", [config], "the full model (the config alone)")}
    for path in sorted(ablations.glob("*.yaml")):
        rows[path.stem] = Row(path.stem, [config, path], _description(path))
    known = [n for n in TABLE3_ORDER if n in rows and n != "full"]
    others = sorted(n for n in rows if n not in TABLE3_ORDER)
    return [rows[n] for n in (*known, *others, "full")]


def stage_epochs(cfg) -> dict[str, int]:
    """{stage: epochs} of a config."""
    return {name: stage.epochs for name, stage in cfg.schedule.stages}


def schedule_overrides(epochs: dict[str, int], milestones: Sequence[int] | None) -> list[str]:
    """The ``KEY=VALUE`` tokens that give a run these stage lengths (and milestones)."""
    tokens = [f"schedule.{name}.epochs={count}" for name, count in epochs.items()]
    if milestones:
        tokens.append(f"optim.lr_milestones=[{','.join(str(m) for m in milestones)}]")
    return tokens


def train_command(row: Row, run_dir: Path, tokens: Sequence[str]) -> list[str]:
    command = [sys.executable, "-m", "monopp.train"]
    for path in row.configs:
        command += ["--config", str(path)]
    return [*command, "--run-dir", str(run_dir), "--overwrite", *tokens]


def evaluate_command(cfg, run_dir: Path) -> list[str]:
    return [
        sys.executable, "-m", "monopp.evaluate",
        "--checkpoint", str(run_dir / "checkpoints" / "last.pt"),
        "--split", "synthetic", "--data-path", str(cfg.data.data_path),
        "--splits-dir", str(cfg.data.splits_dir), "--scaling", "both",
        "--output", str(run_dir), "--quiet",
    ]  # fmt: skip


def seed_dir(out: Path, name: str, seed: int) -> Path:
    """The run folder of one (row, seed)."""
    return out / name / f"seed_{seed}"


# ----------------------------------------------------------------------------------------------
# Seeds: mean, spread and the comparison with homo_only


def mean_std(values: Sequence[float]) -> tuple[float | None, float | None]:
    """The mean and the sample standard deviation (n - 1) of some seeds' values.

    None for the mean when there is no value or one is not finite (a diverged run shows as
    "n/a", it does not drop out of the mean), None for the std with fewer than two values.
    """
    if not values or not all(math.isfinite(v) for v in values):
        return None, None
    mean = statistics.fmean(values)
    return mean, (statistics.stdev(values) if len(values) > 1 else None)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def aggregate(runs: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """A row's summary over its finished seeds (the runs with status "done" and metrics).

    Returns:
        {"seeds_done": [seeds], "n": count, "mean": {scaling: {key: value}},
        "std": {scaling: {key: value}}, "metric_claim": {"passed", "of", "text"}}, with
        ``scaling`` "metric" and "median" and every numeric key of the runs' metrics.json
        rows (AbsRel ... d3, and ratio_median, ratio_std on the median row).
    """
    done = {
        seed: run["metrics"]
        for seed, run in sorted(runs.items())
        if run.get("status") == "done" and isinstance(run.get("metrics"), dict)
    }
    mean: dict[str, dict[str, float | None]] = {}
    std: dict[str, dict[str, float | None]] = {}
    for scaling in ("metric", "median"):
        tables = [m.get(scaling) for m in done.values() if isinstance(m.get(scaling), dict)]
        keys = list(dict.fromkeys(k for t in tables for k, v in t.items() if _is_number(v)))
        mean[scaling], std[scaling] = {}, {}
        for key in keys:
            values = [float(t[key]) for t in tables if _is_number(t.get(key))]
            mean[scaling][key], std[scaling][key] = mean_std(values)
    claims = [
        check_metric_claim(m).passed for m in done.values() if m.get("metric") and m.get("median")
    ]
    passed = sum(claims)
    return {
        "seeds_done": list(done),
        "n": len(done),
        "mean": mean,
        "std": std,
        "metric_claim": {
            "passed": passed,
            "of": len(claims),
            "text": f"{passed}/{len(claims)} seeds" if claims else "-",
        },
    }


@dataclass(frozen=True)
class Comparison:
    """The full model against the baseline row on one metric, over seeds.

    Attributes:
        label: the metric's name in the table (e.g. "AbsRel").
        difference: mean(full) - mean(baseline); None if either row has no mean.
        spread: sqrt(std(full)^2 + std(baseline)^2), the spread of the difference between
            one run of each; None unless both rows have two seeds or more.
        n_full, n_baseline: the seeds behind each mean.
        verdict: "win" (the full model better by more than the spread), "loss" (worse by
            more than the spread), "within the spread", or None (no spread to compare with).
    """

    label: str
    difference: float | None
    spread: float | None
    n_full: int
    n_baseline: int
    verdict: str | None
    baseline: str = BASELINE

    def sentence(self) -> str:
        """The comparison in words.

        E.g. "full - homo_only AbsRel: +0.100 +- 0.050 (mean +- combined std over 3 seeds):
        loss (homo_only better by more than the spread)".
        """
        head = f"full - {self.baseline} {self.label}"
        if self.difference is None:
            return f"{head}: not available ({self.n_full} and {self.n_baseline} seeds finished)"
        seeds = (
            f"{self.n_full} seeds"
            if self.n_full == self.n_baseline
            else f"{self.n_full} and {self.n_baseline} seeds"
        )
        if self.spread is None:
            return (
                f"{head}: {self.difference:+.3f} over {seeds}: no spread to read it against "
                "(it takes two seeds of each row)"
            )
        text = (
            f"{head}: {self.difference:+.3f} +- {self.spread:.3f} "
            f"(mean +- combined std over {seeds})"
        )
        reason = {
            "win": "the full model better by more than the spread",
            "loss": f"{self.baseline} better by more than the spread",
            "within the spread": "|difference| <= combined std: no ranking",
        }[self.verdict]
        return f"{text}: {self.verdict} ({reason})"


def compare(
    full: dict[str, Any],
    baseline: dict[str, Any],
    scaling: str,
    key: str,
    label: str,
    lower_is_better: bool = True,
) -> Comparison:
    """The full model's summary (:func:`aggregate`) against the baseline's on one metric.

    A win or a loss only when the difference of the means exceeds the combined spread,
    sqrt(std_full^2 + std_baseline^2); otherwise "within the spread".
    """
    means = [s["mean"].get(scaling, {}).get(key) for s in (full, baseline)]
    stds = [s["std"].get(scaling, {}).get(key) for s in (full, baseline)]
    n_full, n_baseline = full["n"], baseline["n"]
    if None in means:
        return Comparison(label, None, None, n_full, n_baseline, None)
    difference = means[0] - means[1]
    if None in stds:
        return Comparison(label, difference, None, n_full, n_baseline, None)
    spread = math.hypot(*stds)
    better = -difference if lower_is_better else difference
    verdict = "win" if better > spread else "loss" if -better > spread else "within the spread"
    return Comparison(label, difference, spread, n_full, n_baseline, verdict)


COMPARED = (
    ("metric", "abs_rel", "AbsRel", True),
    ("median", "abs_rel", "median-scaled AbsRel", True),
)
"""The metrics the full model is compared with the baseline on: Table 3's AbsRel (metric,
unscaled), and the AbsRel after median scaling (the depth's shape without its scale)."""


def full_vs_baseline(rows: Sequence[Row]) -> list[Comparison]:
    """The comparisons of :data:`COMPARED` (empty without a ``full`` or baseline row)."""
    summaries = {row.name: aggregate(row.runs) for row in rows}
    if "full" not in summaries or BASELINE not in summaries:
        return []
    return [
        compare(summaries["full"], summaries[BASELINE], scaling, key, label, lower)
        for scaling, key, label, lower in COMPARED
    ]


def comparison_text(comparisons: Sequence[Comparison]) -> list[str]:
    """study.md's lines on whether the full model beats the baseline."""
    if not comparisons:
        return []
    lead = comparisons[0]
    answer = {
        "win": "yes, by more than the seeds' spread",
        "loss": f"no, {BASELINE} is better by more than the seeds' spread",
        "within the spread": "not by more than the seeds' spread (within the spread)",
        None: "not known yet",
    }[lead.verdict]
    return [
        f"Does the full model beat `{BASELINE}` on {lead.label}? {answer}:",
        "",
        *(f"- {c.sentence()}" for c in comparisons),
        "",
        "combined std = sqrt(std_full^2 + std_" + BASELINE + "^2), the spread of the "
        "difference between one run of each; a win or a loss only beyond it.",
        "",
    ]


# ----------------------------------------------------------------------------------------------
# The table


def _mark(on: bool | None) -> str:
    return "?" if on is None else ("✓" if on else "x")


def _cell(summary: dict[str, Any], scaling: str, key: str) -> str:
    """The cell "mean +- std" of a summary (the value alone for one seed, "-" for none)."""
    if not summary["n"] or key not in summary["mean"].get(scaling, {}):
        return "-"
    mean, std = summary["mean"][scaling][key], summary["std"][scaling][key]
    if mean is None or std is None:
        return format_value(mean)
    return f"{format_value(mean)} +- {format_value(std)}"


def _mean_min(values: Sequence[Any]) -> str:
    numbers = [float(v) for v in values if _is_number(v)]
    return f"{statistics.fmean(numbers) / 60:.1f} min" if numbers else "-"


def row_status(row: Row, seeds: Sequence[int]) -> str:
    """A row's status: "done", "not run", or what each unfinished seed came to."""
    states = [row.runs.get(s, {}).get("status", "not run") for s in seeds]
    if all(state == "done" for state in states):
        return "done"
    if all(state == "not run" for state in states):
        return "not run"
    done = sum(state == "done" for state in states)
    others = "; ".join(
        f"seed {s}: {state}" for s, state in zip(seeds, states, strict=True) if state != "done"
    )
    return f"{done}/{len(seeds)} done; {others}"


def study_table(
    rows: Sequence[Row], minutes: float | None, seeds: Sequence[int], equal_steps: bool = False
) -> str:
    """``study.md``: the Table 3 layout (metric depth, no scaling) and the scale columns.

    Each cell is the mean +- std over the seeds; between the tables, whether the full model
    beats the baseline (:func:`full_vs_baseline`).
    """
    header = ["", *ABLATION_COLUMNS, *(METRIC_LABELS[k] for k in METRIC_NAMES)]
    body, scale = [], []
    for row in rows:
        summary = aggregate(row.runs)
        label = "MonoPP (full)" if row.name == "full" else f"`{row.name}`"
        marks = [_mark(row.flags.get(c)) for c in ABLATION_COLUMNS]
        body.append([label, *marks, *(_cell(summary, "metric", k) for k in METRIC_NAMES)])
        runs = [row.runs.get(s, {}) for s in seeds]
        schedules = dict.fromkeys(
            "/".join(str(run["epochs"].get(s, 0)) for s in STAGES)
            for run in runs
            if run.get("epochs")
        )
        scale.append(
            [
                label,
                _cell(summary, "median", "ratio_median"),
                _cell(summary, "median", "ratio_std"),
                _cell(summary, "median", "abs_rel"),
                summary["metric_claim"]["text"],
                ", ".join(schedules) or "-",
                _mean_min([run.get("planned_s") for run in runs]),
                _mean_min([run.get("train_s") for run in runs]),
                f"{summary['n']}/{len(seeds)}",
                row_status(row, seeds),
            ]
        )
    budget = f"{minutes:g} minutes of training per run, " if minutes else ""
    if equal_steps:
        budget = "every run on the config's own schedule (equal steps), "
    seed_list = ", ".join(str(s) for s in seeds)
    lines = [
        f"# Table 3 on the synthetic world ({len(seeds)} seeds)",
        "",
        f"{budget}{len(seeds)} seed{'s' if len(seeds) != 1 else ''} per row (train.seed = "
        f"{seed_list}), the same synthetic data for every run; metric depth on the synthetic "
        "test split, without any scaling (✓ = on, x = off, from each row's resolved config). "
        "Each cell is the mean +- the sample standard deviation (n - 1) over the row's "
        "finished seeds (the value alone where one seed finished).",
        "",
        markdown_table(header, body),
        "",
        *comparison_text(full_vs_baseline(rows)),
        "Scale: the median over test images of median(GT) / median(prediction) (1 = metric) "
        "and its standard deviation over images, the AbsRel after per-image median scaling "
        "(each mean +- std over seeds), and how many seeds meet the demo's metric claim "
        "(ratio within 1 +- 0.1, metric AbsRel <= 1.3 x median-scaled); epochs per stage "
        "(warmup/homography/distill), the planned and the measured training time of a run "
        "(mean over seeds), the seeds finished.",
        "",
        markdown_table(
            [
                "",
                "ratio GT/pred",
                "ratio std",
                "median-scaled AbsRel",
                "metric claim",
                "epochs",
                "planned",
                "trained",
                "seeds",
                "status",
            ],
            scale,
        ),
        "",
        "Rows:",
        "",
    ]
    for row in rows:
        lines.append(
            f"- `{row.name}` ({', '.join(str(p) for p in row.configs)}): {row.description}"
        )
    return "\n".join(lines) + "\n"


def study_payload(
    rows: Sequence[Row], minutes: float | None, seeds: Sequence[int], info: dict
) -> dict[str, Any]:
    """``study.json``: every run's plan and metrics, each row's mean and std."""
    payload_rows = []
    for row in rows:
        summary = aggregate(row.runs)
        payload_rows.append(
            {
                "name": row.name,
                "configs": [str(p) for p in row.configs],
                "description": row.description,
                "flags": row.flags,
                "status": row_status(row, seeds),
                **summary,
                "runs": [_with_seed(s, row.runs.get(s, {"status": "not run"})) for s in seeds],
            }
        )
    return {
        "version": VERSION,
        **info,
        "minutes_per_run": minutes,
        "seeds": list(seeds),
        "rows": payload_rows,
        f"full_vs_{BASELINE}": [
            {
                "metric": c.label,
                "difference": c.difference,
                "combined_std": c.spread,
                "n_full": c.n_full,
                f"n_{BASELINE}": c.n_baseline,
                "verdict": c.verdict,
                "text": c.sentence(),
            }
            for c in full_vs_baseline(rows)
        ],
    }


def _with_seed(seed: int, run: dict[str, Any]) -> dict[str, Any]:
    """A run's entry in study.json, "seed" first (the folder's seed, whatever its plan says)."""
    return {"seed": seed, **{k: v for k, v in run.items() if k != "seed"}}


def write_study(
    out: Path, rows: Sequence[Row], minutes: float | None, seeds: Sequence[int], info: dict
) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "study.md").write_text(study_table(rows, minutes, seeds, info.get("equal_steps", False)))
    payload = study_payload(rows, minutes, seeds, info)
    (out / "study.json").write_text(json.dumps(payload, indent=2) + "\n")


def check_layout(out: Path, names: Sequence[str]) -> None:
    """Refuse a study folder written by the single-seed version of this script.

    Raises:
        StudyError: ``OUT/study.json`` has no version or an older one, or a row's folder
            holds a run of its own (``OUT/NAME/study_run.json`` or ``metrics.json``).
    """
    advice = (
        "this version runs one run per (row, seed) in OUT/NAME/seed_S and does not mix the "
        "two layouts; give another --out (or move the old study aside to keep it)"
    )
    study = out / "study.json"
    if study.is_file():
        saved = _read_json(study)
        if saved is None:
            raise StudyError(f"{study} is not readable JSON; {advice}")
        if saved.get("version", 1) < VERSION:
            raise StudyError(
                f'{study} is a single-seed study (no "version": {VERSION}, one run per row '
                f"in {out}/NAME); {advice}"
            )
    for name in names:
        for old in (PLAN, "metrics.json"):
            if (out / name / old).is_file():
                raise StudyError(f"{out / name / old} is a single-seed run of row {name}; {advice}")


# ----------------------------------------------------------------------------------------------
# Running one (row, seed)


def _run(command: list[str]) -> tuple[int, float]:
    print(f"{PROG}: $ {' '.join(command)}", flush=True)
    tic = time.time()
    status = subprocess.run(command, env=os.environ.copy()).returncode
    return status, time.time() - tic


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def earlier_result(run_dir: Path) -> dict[str, Any]:
    """What an earlier run of the study left in a run folder (status "not run" if nothing)."""
    plan = _read_json(run_dir / PLAN) or {}
    metrics = _read_json(run_dir / "metrics.json")
    if metrics is None:
        return {**plan, "status": "not run"}
    return {**plan, "metrics": metrics, "status": "done"}


def known_schedule(row_dir: Path, minutes: float) -> dict[str, Any] | None:
    """The schedule an earlier seed of the row was planned with for the same budget.

    Returns:
        {"epochs", "lr_milestones", "planned_s", "seed"} of the lowest seed whose
        ``study_run.json`` has epochs and ``minutes_per_run == minutes``; None if none has.
    """
    found = []
    for folder in row_dir.glob("seed_*"):
        seed = folder.name.removeprefix("seed_")
        plan = _read_json(folder / PLAN)
        same_budget = plan is not None and plan.get("minutes_per_run") == minutes
        if seed.isdigit() and same_budget and plan.get("epochs"):
            found.append((int(seed), plan))
    if not found:
        return None
    seed, plan = min(found, key=lambda item: item[0])
    return {
        "epochs": plan["epochs"],
        "lr_milestones": plan.get("lr_milestones") or [],
        "planned_s": plan.get("planned_s"),
        "seed": seed,
    }


def run_seed(
    row: Row,
    cfg,
    run_dir: Path,
    seed: int,
    args,
    tokens: list[str],
    tag: str,
    schedule: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Plan, train and evaluate one (row, seed) (or pick up what an earlier run left).

    Args:
        row: the row.
        cfg: the row's resolved config with ``train.seed=seed``.
        run_dir: the run's folder, ``OUT/NAME/seed_S``.
        seed: the run's ``train.seed``.
        args: the parsed command line (minutes_per_run, probe_steps, overwrite).
        tokens: the study's config overrides (``train.seed`` and the schedule are added).
        schedule: the epochs and milestones of another seed of the row (see
            :func:`known_schedule`): used instead of a probe for a fresh run (not with
            ``--equal-steps``, where every run takes the config's own schedule).
        tag: the console's "[k/N]" of the run.
    """
    plan_path = run_dir / PLAN
    plan = _read_json(plan_path) if not args.overwrite else None
    metrics = _read_json(run_dir / "metrics.json") if not args.overwrite else None
    name = f"{row.name} seed {seed}"
    if metrics is not None:
        print(f"{PROG}: {tag} {name}: metrics.json exists, skipped (--overwrite retrains)")
        return {**(plan or {}), "metrics": metrics, "status": "done"}

    checkpoint = run_dir / "checkpoints" / "last.pt"
    if plan is not None and checkpoint.is_file():
        print(f"{PROG}: {tag} {name}: resuming the interrupted training in {run_dir}")
        command = [sys.executable, "-m", "monopp.train", "--resume", str(run_dir)]
        status, seconds = _run(command)
        plan["train_s"] = (plan.get("train_s") or 0.0) + seconds
    else:
        for file in (*METRICS_FILES, PLAN):
            (run_dir / file).unlink(missing_ok=True)
        if args.equal_steps:  # the config's own schedule for every row: the same steps
            epochs, milestones = stage_epochs(cfg), list(cfg.optim.lr_milestones)
            planned, timing, per_epoch = None, None, None
            print(
                f"{PROG}: {tag} {name}: the config's own schedule, epochs "
                f"{'/'.join(str(epochs.get(s, 0)) for s in STAGES)} (--equal-steps, no probe)"
            )
        elif schedule is not None:
            epochs, milestones = schedule["epochs"], list(schedule["lr_milestones"])
            planned, timing, per_epoch = schedule.get("planned_s"), None, None
            print(
                f"{PROG}: {tag} {name}: the schedule of seed {schedule['seed']}, epochs "
                f"{'/'.join(str(epochs.get(s, 0)) for s in STAGES)} (no probe)"
            )
        else:
            print(f"{PROG}: {tag} {name}: timing the steps of each stage ...")
            timing = probe(cfg, args.probe_steps)
            per_epoch = epoch_seconds(cfg, timing)
            budget = args.minutes_per_run * 60 - OVERHEAD_S - timing["setup_s"]
            base = stage_epochs(cfg)
            epochs, planned = scale_epochs(base, per_epoch, budget)
            milestones = scale_milestones(
                cfg.optim.lr_milestones, sum(base.values()), sum(epochs.values())
            )
            steps = ", ".join(f"{s} {t:.2f} s" for s, t in timing["step_s"].items())
            note = "" if planned <= budget else "; one epoch per stage, the minimum, does not fit"
            print(
                f"{PROG}: {tag} {name}: {steps} per step, {timing['steps_per_epoch']} steps "
                f"per epoch; epochs {'/'.join(str(epochs[s]) for s in STAGES)}: about "
                f"{planned / 60:.1f} min of training for a budget of {max(budget, 0) / 60:.1f} "
                f"min ({args.minutes_per_run:g} min less {OVERHEAD_S + timing['setup_s']:.0f} s "
                f"for start-up and evaluation){note}"
            )
        overrides = [f"train.seed={seed}", *schedule_overrides(epochs, milestones)]
        command = train_command(row, run_dir, [*tokens, *overrides])
        plan = {
            "seed": seed,
            "minutes_per_run": args.minutes_per_run,
            "equal_steps": bool(args.equal_steps),
            "epochs": epochs,
            "lr_milestones": milestones,
            "probe": timing,
            "epoch_s": per_epoch,
            "planned_s": planned,
            "schedule_from_seed": None if schedule is None else schedule["seed"],
            "command": command,
        }
        run_dir.mkdir(parents=True, exist_ok=True)
        plan_path.write_text(json.dumps(plan, indent=2) + "\n")
        status, plan["train_s"] = _run(command)
    plan_path.write_text(json.dumps(plan, indent=2) + "\n")
    if status != 0:
        return {**plan, "status": f"training failed (exit {status})"}
    status, plan["eval_s"] = _run(evaluate_command(cfg, run_dir))
    plan_path.write_text(json.dumps(plan, indent=2) + "\n")
    metrics = _read_json(run_dir / "metrics.json")
    if status != 0 or metrics is None:
        return {**plan, "status": f"evaluation failed (exit {status})"}
    return {**plan, "metrics": metrics, "status": "done"}


# ----------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Train and evaluate the full model and the Table 3 ablations on the "
        "synthetic world, each seed of each row for the same wall time; write OUT/study.md "
        "and study.json.",
    )
    parser.add_argument("--minutes-per-run", type=float, metavar="N", help="training budget a run")
    parser.add_argument(
        "--equal-steps",
        action="store_true",
        help="instead of a budget: every run trains the config's own schedule (no probe)",
    )
    parser.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=list(DEFAULT_SEEDS),
        metavar="S",
        help="train.seed of each row's runs (default: 0 1 2)",
    )
    parser.add_argument("--out", default="runs/study", metavar="DIR", help="default runs/study")
    parser.add_argument("--only", metavar="NAME[,NAME]", help="rows to run (default: all)")
    parser.add_argument("--overwrite", action="store_true", help="retrain runs that have results")
    # the repository's files, wherever the command runs from
    configs = Path(__file__).resolve().parents[1] / "configs"
    parser.add_argument("--config", default=str(configs / "synthetic_demo.yaml"), metavar="YAML")
    parser.add_argument("--ablations", default=str(configs / "ablations"), metavar="DIR")
    parser.add_argument("--probe-steps", type=int, default=3, metavar="N", help="timed steps")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="for every run")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from monopp.config import ConfigError, load_config

    args = build_parser().parse_args(argv)
    out = Path(args.out)
    seeds = list(args.seeds)
    try:
        if args.equal_steps and args.minutes_per_run is not None:
            raise StudyError("give --minutes-per-run N or --equal-steps, not both")
        if not args.equal_steps and args.minutes_per_run is None:
            raise StudyError(
                "give --minutes-per-run N (equal wall time a run) or --equal-steps (every run "
                "on the config's own schedule)"
            )
        if not args.equal_steps and not args.minutes_per_run > 0:
            raise StudyError(f"--minutes-per-run must be > 0, got {args.minutes_per_run}")
        if args.probe_steps < 0:
            raise StudyError(f"--probe-steps must be >= 0, got {args.probe_steps}")
        if len(set(seeds)) != len(seeds) or not all(0 <= s < 2**32 for s in seeds):
            raise StudyError(f"--seeds must be distinct integers in [0, 2**32), got {seeds}")
        bad = [t for t in args.overrides if "=" not in t]
        if bad:
            raise StudyError(f"overrides must be KEY=VALUE, got {bad}")
        if any(t.split("=", 1)[0].strip() == "train.seed" for t in args.overrides):
            raise StudyError("train.seed is set per run by --seeds; drop the override")
        config, ablations = Path(args.config), Path(args.ablations)
        if not config.is_file():
            raise StudyError(f"--config {config} not found")
        rows = discover_rows(config, ablations)
        selected = [r.name for r in rows]
        if args.only:
            selected = [n.strip() for n in args.only.split(",") if n.strip()]
            unknown = [n for n in selected if n not in {r.name for r in rows}]
            if unknown:
                raise StudyError(
                    f"--only: unknown row(s) {unknown}; rows: {', '.join(r.name for r in rows)}"
                )
        check_layout(out, [r.name for r in rows])
        configs = {}
        for row in rows:
            try:
                configs[row.name] = load_config(row.configs, args.overrides)
            except ConfigError as error:
                if row.name in selected:
                    raise StudyError(f"row {row.name}: {error}") from None
                continue
            row.flags = ablation_flags(configs[row.name])
    except StudyError as error:
        print(f"{PROG}: error: {' '.join(str(error).split())}", file=sys.stderr)
        return 2

    # Rows left out by --only keep what an earlier run of the study left in their folders.
    for row in rows:
        if row.name not in selected:
            row.runs = {s: earlier_result(seed_dir(out, row.name, s)) for s in seeds}
    info = {
        "config": str(config),
        "ablations": str(ablations),
        "overrides": args.overrides,
        "equal_steps": bool(args.equal_steps),
    }
    todo = [(row, s) for s in seeds for row in rows if row.name in selected]  # seed by seed
    finished = sum(
        (seed_dir(out, row.name, s) / "metrics.json").is_file() and not args.overwrite
        for row, s in todo
    )
    runs = (
        f"{PROG}: {len(selected)} row{'s' if len(selected) != 1 else ''} x {len(seeds)} "
        f"seed{'s' if len(seeds) != 1 else ''} ({', '.join(map(str, seeds))})"
    )
    if args.equal_steps:
        runs += ", every run on the config's own schedule (equal steps, no probe)"
        if finished:
            runs += f"; {finished} of the {len(todo)} runs have metrics (skipped)"
    else:
        total = len(todo) * args.minutes_per_run
        left = (len(todo) - finished) * args.minutes_per_run
        runs += (
            f" x {args.minutes_per_run:g} min = {total:g} min ({total / 60:.1f} h) of training,"
            " a probe a row on top"
        )
        if finished:
            runs += (
                f"; {finished} of the {len(todo)} runs have metrics (skipped): {left:g} min left"
            )
    print(runs, flush=True)
    schedules: dict[str, dict[str, Any] | None] = {}
    failed = 0
    for k, (row, seed) in enumerate(todo, 1):
        tag = f"[{k}/{len(todo)}]"
        if row.name not in schedules:
            schedules[row.name] = (
                None if args.overwrite else known_schedule(out / row.name, args.minutes_per_run)
            )
        cfg = load_config(row.configs, [*args.overrides, f"train.seed={seed}"])
        run = run_seed(
            row, cfg, seed_dir(out, row.name, seed), seed, args, list(args.overrides), tag,
            schedules[row.name],
        )  # fmt: skip
        row.runs[seed] = run
        if schedules[row.name] is None and run.get("epochs"):
            schedules[row.name] = {
                "epochs": run["epochs"],
                "lr_milestones": run.get("lr_milestones") or [],
                "planned_s": run.get("planned_s"),
                "seed": seed,
            }
        failed += run["status"] != "done"
        write_study(out, rows, args.minutes_per_run, seeds, info)
        print(f"{PROG}: {tag} {row.name} seed {seed}: {run['status']}; {out / 'study.md'} updated")
    print(f"{PROG}: wrote {out / 'study.md'} and {out / 'study.json'}")
    for comparison in full_vs_baseline(rows):
        print(f"{PROG}: {comparison.sentence()}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
