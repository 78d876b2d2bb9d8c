"""The paper's Table 3 on the synthetic world: the full model and every ablation, one budget.

    python scripts/synthetic_study.py --minutes-per-run 10 [--out runs/study]
        [--only NAME[,NAME]] [--overwrite] [--config configs/synthetic_demo.yaml]
        [--ablations configs/ablations] [--probe-steps 3] [KEY=VALUE ...]

Rows: ``full`` (the ``--config`` alone) and one per ``ABLATIONS/*.yaml`` (named by the file,
layered on top: ``--config CONFIG --config ABLATIONS/NAME.yaml``), in the paper's order. Every
row trains on the same data for about the same wall time:

1. probe: build the row's :class:`monopp.trainer.Trainer` in this process (nothing is written)
   and time ``--probe-steps`` training steps of each stage after a first, untimed one (data
   loading included, in the main process), one validation pass and one checkpoint write;
2. scale the config's stage epochs by one factor (keeping their proportions, each stage that
   has epochs keeps at least one) so that the estimated training time fits the minutes left
   after a fixed allowance for start-up and evaluation; a learning-rate milestone moves with
   the schedule (:func:`scale_epochs`, :func:`scale_milestones`);
3. train with the real CLI in a subprocess, ``python -m monopp.train --config ... --run-dir
   OUT/NAME --overwrite schedule.warmup.epochs=... ...``, its progress bars on the console;
4. evaluate the final checkpoint, ``python -m monopp.evaluate --checkpoint
   OUT/NAME/checkpoints/last.pt --split synthetic --scaling both --output OUT/NAME``.

After every row ``OUT/study.md`` (Table 3's columns: the components, then AbsRel, SqRel, RMSE,
RMSElog, d1, d2, d3 without any scaling; then the median ratio GT/pred and its spread, the
epochs and the times) and ``OUT/study.json`` are rewritten. A re-run skips the rows that have
``metrics.json``, resumes (``--resume``) a row whose training was interrupted after its first
checkpoint, and starts the others afresh; ``--overwrite`` retrains every selected row.
Trailing ``KEY=VALUE`` tokens are config overrides for every row (e.g. the data path). The
probe (well under a minute a row) comes on top of the budget.

Exit status: 0 = every selected row has metrics, 1 = a row failed (the others still ran),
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


class StudyError(Exception):
    """Bad arguments or configs (exit status 2)."""


@dataclass
class Row:
    """One row of the table: its name, its config files and what it switches."""

    name: str
    configs: list[Path]
    description: str = ""
    flags: dict[str, bool] = field(default_factory=dict)
    result: dict[str, Any] = field(default_factory=dict)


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

    from monopp.data.loader import build_dataset, build_loader
    from monopp.data.splits import SplitError, split_path
    from monopp.trainer import Trainer

    start = time.perf_counter()
    if cfg.data.dataset == "synthetic":
        from monopp.data.synthetic import ensure_dataset

        ensure_dataset(cfg.data)
    train_set = build_dataset(cfg.data, mode="train")
    val_set = None
    if cfg.train.val_every_epochs:
        try:
            split_path(cfg.data.splits_dir, cfg.data.split, "val")
            val_set = build_dataset(cfg.data, mode="val", load_depth=True)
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


# ----------------------------------------------------------------------------------------------
# The table


def _mark(on: bool | None) -> str:
    return "?" if on is None else ("✓" if on else "x")


def study_table(rows: Sequence[Row], minutes: float | None = None) -> str:
    """``study.md``: the Table 3 layout (metric depth, no scaling) and the scale columns."""
    header = ["", *ABLATION_COLUMNS, *(METRIC_LABELS[k] for k in METRIC_NAMES)]
    body, scale = [], []
    for row in rows:
        result = row.result
        metrics = result.get("metrics") or {}
        metric, median = metrics.get("metric") or {}, metrics.get("median") or {}
        label = "MonoPP (full)" if row.name == "full" else f"`{row.name}`"
        marks = [_mark(row.flags.get(c)) for c in ABLATION_COLUMNS]
        values = [format_value(metric.get(k)) if metric else "-" for k in METRIC_NAMES]
        body.append([label, *marks, *values])
        claim = check_metric_claim(metrics) if metric and median else None
        epochs = result.get("epochs") or {}
        scale.append(
            [
                label,
                format_value(median.get("ratio_median")) if median else "-",
                format_value(median.get("ratio_std")) if median else "-",
                format_value(median.get("abs_rel")) if median else "-",
                claim.verdict if claim else "-",
                "/".join(str(epochs.get(s, 0)) for s in STAGES) if epochs else "-",
                _min(result.get("planned_s")),
                _min(result.get("train_s")),
                result.get("status", "not run"),
            ]
        )
    budget = f"{minutes:g} minutes of training per row, " if minutes else ""
    lines = [
        "# Table 3 on the synthetic world",
        "",
        f"{budget}the same synthetic data for every row; metric depth on the synthetic "
        "test split, without any scaling (✓ = on, x = off, from each row's resolved config).",
        "",
        markdown_table(header, body),
        "",
        "Scale: the median over test images of median(GT) / median(prediction) (1 = metric) "
        "and its standard deviation, the AbsRel after per-image median scaling, and the "
        "demo's metric claim (ratio within 1 +- 0.1, metric AbsRel <= 1.3 x median-scaled); "
        "epochs per stage (warmup/homography/distill), the planned and the measured training "
        "time.",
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


def _min(seconds: Any) -> str:
    return "-" if seconds is None else f"{float(seconds) / 60:.1f} min"


def write_study(out: Path, rows: Sequence[Row], minutes: float | None, info: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "study.md").write_text(study_table(rows, minutes))
    payload = {
        **info,
        "minutes_per_run": minutes,
        "rows": [
            {
                "name": row.name,
                "configs": [str(p) for p in row.configs],
                "description": row.description,
                "flags": row.flags,
                **row.result,
            }
            for row in rows
        ],
    }
    (out / "study.json").write_text(json.dumps(payload, indent=2) + "\n")


# ----------------------------------------------------------------------------------------------
# Running a row


def _run(command: list[str]) -> tuple[int, float]:
    print(f"{PROG}: $ {' '.join(command)}", flush=True)
    tic = time.time()
    status = subprocess.run(command, env=os.environ.copy()).returncode
    return status, time.time() - tic


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def earlier_result(run_dir: Path) -> dict[str, Any]:
    """What an earlier run of the study left in a row's folder (status "not run" if nothing)."""
    plan = _read_json(run_dir / PLAN) or {}
    metrics = _read_json(run_dir / "metrics.json")
    if metrics is None:
        return {**plan, "status": "not run"}
    return {**plan, "metrics": metrics, "status": "done"}


