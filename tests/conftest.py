"""Shared test fixtures: the project's ../shared folder (reference scenes, real data, splits)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_root() -> Path:
    """The shared folder beside the checkout (override with MONOPP_SHARED)."""
    return Path(os.environ.get("MONOPP_SHARED", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    root = shared_root()
    if not root.is_dir():
        pytest.skip(f"shared data folder {root} is absent (a fresh clone has none)")
    return root
