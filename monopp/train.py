"""Train a MonoPP model: ``python -m monopp.train --config FILE ... [a.b=value ...]``.

The config is the merge of the ``--config`` files (left to right), then the ``a.b=value``
overrides, then ``--run-dir``. ``--print-config`` prints the resolved config as yaml and exits.
Configuration problems are printed one per line and exit with status 2; so is any other bad
input (a checkpoint, a run folder that already holds a run, a split, a missing or unreadable
frame), found before anything is written. docs/reliability.md lists every case.
"""

import argparse
import dataclasses
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import torch
import yaml

from monopp.config import ConfigError, dump_yaml, load_config
from monopp.trainer import TrainingError
from monopp.utils.checkpoint import CheckpointError
from monopp.utils.cli import OneLineParser

PROG = "monopp.train"


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``monopp.train``.

    Returns:
        The parser.
    """
    parser = OneLineParser(
        prog=PROG,
        description="Train MonoPP: metric self-supervised monocular depth from video and the "
        "camera height.",
        epilog="example: python -m monopp.train --config configs/kitti_monopp.yaml "
        "optim.batch_size=8 --run-dir runs/kitti_b8",
    )
    parser.add_argument(
        "--config",
        action="append",
        default=[],
        metavar="FILE",
        help="yaml config file; repeat to merge several, later ones win",
    )
    parser.add_argument(
        "--run-dir", metavar="DIR", help="run folder (same as the override train.run_dir=DIR)"
    )
    parser.add_argument(
        "--resume",
        metavar="DIR_OR_CHECKPOINT",
        help="continue a run from its folder or from a checkpoint file",
    )
    parser.add_argument(
        "--print-config", action="store_true", help="print the resolved config as yaml and exit"
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="start afresh in a run folder that already holds a run",
    )
    parser.add_argument(
        "overrides",
        nargs="*",
        metavar="KEY=VALUE",
        help="config overrides such as optim.learning_rate=1e-4, applied last",
    )
    return parser


def _error(message: str) -> None:
    print(f"{PROG}: error: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the training command line.

    Args:
        argv: The arguments without the program name; None = ``sys.argv[1:]``.

    Returns:
        The exit status: 0 on success; 2 for bad input (config, data, split, checkpoint, run
        folder; argparse itself exits with 2 on malformed arguments), found before anything
        is written, or a broken image met while training; 1 when training fails (non-finite
        steps, a full disk, a dead distributed worker).
    """
    args = build_parser().parse_intermixed_args(argv)
    overrides = list(args.overrides)
    if args.run_dir is not None:
        # json quoting makes yaml read the folder name as a string, whatever it looks like
        overrides.append(f"train.run_dir={json.dumps(args.run_dir)}")
    try:
        cfg = load_config(args.config, overrides)
    except ConfigError as error:
        for problem in error.problems:
            _error(str(problem))
        return 2
    if args.print_config:
        print(dump_yaml(cfg), end="")
        return 0
    from monopp.data.images import DataError
    from monopp.utils.checkpoint import CheckpointWriteError

    try:
        return _train(cfg, args, overrides)
    except (UsageError, CheckpointError) as error:
        _error(_one_line(error))
        return 2
    except DataError as error:  # a file that only broke when it was decoded, mid-run
        _error(f"{_one_line(error)}; training stopped, the checkpoints are as they were")
        return 2
    except (TrainingError, CheckpointWriteError) as error:
        _error(_one_line(error))
        return 1
    except OSError as error:  # writing the logs: a full disk, a folder gone read-only
        _error(f"cannot write to the run folder: {error}")
        return 1


class UsageError(ValueError):
    """Bad input that the user must fix (exit status 2)."""


def _one_line(error: BaseException) -> str:
    """The message of an error on one line (a DataLoader worker wraps it in its traceback)."""
    text = str(error).strip()
    if "Original Traceback" in text:
        last = text.splitlines()[-1]
        text = last.split(": ", 1)[1] if last.startswith(type(error).__module__) else last
    return " ".join(text.split())


def _resume_source(resume: str) -> tuple[Path, Path]:
    """(checkpoint file, run folder) from a --resume argument."""
    path = Path(resume)
    if path.is_dir():
        checkpoint = path / "checkpoints" / "last.pt"
        if not checkpoint.is_file():
            raise UsageError(f"--resume: '{path}' holds no checkpoints/last.pt")
        return checkpoint, path
    if path.is_file():
        run_dir = path.parent.parent if path.parent.name == "checkpoints" else path.parent
        return path, run_dir
    raise UsageError(f"--resume: '{path}' is neither a run folder nor a checkpoint file")


