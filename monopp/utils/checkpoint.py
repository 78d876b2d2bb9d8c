"""Atomic checkpoint files."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "CheckpointWriteError",
    "WEIGHTS_CHOICES",
    "WEIGHTS_HELP",
    "checkpoint_weights",
    "save_checkpoint",
    "load_checkpoint",
    "link_or_copy",
    "remove_stale_temporaries",
]

CHECKPOINT_FORMAT = "monopp-checkpoint-v1"

#: Which weights a checkpoint's reader takes (``--weights``): ``auto`` the weight average
#: where the run kept one (``optim.ema_decay``) and the trained weights otherwise; ``ema``
#: the average (an error without one); ``raw`` the trained weights.
WEIGHTS_CHOICES = ("auto", "ema", "raw")
WEIGHTS_HELP = (
    "which weights: auto (default) the run's weight average where it kept one "
    "(optim.ema_decay), else the trained ones; ema; raw"
)


class CheckpointError(ValueError):
    """A file that is not a readable monopp checkpoint."""


class CheckpointWriteError(RuntimeError):
    """A checkpoint could not be written (full disk, read-only folder); the old one is intact."""


def _write_error(path: Path, error: OSError) -> CheckpointWriteError:
    reason = error.strerror or str(error)
    kept = (
        f"the previous {path.name} is intact" if path.is_file() else f"no {path.name} was written"
    )
    return CheckpointWriteError(f"cannot write checkpoint '{path}': {reason}; {kept}")


def save_checkpoint(state: dict[str, Any], path: str | Path) -> Path:
    """Write ``state`` to ``path`` atomically (temporary file in the same folder + rename).

    A crash or a full disk while writing leaves the previous file at ``path`` intact (a kill
    can leave the temporary ``.NAME.*.tmp`` behind; :func:`remove_stale_temporaries` clears
    it).

    Raises:
        CheckpointWriteError: naming the path and the reason when the file cannot be written
            (nothing is left behind then).
    """
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            torch.save({"format": CHECKPOINT_FORMAT, **state}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as error:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise _write_error(path, error) from error
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise
    return path


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Delete the temporary files (``.NAME.*.tmp``) that a killed writer left in ``folder``.

    A process killed inside :func:`save_checkpoint` or :func:`link_or_copy` leaves its
    partial temporary file behind (the checkpoint itself stays intact). Call this only when
    no other process writes checkpoints into ``folder``.

    Returns:
        The files removed.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = []
    for tmp in sorted(folder.glob(".*.tmp")):
        if tmp.is_file():
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Raises:
        CheckpointError: naming the path when the file is missing, unreadable or not a monopp
            checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint '{path}' does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means the same to the user
        raise CheckpointError(f"checkpoint '{path}' cannot be read: {exc}") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"'{path}' is not a monopp checkpoint (no '{CHECKPOINT_FORMAT}' marker)"
        )
    return state


def checkpoint_weights(
    state: dict[str, Any], path: str | Path, weights: str = "auto"
) -> tuple[dict[str, torch.Tensor], str]:
    """The network weights of a checkpoint and which they are (``"ema"`` or ``"raw"``).

    The trained weights (``state["model"]``, what a resume continues from) with, for ``ema``
    (and ``auto`` when the run kept one), the weight average's networks
    (``state["ema"]["weights"]``, :mod:`monopp.utils.ema`) in place of theirs.

    Raises:
        CheckpointError: no model weights, an unknown ``weights``, or ``ema`` asked of a
            checkpoint without an average.
    """
    if weights not in WEIGHTS_CHOICES:
        raise CheckpointError(f"weights '{weights}': expected one of {', '.join(WEIGHTS_CHOICES)}")
    model = state.get("model")
    if not isinstance(model, dict):
        raise CheckpointError(f"checkpoint '{path}' holds no model weights")
    ema = state.get("ema")
    if weights == "raw" or (weights == "auto" and not ema):
        return model, "raw"
    if not ema:
        raise CheckpointError(
            f"checkpoint '{path}' holds no weight average (trained with optim.ema_decay 0): "
            "use --weights raw (or auto)"
        )
    return {**model, **ema["weights"]}, "ema"


def link_or_copy(source: str | Path, target: str | Path) -> Path:
    """Make ``target`` hold ``source``'s bytes, atomically: a hard link where possible, else a copy.

    ``source`` is later replaced (never modified in place) by :func:`save_checkpoint`, so a
    link keeps the old content.
    """
    source, target = Path(source), Path(target)
    tmp = target.with_name(f".{target.name}.link.tmp")
    try:
        tmp.unlink(missing_ok=True)
        try:
            os.link(source, tmp)
        except OSError:
            import shutil

            shutil.copyfile(source, tmp)
        os.replace(tmp, target)
    except OSError as error:
        tmp.unlink(missing_ok=True)
        raise _write_error(target, error) from error
    return target