def run_row(row: Row, cfg, run_dir: Path, args, tokens: list[str], tag: str) -> dict[str, Any]:
    """Probe, plan, train and evaluate one row (or pick up what an earlier run left)."""
    plan_path = run_dir / PLAN
    plan = _read_json(plan_path) if not args.overwrite else None
    metrics = _read_json(run_dir / "metrics.json") if not args.overwrite else None
    if metrics is not None:
        print(f"{PROG}: {tag} {row.name}: metrics.json exists, skipped (--overwrite retrains)")
        return {**(plan or {}), "metrics": metrics, "status": "done"}

    checkpoint = run_dir / "checkpoints" / "last.pt"
    if plan is not None and checkpoint.is_file():
        print(f"{PROG}: {tag} {row.name}: resuming the interrupted training in {run_dir}")
        command = [sys.executable, "-m", "monopp.train", "--resume", str(run_dir)]
        status, seconds = _run(command)
        plan["train_s"] = (plan.get("train_s") or 0.0) + seconds
    else:
        for name in (*METRICS_FILES, PLAN):
            (run_dir / name).unlink(missing_ok=True)
        print(f"{PROG}: {tag} {row.name}: timing the steps of each stage ...")
        timing = probe(cfg, args.probe_steps)
        per_epoch = epoch_seconds(cfg, timing)
        budget = args.minutes_per_run * 60 - OVERHEAD_S - timing["setup_s"]
        base = stage_epochs(cfg)
        epochs, planned = scale_epochs(base, per_epoch, budget)
        milestones = scale_milestones(
            cfg.optim.lr_milestones, sum(base.values()), sum(epochs.values())
        )
        overrides = schedule_overrides(epochs, milestones)
        command = train_command(row, run_dir, [*tokens, *overrides])
        steps = ", ".join(f"{s} {t:.2f} s" for s, t in timing["step_s"].items())
        note = "" if planned <= budget else "; one epoch per stage, the minimum, does not fit"
        print(
            f"{PROG}: {tag} {row.name}: {steps} per step, {timing['steps_per_epoch']} steps "
            f"per epoch; epochs {'/'.join(str(epochs[s]) for s in STAGES)}: about "
            f"{planned / 60:.1f} min of training for a budget of {max(budget, 0) / 60:.1f} min "
            f"({args.minutes_per_run:g} min less {OVERHEAD_S + timing['setup_s']:.0f} s for "
            f"start-up and evaluation){note}"
        )
        plan = {
            "epochs": epochs,
            "lr_milestones": milestones,
            "probe": timing,
            "epoch_s": per_epoch,
            "planned_s": planned,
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
        "synthetic world, each for the same wall time; write OUT/study.md and study.json.",
    )
    parser.add_argument(
        "--minutes-per-run", type=float, required=True, metavar="N", help="training budget a row"
    )
    parser.add_argument("--out", default="runs/study", metavar="DIR", help="default runs/study")
    parser.add_argument("--only", metavar="NAME[,NAME]", help="rows to run (default: all)")
    parser.add_argument("--overwrite", action="store_true", help="retrain rows that have results")
    # the repository's files, wherever the command runs from
    configs = Path(__file__).resolve().parents[1] / "configs"
    parser.add_argument("--config", default=str(configs / "synthetic_demo.yaml"), metavar="YAML")
    parser.add_argument("--ablations", default=str(configs / "ablations"), metavar="DIR")
    parser.add_argument("--probe-steps", type=int, default=3, metavar="N", help="timed steps")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="for every row")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from monopp.config import ConfigError, load_config

    args = build_parser().parse_args(argv)
    out = Path(args.out)
    try:
        if not args.minutes_per_run > 0:
            raise StudyError(f"--minutes-per-run must be > 0, got {args.minutes_per_run}")
        if args.probe_steps < 0:
            raise StudyError(f"--probe-steps must be >= 0, got {args.probe_steps}")
        bad = [t for t in args.overrides if "=" not in t]
        if bad:
            raise StudyError(f"overrides must be KEY=VALUE, got {bad}")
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
            row.result = earlier_result(out / row.name)
    info = {"config": str(config), "ablations": str(ablations), "overrides": args.overrides}
    failed = 0
    todo = [row for row in rows if row.name in selected]
    for k, row in enumerate(todo, 1):
        tag = f"[{k}/{len(todo)}]"
        row.result = run_row(
            row, configs[row.name], out / row.name, args, list(args.overrides), tag
        )
        failed += row.result["status"] != "done"
        write_study(out, rows, args.minutes_per_run, info)
        print(f"{PROG}: {tag} {row.name}: {row.result['status']}; {out / 'study.md'} updated")
    print(f"{PROG}: wrote {out / 'study.md'} and {out / 'study.json'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
