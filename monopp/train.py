"""Train a MonoPP model: ``python -m monopp.train --config FILE ... [a.b=value ...]``.

The config is the merge of the ``--config`` files (left to right), then the ``a.b=value``
overrides, then ``--run-dir``. ``--print-config`` prints the resolved config as yaml and exits.
Configuration problems are printed one per line and exit with status 2.
"""

import argparse
import dataclasses
import json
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
        The exit status: 0 on success, 1 when the requested action is unavailable, 2 for an
        invalid config (argparse itself exits with 2 on malformed arguments).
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
    try:
        return _train(cfg, args, overrides)
    except UsageError as error:
        _error(str(error))
        return 2
    except (TrainingError, CheckpointError) as error:
        _error(str(error))
        return 1


class UsageError(ValueError):
    """Bad input that the user must fix (exit status 2)."""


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


def _train(cfg, args, overrides: list[str]) -> int:
    from monopp.data import build_dataset
    from monopp.data.splits import SplitError
    from monopp.trainer import Trainer
    from monopp.utils.checkpoint import load_checkpoint
    from monopp.utils.distributed import init_distributed, shutdown_distributed

    checkpoint = None
    if args.resume is not None:
        checkpoint, run_dir = _resume_source(args.resume)
        if not args.config:  # the run's own config, with this command's overrides on top
            cfg = _saved_config(load_checkpoint(checkpoint)["config"], overrides)
        if args.run_dir is None:
            cfg = dataclasses.replace(
                cfg, train=dataclasses.replace(cfg.train, run_dir=str(run_dir))
            )
    run_dir = Path(cfg.train.run_dir)
    if checkpoint is None and (run_dir / "config.yaml").exists() and not args.overwrite:
        raise UsageError(
            f"run folder '{run_dir}' already holds a run; pass --resume {run_dir} to continue it, "
            "--overwrite to start afresh, or choose another --run-dir"
        )
    try:
        if cfg.data.dataset == "synthetic":
            from monopp.data.synthetic import ensure_dataset

            ensure_dataset(cfg.data)
        train_set = build_dataset(cfg.data, mode="train")
        try:
            val_set = build_dataset(cfg.data, mode="val", load_depth=True)  # GT where present
        except SplitError:
            val_set = None
    except (SplitError, FileNotFoundError, ValueError) as error:
        raise UsageError(str(error)) from None
    device_type = "cuda" if cfg.train.device != "cpu" and torch.cuda.is_available() else "cpu"
    dist = init_distributed(device_type, cfg.train.ddp_timeout_s)
    try:
        trainer = Trainer(cfg, train_set, val_set, run_dir=run_dir, dist=dist)
        if checkpoint is not None:
            trainer.load(checkpoint)
            print(f"{PROG}: resuming {checkpoint} at epoch {trainer.epoch}, step {trainer.step}")
        trainer.fit()
    finally:
        shutdown_distributed()
    if dist.is_main:
        print(f"{PROG}: done; run folder {run_dir}")
    return 0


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
