"""Fetch the official KITTI / Cityscapes split lists and verify them (PROTOCOL.md section 1).

The lists are public data of the monodepth2 / manydepth repositories, not files of monopp.
Every file is checked against the md5, byte size and line count of PROTOCOL.md section 1
before it is written; a file that does not match is never written.

    python scripts/download_splits.py --out splits                # the 7 lists monopp uses
    python scripts/download_splits.py --out splits --all          # every list of section 1
    python scripts/download_splits.py --out splits --from-dir ../shared/splits   # offline copy

Exit status: 0 all verified, 1 a file failed (download or verification), 2 usage error.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import tempfile
import urllib.error
import urllib.request
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

PROG = "download_splits.py"


@dataclass(frozen=True)
class SplitFile:
    """One published split file and its checksums (PROTOCOL.md section 1)."""

    path: str
    lines: int | None
    size: int
    md5: str


FILES = (
    SplitFile("eigen/test_files.txt", 697, 35547, "53d6e3dd982d33e1f80580b96b6ca40b"),
    SplitFile("eigen_benchmark/test_files.txt", 652, 28471, "72743fc50f99603e0adbbc2c92c20428"),
    SplitFile("eigen_zhou/train_files.txt", 39810, 1762076, "7dab315a3a4a265fa444cfb134e9124b"),
    SplitFile("eigen_zhou/val_files.txt", 4424, 195800, "5ff31eadb58699ce7d13c85f979e9ac8"),
    SplitFile("cityscapes/test_files.txt", 1525, 43470, "6c025683fd1b00dc7f3df0d937dbd54d"),
    SplitFile(
        "cityscapes_preprocessed/train_files.txt",
        69731,
        2163296,
        "e223aabc14563277d570dcbdd2ff4a6d",
    ),
    SplitFile(
        "cityscapes_preprocessed/val_files.txt", 7621, 236316, "ad9dbe9be9ac5fb90d785397ea33c4c5"
    ),
)
"""The lists monopp's configs use (train, val and test of KITTI and Cityscapes)."""

EXTRA_FILES = (
    SplitFile(
        "benchmark/eigen_to_benchmark_ids.npy", None, 5344, "53c89a5484e269683d89ae1cfa590b93"
    ),
    SplitFile("eigen_full/train_files.txt", 45200, 1999162, "61a17dd172177a62acd1353c14d95721"),
    SplitFile("eigen_full/val_files.txt", 1776, 78456, "3d7b811d1e6cefa182f3c5bc01907949"),
    SplitFile("eigen_full/all_files.txt", 46976, 2077618, "52f8b1c30aca7167b694f683b9b2fef1"),
    SplitFile("benchmark/train_files.txt", 72084, 3191742, "eb3edc84dfaec3adf8bc06317c459228"),
    SplitFile("benchmark/val_files.txt", 6060, 264702, "ed400f0cfcacb61ece6c458964685541"),
    SplitFile("benchmark/test_files.txt", 500, 4890, "462bace1d0de13c7a9c43a8e326e2ec6"),
    SplitFile("odom/train_files.txt", 36671, 313890, "24afd08784e503cad73a6b865b603723"),
    SplitFile("odom/val_files.txt", 4075, 34816, "9566248e7e2669578d9bbc8f45293f54"),
    SplitFile("odom/test_files_09.txt", 1590, 13200, "9443e61324f44136ff7016c07ffc96aa"),
    SplitFile("odom/test_files_10.txt", 1200, 10890, "971a6d26a268c244726f438bec3cd605"),
    SplitFile("kitti_archives_to_download.txt", 66, 7100, "0d356fe7919588b7e10e8bf1e0638fd4"),
)
"""The other files of section 1 (``--all``)."""

SOURCES = (
    ("nianticlabs/manydepth", "a36212bda725438c0b96ce0793a92f9c148914bf"),
    ("nianticlabs/monodepth2", "b676244e5a1c"),
)
"""Repositories and commits tried in order (manydepth holds every file; monodepth2's copies
of the KITTI lists are byte-identical)."""

