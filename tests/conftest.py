"""Shared test fixtures: the project's ../shared folder (reference scenes, real data, splits)."""

from __future__ import annotations

import os
import shutil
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


@pytest.fixture(scope="module", autouse=True)
def _remove_module_folders(request, tmp_path_factory):
    """Remove the temporary folders a test module made once its tests have all passed.

    Module-scoped fixtures (trained checkpoints of a few hundred MB, generated worlds) take
    their folders from ``tmp_path_factory``, which pytest keeps until the session ends; kept
    for every module they filled a CI disk. pyproject's ``tmp_path_retention_policy =
    "failed"`` already removes each passed test's own ``tmp_path``; this does the same for the
    module's folders. A module with a failure keeps everything, to look at.
    """
    base = tmp_path_factory.getbasetemp()
    before = set(base.iterdir())
    failed_before = request.session.testsfailed
    yield
    if request.session.testsfailed != failed_before:
        return
    for path in set(base.iterdir()) - before:
        shutil.rmtree(path, ignore_errors=True)