RUN_FILES = (
    "config.yaml",
    "checkpoints",
    "train_log.jsonl",
    "epochs.jsonl",
    "selection.json",
    "road_normal.json",
    "tensorboard",
)
"""What a run writes into its folder (what ``--overwrite`` replaces)."""


def _holds_run(run_dir: Path) -> bool:
    return (run_dir / "config.yaml").exists() or (run_dir / "checkpoints").exists()


def _check_writable(run_dir: Path) -> None:
    """Refuse a run folder that cannot be created or written, before anything is written."""
    existing = run_dir
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"run folder '{run_dir}' cannot be created: '{existing}' is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"run folder '{run_dir}' cannot be written: '{existing}' is read-only")


def _check_data(dataset, what: str) -> None:
    """Check a split against the disk before training; raise a UsageError naming the problem.

    Every file the split needs exists and has a readable image header (no decoding: a
    truncated body is found when it is read, or by ``monopp.data.check --decode``), and the
    first sample of every sequence loads (its calibration or camera file, its video).
    """
    from monopp.data.check import check_dataset

    report = check_dataset(dataset, decode=False, progress=False)
    if report["problems"]:
        bad = report["items"] - report["ok"]
        raise UsageError(
            f"{what} split {dataset.split_file}: {bad} of {report['items']} lines need files "
            f"that are missing or unreadable; first: {report['problems'][0]} (python -m "
            "monopp.data.check lists them all)"
        )
    first_of: dict[str, int] = {}
    for index, item in enumerate(dataset.items):
        first_of.setdefault(str(getattr(item, "folder", getattr(item, "city", ""))), index)
    for index in first_of.values():
        dataset[index]


def _train(cfg, args, overrides: list[str]) -> int:
    from monopp.config import config_from_dict
    from monopp.data import build_dataset
    from monopp.data.images import DataError
    from monopp.data.loader import two_view_settings
    from monopp.data.splits import SplitError, split_path
    from monopp.trainer import Trainer, incompatible_fields
    from monopp.utils.checkpoint import load_checkpoint
    from monopp.utils.distributed import init_distributed, shutdown_distributed

    # 1. Everything that can be wrong with the input is found before anything is written.
    checkpoint = state = None
    if args.resume is not None:
        checkpoint, source_run = _resume_source(args.resume)
        state = load_checkpoint(checkpoint)
        if not args.config:  # the run's own config, with this command's overrides on top
            cfg = _saved_config(state["config"], overrides)
        if args.run_dir is None:
            cfg = dataclasses.replace(
                cfg, train=dataclasses.replace(cfg.train, run_dir=str(source_run))
            )
        try:
            saved = config_from_dict(state["config"])
        except ConfigError as error:
            raise UsageError(
                f"--resume: checkpoint '{checkpoint}' holds a config that cannot be read: {error}"
            ) from None
        differ = incompatible_fields(saved, cfg)
        if differ:
            raise UsageError(
                f"--resume: checkpoint '{checkpoint}' was trained with a different config: "
                f"{', '.join(_describe_diff(saved, cfg, differ))}; a resumed run may change "
                "only where the data and the run live, how long it trains and how often it "
                "logs (monopp.trainer.RESUMABLE_FIELDS): drop --config or start a new run"
            )
    run_dir = Path(cfg.train.run_dir)
    continuing = checkpoint is not None and run_dir.resolve() == source_run.resolve()
    if not continuing and _holds_run(run_dir) and not args.overwrite:
        raise UsageError(
            f"run folder '{run_dir}' already holds a run; pass --resume {run_dir} to continue it, "
            "--overwrite to start afresh, or choose another --run-dir"
        )
    if continuing and not args.overwrite and (run_dir / "config.yaml").is_file():
        # the folder's own run must be the checkpoint's (a checkpoint copied into another run)
        try:
            folder_cfg = load_config([run_dir / "config.yaml"])
        except ConfigError as error:
            raise UsageError(
                f"--resume: run folder '{run_dir}' holds a config.yaml that cannot be read "
                f"({error.problems[0]}); pass --run-dir NEW or --overwrite"
            ) from None
        differ = incompatible_fields(saved, folder_cfg)
        if differ:
            raise UsageError(
                f"--resume: run folder '{run_dir}' holds a run of a different config than "
                f"checkpoint '{checkpoint}': "
                f"{', '.join(_describe_diff(saved, folder_cfg, differ, 'folder'))}"
                "; pass --run-dir NEW to continue elsewhere, or --overwrite"
            )
    _check_writable(run_dir)
    try:
        if cfg.data.dataset == "synthetic":
            from monopp.data.synthetic import ensure_dataset, wait_for_dataset

            if int(os.environ.get("RANK", "0")) == 0:
                ensure_dataset(cfg.data)
            else:  # torchrun: rank 0 generates, the others wait for it
                wait_for_dataset(cfg.data, timeout_s=cfg.train.ddp_timeout_s)
        two_view = two_view_settings(cfg)  # the pose prior's two-view estimates, if used
        train_set = build_dataset(cfg.data, mode="train", two_view=two_view)
        if not Path(cfg.data.data_path).is_dir():
            raise UsageError(f"data.data_path '{cfg.data.data_path}' is not a folder")
        _check_data(train_set, "training")
        try:
            split_path(cfg.data.splits_dir, cfg.data.split, "val")
        except SplitError:
            val_set = None  # the split has no validation list
        else:
            # GT where present
            val_set = build_dataset(cfg.data, mode="val", load_depth=True, two_view=two_view)
            _check_data(val_set, "validation")
    except (SplitError, DataError, FileNotFoundError, ValueError) as error:
        raise UsageError(_one_line(error)) from None

    # 2. Train.
    first_rank = int(os.environ.get("RANK", "0")) == 0  # torchrun: one process clears
    if args.overwrite and not continuing and first_rank and _holds_run(run_dir):
        _clear_run(run_dir)
    device_type = "cuda" if cfg.train.device != "cpu" and torch.cuda.is_available() else "cpu"
    dist = init_distributed(device_type, cfg.train.ddp_timeout_s)
    failed = False
    try:
        trainer = Trainer(cfg, train_set, val_set, run_dir=run_dir, dist=dist)
        if checkpoint is not None:
            trainer.load(checkpoint, state=state)
            state = None  # free the tensors
            print(f"{PROG}: resuming {checkpoint} at epoch {trainer.epoch}, step {trainer.step}")
        trainer.fit()
    except RuntimeError as error:
        failed = True
        ours = isinstance(error, (TrainingError, DataError))  # not the process group's
        if dist.enabled and not ours and _collective_failure(error):
            raise TrainingError(
                f"distributed training failed on rank {dist.rank} of {dist.world_size}: a "
                "worker died or stopped answering (train.ddp_timeout_s = "
                f"{cfg.train.ddp_timeout_s} s); {_one_line(error)[:300]}"
            ) from None
        raise
    finally:
        if not (failed and dist.enabled):  # a broken group can hang on the way out
            shutdown_distributed()
    if dist.is_main:
        print(f"{PROG}: done; run folder {run_dir}")
    return 0