URL = "https://raw.githubusercontent.com/{repo}/{commit}/splits/{path}"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def verify(data: bytes, spec: SplitFile) -> list[str]:
    """The ways ``data`` differs from the published file (empty = verified).

    Args:
        data: The file contents.
        spec: The expected checksums.

    Returns:
        Messages such as "md5 mismatch: expected ..., got ...".
    """
    problems = []
    md5 = hashlib.md5(data).hexdigest()
    if md5 != spec.md5:
        problems.append(f"md5 mismatch: expected {spec.md5}, got {md5}")
    lines = data.count(b"\n")
    if spec.lines is not None and lines != spec.lines:
        problems.append(f"line count mismatch: expected {spec.lines}, got {lines}")
    if len(data) != spec.size:
        problems.append(f"size mismatch: expected {spec.size} bytes, got {len(data)}")
    return problems


def download(spec: SplitFile, timeout: float) -> tuple[bytes | None, list[str]]:
    """Try every source URL of a file; (data, errors) with data None if all failed."""
    errors = []
    for repo, commit in SOURCES:
        url = URL.format(repo=repo, commit=commit, path=spec.path)
        try:
            with urllib.request.urlopen(url, timeout=timeout) as response:
                data = response.read()
        except (urllib.error.URLError, OSError) as error:
            errors.append(f"{url}: {error}")
            continue
        problems = verify(data, spec)
        if not problems:
            return data, errors
        errors.append(f"{url}: " + "; ".join(problems))
    return None, errors


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv: Sequence[str] | None = None) -> int:
    """Fetch (or copy) and verify the split files; returns the exit status."""
    parser = _Parser(prog=PROG, description="Fetch and verify the official split lists.")
    parser.add_argument(
        "--out",
        default="splits",
        metavar="DIR",
        help="folder to write the split folders into (default: splits)",
    )
    parser.add_argument(
        "--from-dir",
        metavar="DIR",
        help="copy from this local folder (same layout) instead of downloading",
    )
    parser.add_argument(
        "--all",
        action="store_true",
        help="also eigen_full, benchmark, odom and the KITTI archive list",
    )
    parser.add_argument(
        "--force", action="store_true", help="replace files in --out even when they already verify"
    )
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds per download")
    args = parser.parse_args(argv)

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"{PROG}: error: --out {out} is not a folder", file=sys.stderr)
        return 2
    source = Path(args.from_dir) if args.from_dir else None
    if source is not None and not source.is_dir():
        print(f"{PROG}: error: --from-dir {source} is not a folder", file=sys.stderr)
        return 2

    failed = 0
    for spec in FILES + (EXTRA_FILES if args.all else ()):
        target = out / spec.path
        if not args.force and target.is_file() and not verify(target.read_bytes(), spec):
            print(f"ok      {spec.path} (already there)")
            continue
        if source is not None:
            path = source / spec.path
            if not path.is_file():
                print(f"FAILED  {spec.path}: not found in {source}", file=sys.stderr)
                failed += 1
                continue
            data = path.read_bytes()
            problems = verify(data, spec)
            if problems:
                print(f"FAILED  {path}: " + "; ".join(problems), file=sys.stderr)
                failed += 1
                continue
            if path.resolve() != target.resolve():
                write_atomic(target, data)
        else:
            data, errors = download(spec, args.timeout)
            if data is None:
                print(f"FAILED  {spec.path}: " + " | ".join(errors), file=sys.stderr)
                failed += 1
                continue
            write_atomic(target, data)
        lines = "" if spec.lines is None else f", {spec.lines} lines"
        print(f"ok      {spec.path} (md5 {spec.md5}{lines})")
    total = len(FILES) + (len(EXTRA_FILES) if args.all else 0)
    if failed:
        print(
            f"{PROG}: {failed} of {total} files failed; nothing unverified was written",
            file=sys.stderr,
        )
        return 1
    print(f"{total} files verified in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
