"""Branch the distillation stage: several stage-3 variants from one end-of-stage-2 checkpoint.

    python scripts/distill_branch.py --checkpoint RUN/checkpoints/last.pt --out runs/branch \
        --variant paper: \
        --variant no_consist:schedule.distill.consist=0 \
        --variant log_median:loss.consist_form=log_median [KEY=VALUE ...]

The checkpoint must have been written at the end of the homography stage (e.g. a run with
``train.max_steps`` = the steps of stages 1-2), so every variant starts from the very same
networks, teacher and data order, and only what happens after the freeze differs. Each
``--variant NAME:K=V[,K=V...]`` (an empty list = the checkpoint's own config) may change only
what acts from the freeze on (:data:`BRANCH_FIELDS`); anything else would make the common
stages 1-2 a different run, and is refused naming the field, unless ``--allow FIELD`` names it:
then the variant tests that field's effect on stage 3 alone (e.g. ``loss.cert_flow_px``, which
also masks L_pp in stages 1-2), and the table says so. Trailing ``KEY=VALUE`` tokens apply
to every variant (e.g. ``data.data_path``).

Per variant: stage 3 trains in this process (``OUT/NAME``, the run folder of a normal run),
then ``python -m monopp.evaluate --checkpoint OUT/NAME/checkpoints/last.pt --split SPLIT
--scaling both --output OUT/NAME`` scores it. ``OUT/branch.md`` and ``OUT/branch.json`` hold
one row per variant: test metric AbsRel and d1, median-scaled AbsRel and d1, the median ratio
GT/pred (and its spread), and the last validation epoch's L_mono, ratio and teacher metrics.
A variant with ``metrics.json`` is skipped on a re-run (``--overwrite`` retrains it).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]

BRANCH_FIELDS = (
    "schedule.distill.",
    "loss.consist_form",
    "loss.consist_static_mask",
    "loss.static_delta",
    "optim.keep_state_at_freeze",
    "model.frozen_teacher_precision",
)
"""Config paths (prefixes) a variant may change: they act only from the freeze on."""

RESUMABLE = (
    "data.data_path",
    "data.splits_dir",
    "data.num_workers",
    "train.",
)


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``NAME:K=V,K=V`` -> (NAME, [K=V, ...]); raises ValueError naming the problem."""
    name, sep, rest = text.partition(":")
    if not sep or not name or "/" in name:
        raise ValueError(f"--variant '{text}': expected NAME:KEY=VALUE[,KEY=VALUE...]")
    overrides = [item for item in rest.split(",") if item]
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--variant '{text}': '{item}' is not KEY=VALUE")
    return name, overrides


def check_branch(saved, cfg, allow: tuple[str, ...] = ()) -> list[str]:
    """The changed config paths a branch may not change (empty = a valid branch)."""
    from monopp.config import config_diff

    allowed = BRANCH_FIELDS + RESUMABLE + tuple(allow)
    return [d for d in config_diff(saved, cfg) if not d.startswith(allowed)]


def _last_validation(run: Path) -> dict[str, Any]:
    path = run / "epochs.jsonl"
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    last = rows[-1] if rows else {}
    val = last.get("val", {})
    return {
        "train_mono": last.get("mono"),
        "train_consist": last.get("consist"),
        "val_mono": val.get("mono"),
        "val_ratio": val.get("median/ratio"),
        "val_abs_rel": val.get("metric/abs_rel"),
        "teacher_ratio": val.get("teacher/ratio"),
        "teacher_abs_rel": val.get("teacher/abs_rel"),
        "teacher_student_abs_rel": val.get("teacher/student_abs_rel"),
    }


def run_variant(name: str, overrides: list[str], args: argparse.Namespace) -> dict[str, Any]:
    """Train stage 3 of one variant from the checkpoint and evaluate it; its row."""
    import dataclasses

    from monopp.config import config_from_dict, load_config
    from monopp.data import build_dataset
    from monopp.data.loader import two_view_settings
    from monopp.trainer import Trainer
    from monopp.utils.checkpoint import load_checkpoint

    # read afresh for every variant: the optimiser may update loaded moments in place
    state = load_checkpoint(args.checkpoint, map_location="cpu")
    out = Path(args.out) / name
    saved = config_from_dict(state["config"])
    base = [str(Path(args.out) / "_config.yaml")]
    cfg = load_config(base, [*args.overrides, *overrides, f"train.run_dir={out}"])
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, max_steps=0))
    bad = check_branch(saved, cfg, tuple(args.allow))
    if bad:
        raise ValueError(
            f"variant '{name}' changes {', '.join(bad)}, which act before the freeze: "
            f"a branch may change only {', '.join(BRANCH_FIELDS)} (or what --allow names)"
        )
    two_view = two_view_settings(cfg)  # the pose prior's estimates, where a stage uses it
    train_set = build_dataset(cfg.data, mode="train", two_view=two_view)
    val_set = build_dataset(cfg.data, mode="val", load_depth=True, two_view=two_view)
    trainer = Trainer(cfg, train_set, val_set, run_dir=out)
    trainer.load(args.checkpoint, check_config=False, state=state)
    first_distill = sum(s.epochs for n, s in cfg.schedule.stages if n != "distill")
    if trainer.epoch != first_distill or trainer.epoch_step != 0:
        raise ValueError(
            f"checkpoint '{args.checkpoint}' is at epoch {trainer.epoch} step "
            f"{trainer.epoch_step}, not at the start of the distillation stage (epoch "
            f"{first_distill}, step 0)"
        )
    start = time.perf_counter()
    trainer.fit()
    seconds = time.perf_counter() - start
    cmd = [
        sys.executable, "-m", "monopp.evaluate",
        "--checkpoint", str(out / "checkpoints" / "last.pt"),
        "--split", args.split, "--data-path", cfg.data.data_path,
        "--scaling", "both", "--output", str(out),
    ]  # fmt: skip
    subprocess.run(cmd, check=True, cwd=REPO, timeout=3600)
    metrics = json.loads((out / "metrics.json").read_text())
    return _row(name, overrides, metrics, out, seconds)


