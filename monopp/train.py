"""Train a MonoPP model: ``python -m monopp.train --config FILE ... [a.b=value ...]``.

The config is the merge of the ``--config`` files (left to right), then the ``a.b=value``
overrides, then ``--run-dir``. ``--print-config`` prints the resolved config as yaml and exits.
Configuration problems are printed one per line and exit with status 2.
"""

import argparse
import json
import sys
from collections.abc import Sequence

from monopp.config import ConfigError, dump_yaml, load_config

PROG = "monopp.train"


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``monopp.train``.

    Returns:
        The parser.
    """
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Train MonoPP: metric self-supervised monocular depth from video and the "
        "camera height.",
        epilog="example: python -m monopp.train --config configs/kitti_monopp.yaml "
        "optim.batch_size=8 --run-dir runs/kitti_b8",
    )
    parser.add_argument("--config", action="append", default=[], metavar="FILE",
                        help="yaml config file; repeat to merge several, later ones win")
    parser.add_argument("--run-dir", metavar="DIR",
                        help="run folder (same as the override train.run_dir=DIR)")
    parser.add_argument("--resume", metavar="DIR_OR_CHECKPOINT",
                        help="continue a run from its folder or from a checkpoint file")
    parser.add_argument("--print-config", action="store_true",
                        help="print the resolved config as yaml and exit")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE",
                        help="config overrides such as optim.learning_rate=1e-4, applied last")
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
    if args.resume is not None:
        _error("--resume is not implemented yet")
        return 1
    _error("the trainer is not implemented yet (use --print-config)")
    return 1


if __name__ == "__main__":
    sys.exit(main())
