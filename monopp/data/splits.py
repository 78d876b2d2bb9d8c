"""Split files: parsing, validation and writing (PROTOCOL.md section 1).

A split file lists one item per line, fields separated by whitespace:

* KITTI raw: ``DATE/DRIVE_sync FRAME SIDE``, e.g. ``2011_09_26/2011_09_26_drive_0002_sync
  0000000069 l``. FRAME is an integer (zero-padded in eigen, plain elsewhere), SIDE is
  ``l``/``r`` (or ``2``/``3``). A line with two fields has no side (the left camera); a line
  with one field means frame 0.
* Cityscapes: ``CITY STEM``, e.g. ``ulm ulm_000002_000025``.
* Own data (folders of frames or videos): ``SEQUENCE FRAME``, SEQUENCE a folder or video file
  relative to the data root (``.`` for the root itself), FRAME the 0-based frame number.

Every problem is reported with the file and the 1-based line number (``file:line``). Empty
lines, unknown sides, non-integer frames and extra fields are errors, not skipped.
The official lists are not part of this repository: see ``splits/README.md``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "SIDE_TO_CAMERA",
    "CityscapesItem",
    "KittiItem",
    "SplitError",
    "SplitLine",
    "parse_cityscapes_split",
    "parse_kitti_split",
    "read_split_lines",
    "split_path",
    "write_split",
]

SIDE_TO_CAMERA = {"l": 2, "r": 3, "2": 2, "3": 3}
"""KITTI side field -> colour camera number (``image_02`` left, ``image_03`` right)."""

MODE_FILES = {"train": "train_files.txt", "val": "val_files.txt", "test": "test_files.txt"}
"""The file of a split folder that each mode reads."""


class SplitError(ValueError):
    """A split file is missing, empty or has a malformed line (the message names it)."""


@dataclass(frozen=True)
class SplitLine:
    """One non-empty line of a split file.

    Attributes:
        file: The split file.
        number: 1-based line number.
        text: The line without surrounding whitespace.
    """

    file: str
    number: int
    text: str

    @property
    def where(self) -> str:
        """``file:line`` for messages."""
        return f"{self.file}:{self.number}"

    @property
    def fields(self) -> list[str]:
        """The whitespace-separated fields."""
        return self.text.split()


@dataclass(frozen=True)
class KittiItem:
    """A KITTI-style split entry (also used for own-data sequences, with ``side`` None).

    Attributes:
        folder: The drive (or sequence) folder relative to the data root.
        frame: The frame number.
        side: ``"l"``, ``"r"``, ``"2"``, ``"3"`` or None (left / not applicable).
        line: The split line it came from.
    """

    folder: str
    frame: int
    side: str | None
    line: SplitLine

    @property
    def camera(self) -> int:
        """KITTI colour camera number: 2 (left, also for no side) or 3 (right)."""
        return SIDE_TO_CAMERA[self.side] if self.side is not None else 2

    @property
    def date(self) -> str:
        """The first path component of the folder (the KITTI recording date)."""
        return Path(self.folder).parts[0] if Path(self.folder).parts else self.folder


@dataclass(frozen=True)
class CityscapesItem:
    """A Cityscapes split entry.

    Attributes:
        city: The city folder.
        stem: The frame stem ``city_SEQUENCE_FRAME``.
        line: The split line it came from.
    """

    city: str
    stem: str
    line: SplitLine


def read_split_lines(path: str | Path) -> list[SplitLine]:
    """The lines of a split file; empty lines are errors.

    Args:
        path: The split file.

    Returns:
        Its lines in order.

    Raises:
        SplitError: The file is missing, unreadable, empty or has an empty line.
    """
    path = Path(path)
    if not path.is_file():
        raise SplitError(f"split file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise SplitError(f"cannot read split file {path}: {error}") from error
    raw = text.split("\n")
    if raw and raw[-1] == "":
        raw.pop()  # the final newline does not start another line
    lines = []
    for number, line in enumerate(raw, start=1):
        stripped = line.strip()
        if not stripped:
            raise SplitError(f"{path}:{number}: empty line")
        lines.append(SplitLine(str(path), number, stripped))
    if not lines:
        raise SplitError(f"split file {path} has no lines")
    return lines


def _frame(line: SplitLine, token: str) -> int:
    if not (token.isascii() and token.isdigit()):
        raise SplitError(
            f"{line.where}: frame {token!r} is not a non-negative integer (line: {line.text!r})"
        )
    return int(token)


def parse_kitti_split(path: str | Path, sides: bool = True) -> list[KittiItem]:
    """Parse a KITTI-style split (``folder frame side``; frames as integers).

    Args:
        path: The split file.
        sides: Whether a side field is allowed (False for own-data ``sequence frame`` lines).

    Returns:
        The items in file order.

    Raises:
        SplitError: Naming the file and line of the first malformed line.
    """
    items = []
    max_fields = 3 if sides else 2
    for line in read_split_lines(path):
        fields = line.fields
        if len(fields) > max_fields:
            expected = "'folder frame side'" if sides else "'sequence frame'"
            raise SplitError(
                f"{line.where}: expected {expected}, got {len(fields)} fields (line: {line.text!r})"
            )
        frame = _frame(line, fields[1]) if len(fields) >= 2 else 0
        side = fields[2] if len(fields) == 3 else None
        if side is not None and side not in SIDE_TO_CAMERA:
            raise SplitError(
                f"{line.where}: side {side!r} is not one of l, r, 2, 3 (line: {line.text!r})"
            )
        items.append(KittiItem(fields[0], frame, side, line))
    return items


def parse_cityscapes_split(path: str | Path) -> list[CityscapesItem]:
    """Parse a Cityscapes split (``city stem``).

    Args:
        path: The split file.

    Returns:
        The items in file order.

    Raises:
        SplitError: Naming the file and line of the first malformed line.
    """
    items = []
    for line in read_split_lines(path):
        fields = line.fields
        if len(fields) != 2:
            raise SplitError(
                f"{line.where}: expected 'city stem', got {len(fields)} fields "
                f"(line: {line.text!r})"
            )
        city, stem = fields
        if not stem.startswith(city + "_"):
            raise SplitError(
                f"{line.where}: stem {stem!r} does not start with the city "
                f"{city!r} (line: {line.text!r})"
            )
        items.append(CityscapesItem(city, stem, line))
    return items


def split_path(splits_dir: str | Path, split: str | Path, mode: str) -> Path:
    """The split file for a split name or an explicit file.

    Args:
        splits_dir: Folder with one sub-folder per split.
        split: A split name (``eigen_zhou``) or the path of a split file.
        mode: "train", "val" or "test": which file of the split folder.

    Returns:
        ``split`` itself when it is an existing file, else ``splits_dir/split/<mode>_files.txt``.

    Raises:
        SplitError: Neither exists (the message lists what the split folder holds).
    """
    if mode not in MODE_FILES:
        raise ValueError(f"mode must be one of {sorted(MODE_FILES)}, got {mode!r}")
    candidate = Path(split)
    if candidate.is_file():
        return candidate
    folder = Path(splits_dir) / str(split)
    path = folder / MODE_FILES[mode]
    if path.is_file():
        return path
    if folder.is_dir():
        present = sorted(p.name for p in folder.glob("*.txt"))
        raise SplitError(
            f"split file not found: {path} (the folder holds {present or 'no .txt'}"
            f"; see splits/README.md)"
        )
    raise SplitError(
        f"split file not found: {path} (no split folder {folder}; the official "
        f"lists are downloaded with scripts/download_splits.py, see "
        f"splits/README.md)"
    )


def write_split(path: str | Path, lines: Iterable[str]) -> int:
    """Write split lines, one per line with a final newline.

    Args:
        path: The file to write (parent folders are created).
        lines: The lines, without newlines.

    Returns:
        The number of lines written.
    """
    lines = list(lines)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{line}\n" for line in lines), encoding="utf-8")
    return len(lines)
