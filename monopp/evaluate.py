"""Evaluate a trained MonoPP checkpoint (depth metrics on a test split).

Placeholder: the command is not implemented yet; it parses its (empty) command line honestly
and reports that.
"""

import argparse
import sys
from collections.abc import Sequence

PROG = "monopp.evaluate"
DESCRIPTION = "Evaluate a trained MonoPP checkpoint (depth metrics on a test split)."


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``monopp.evaluate``.

    Returns:
        The parser.
    """
    return argparse.ArgumentParser(prog=PROG, description=DESCRIPTION)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line.

    Args:
        argv: The arguments without the program name; None = ``sys.argv[1:]``.

    Returns:
        The exit status: 1, as the command is not implemented yet.
    """
    build_parser().parse_args(argv)
    print(f"{PROG}: error: not implemented yet", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
