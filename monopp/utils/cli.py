"""Command-line helpers shared by every monopp entry point."""

from __future__ import annotations

import argparse

__all__ = ["OneLineParser", "int_at_least", "positive_float"]


class OneLineParser(argparse.ArgumentParser):
    """An argparse parser whose usage errors are one line, ``PROG: error: ...``, exit status 2."""

    def error(self, message: str):  # noqa: D102 - argparse's hook
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def int_at_least(low: int):
    """An argparse ``type`` accepting integers >= ``low``, with a one-line message otherwise."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}")
        return value

    return parse


def positive_float(text: str) -> float:
    """An argparse ``type`` accepting finite numbers > 0."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value