def _row(name, overrides, metrics, out, seconds) -> dict[str, Any]:
    return {
        "variant": name,
        "overrides": overrides,
        "metric_abs_rel": metrics["metric"]["abs_rel"],
        "metric_a1": metrics["metric"]["a1"],
        "median_abs_rel": metrics["median"]["abs_rel"],
        "median_a1": metrics["median"]["a1"],
        "ratio": metrics["median"]["ratio_median"],
        "ratio_std": metrics["median"]["ratio_std"],
        "stage3_seconds": seconds,
        **_last_validation(out),
    }


def _fmt(x, digits=3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def write_table(
    rows: list[dict[str, Any]], out: Path, checkpoint: str, allow: Sequence[str] = ()
) -> None:
    """``OUT/branch.md`` and ``OUT/branch.json``."""
    (out / "branch.json").write_text(json.dumps({"checkpoint": checkpoint, "rows": rows}, indent=1))
    lines = [
        f"Stage-3 variants from `{checkpoint}` (test split; last validation epoch).",
        *([f"Also allowed in stage 3 only: {', '.join(allow)}."] if allow else []),
        "",
        "| variant | overrides | ratio GT/pred (std) | metric AbsRel | median AbsRel | "
        "median d1 | val L_mono | val ratio | teacher ratio / AbsRel | student AbsRel "
        "(teacher px) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['variant']} | {' '.join(r['overrides']) or '(checkpoint config)'} | "
            f"{_fmt(r['ratio'])} ({_fmt(r['ratio_std'])}) | {_fmt(r['metric_abs_rel'])} | "
            f"{_fmt(r['median_abs_rel'])} | {_fmt(r['median_a1'])} | {_fmt(r['val_mono'], 4)} | "
            f"{_fmt(r['val_ratio'])} | {_fmt(r['teacher_ratio'])} / "
            f"{_fmt(r['teacher_abs_rel'])} | {_fmt(r['teacher_student_abs_rel'])} |"
        )
    (out / "branch.md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    """Run the variants; 0 = all scored, 1 = one failed (the others still ran), 2 = usage."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", required=True, help="end-of-stage-2 checkpoint")
    parser.add_argument("--out", required=True, help="folder of the variants' runs")
    parser.add_argument(
        "--variant", action="append", required=True, help="NAME:KEY=VALUE[,KEY=VALUE...]"
    )
    parser.add_argument("--split", default="synthetic", help="evaluation split (monopp.evaluate)")
    parser.add_argument("--overwrite", action="store_true", help="retrain scored variants")
    parser.add_argument(
        "--allow",
        action="append",
        default=[],
        metavar="FIELD",
        help="also allow this config path (it acts before the freeze too: the variant then "
        "tests its stage-3 effect alone)",
    )
    parser.add_argument("overrides", nargs="*", help="KEY=VALUE for every variant")
    args = parser.parse_args(argv)
    try:
        variants = [parse_variant(v) for v in args.variant]
    except ValueError as error:
        parser.error(str(error))
    if len({n for n, _ in variants}) != len(variants):
        parser.error("--variant: names must differ")
    checkpoint = Path(args.checkpoint)
    if not checkpoint.is_file():
        parser.error(f"--checkpoint '{checkpoint}' is not a file")

    from monopp.config import config_from_dict, dump_yaml
    from monopp.utils.checkpoint import load_checkpoint

    state = load_checkpoint(checkpoint, map_location="cpu")
    out = Path(args.out)
    del state["model"], state["optimizer"]
    out.mkdir(parents=True, exist_ok=True)
    (out / "_config.yaml").write_text(dump_yaml(config_from_dict(state["config"])))
    rows, failed = [], False
    for name, overrides in variants:
        run = out / name
        if (run / "metrics.json").is_file() and not args.overwrite:
            metrics = json.loads((run / "metrics.json").read_text())
            rows.append(_row(name, overrides, metrics, run, None))
        else:
            if run.exists():
                import shutil

                shutil.rmtree(run)
            try:
                rows.append(run_variant(name, overrides, args))
            except (ValueError, subprocess.CalledProcessError) as error:
                print(f"distill_branch.py: variant '{name}': {error}", file=sys.stderr)
                failed = True
                continue
        write_table(rows, out, str(checkpoint), args.allow)
        print((out / "branch.md").read_text())
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