def _describe_diff(saved, cfg, paths: list[str], other: str = "now") -> list[str]:
    """``path (checkpoint A, now B)`` for each differing dotted path."""

    def value(c, path: str):
        for key in path.split("."):
            c = getattr(c, key)
        return list(c) if isinstance(c, tuple) else c

    return [f"{p} (checkpoint {value(saved, p)!r}, {other} {value(cfg, p)!r})" for p in paths]


def _clear_run(run_dir: Path) -> None:
    """--overwrite: remove what an earlier run wrote (nothing else in the folder)."""
    import shutil

    removed = []
    for name in RUN_FILES:
        path = run_dir / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
        else:
            continue
        removed.append(name)
    print(f"{PROG}: --overwrite: removed the earlier run's {', '.join(removed)} in {run_dir}")


def _collective_failure(error: RuntimeError) -> bool:
    """Whether an error comes from the process group (a dead or hung peer, a timeout)."""
    import traceback

    dist_error = getattr(torch.distributed, "DistError", ())
    if dist_error and isinstance(error, dist_error):  # nccl, and gloo in newer releases
        return True
    parts = (f"{os.sep}torch{os.sep}distributed{os.sep}", f"{os.sep}parallel{os.sep}distributed.py")
    frames = traceback.extract_tb(error.__traceback__)
    if any(part in frame.filename for frame in frames for part in parts):
        return True
    text = str(error).lower()
    return any(word in text for word in ("gloo", "nccl", "timeout", "timed out", "peer"))


def _saved_config(saved: dict, overrides: list[str]):
    """A checkpoint's config with command-line overrides applied, checked like any config."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "saved.yaml"
        path.write_text(yaml.safe_dump(saved))
        try:
            return load_config([path], overrides)
        except ConfigError as error:
            raise UsageError(f"--resume: {error}") from None


if __name__ == "__main__":
    sys.exit(main())
