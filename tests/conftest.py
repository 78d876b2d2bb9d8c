"""Shared test fixtures: the project's ../shared folder (reference scenes, real data, splits)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"  # tests name config files by this path, never relative to the cwd
TINY_CONFIG = CONFIGS / "synthetic_tiny.yaml"


def shared_root() -> Path:
    """The shared folder beside the checkout (override with MONOPP_SHARED)."""
    return Path(os.environ.get("MONOPP_SHARED", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    root = shared_root()
    if not root.is_dir():
        pytest.skip(f"shared data folder {root} is absent (a fresh clone has none)")
    return root


def require_shared(*relative: str | Path) -> Path:
    """The shared folder, after skipping the calling test unless it holds every ``relative``
    path (a partial copy of ../shared skips the tests whose files it lacks, never errors)."""
    root = shared_root()
    if not root.is_dir():
        pytest.skip(f"shared data folder {root} is absent (a fresh clone has none)")
    missing = [str(r) for r in relative if not (root / r).exists()]
    if missing:
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        shown = ", ".join(missing[:3]) + more
        pytest.skip(f"shared data folder {root} lacks {shown}")
    return root
