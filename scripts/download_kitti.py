"""Download and unpack the KITTI raw archives that split lists need (PROTOCOL.md A.1).

The drives come from the split lines (``2011_09_26/2011_09_26_drive_0001_sync 5 l``), one
calibration archive per recording date. Archives are fetched from ``--base-url`` under the
names KITTI serves them::

    BASE/2011_09_26_calib.zip
        -> OUT/2011_09_26/calib_{cam_to_cam,velo_to_cam,imu_to_velo}.txt
    BASE/2011_09_26_drive_0001/2011_09_26_drive_0001_sync.zip
        -> OUT/2011_09_26/2011_09_26_drive_0001_sync/{image_00..03,oxts,velodyne_points}/

    python scripts/download_kitti.py --split eigen_zhou --split eigen --out data/kitti --dry-run
    python scripts/download_kitti.py --split eigen_zhou --split eigen --out data/kitti
    python scripts/download_kitti.py --files my_split.txt --out data/kitti --jpeg --delete-archives

Each archive is downloaded to ``ARCHIVE_DIR/NAME.zip.part``; an interrupted download continues
from where it stopped with an HTTP Range request (from byte 0 when the server ignores Range),
within the run (``--retries``) or in a later run. The size is checked against the server's
Content-Length, the md5 against ``--checksums`` where one is given, and every member's CRC
(``zipfile`` testzip) before anything is unpacked. An archive is unpacked into a temporary
folder inside OUT and only then moved into place, so OUT never holds a half-written drive. A
drive folder (or a date's three calib files) already in OUT is skipped, so a rerun fetches only
what is missing.

A failed archive is one line on stderr, ``download_kitti.py: error: NAME: what went wrong``;
the run stops there unless ``--keep-going``. Exit status 0 every archive in place, 2 an
archive failed or a usage error, 130 interrupted (the .part files stay for the next run).
"""

from __future__ import annotations

import argparse
import hashlib
import http.client
import os
import re
import shutil
import sys
import tempfile
import time
import urllib.error
import urllib.request
import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

PROG = "download_kitti.py"
BASE_URL = "https://s3.eu-central-1.amazonaws.com/avg-kitti/raw_data"
CALIB_FILES = ("calib_cam_to_cam.txt", "calib_imu_to_velo.txt", "calib_velo_to_cam.txt")
FOLDER_RE = re.compile(r"^(?P<date>\d{4}_\d{2}_\d{2})/(?P<drive>(?P=date)_drive_\d{4})_sync$")
CHUNK = 1 << 20
RETRY_HTTP = {408, 429, 500, 502, 503, 504}

DISK_NOTE = """\
disk space (ESTIMATES, not measured: no full download was made with this script):
  --split eigen_zhou --split eigen needs 60 drive archives and 5 calibration ones (eigen_full
  adds 2011_09_26_drive_0060: the 61 drives of kitti_archives_to_download.txt). They are
  large: about 175 GB of zips is the figure commonly quoted for those 61 (monodepth2's README;
  KITTI's raw-data page gives each drive's size). Unpacked they take about as much again
  (PNGs do not compress), so plan for ~350 GB while zips and folders coexist; with
  --delete-archives the peak is the unpacked total plus the largest zip. --jpeg --delete-png
  shrinks the colour images: measured on 40 frames of one 2011_09_26 drive, a 1242x375 PNG is
  0.90 MB and its quality-92 JPEG 0.19 MB (the grey images, LiDAR scans and oxts stay).
  --dry-run --sizes asks the server for every archive's real size (HTTP HEAD).

exit status: 0 every archive in place, 2 an archive failed or a usage error, 130 interrupted.
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


class ArchiveError(Exception):
    """An archive could not be fetched, verified or unpacked (the message says how)."""


class _Retryable(Exception):
    """A network failure worth another try (connection lost, timeout, HTTP 5xx)."""


@dataclass(frozen=True)
class Archive:
    """One KITTI raw archive: a date's calibration or a drive's synced+rectified data.

    Attributes:
        date: The recording date, e.g. ``2011_09_26``.
        drive: The drive folder, e.g. ``2011_09_26_drive_0001_sync``; None for calibration.
    """

    date: str
    drive: str | None = None

    @property
    def name(self) -> str:
        """The archive's file name."""
        return f"{self.drive}.zip" if self.drive else f"{self.date}_calib.zip"

    @property
    def url_path(self) -> str:
        """The path under the base URL."""
        if self.drive is None:
            return self.name
        return f"{self.drive.removesuffix('_sync')}/{self.name}"

    @property
    def prefix(self) -> str:
        """The folder every member of the archive lies in."""
        return f"{self.date}/{self.drive}/" if self.drive else f"{self.date}/"

    def installed(self, out: Path) -> bool:
        """Whether its contents are already in place under the KITTI raw root ``out``."""
        if self.drive:
            return (out / self.date / self.drive).is_dir()
        return all((out / self.date / name).is_file() for name in CALIB_FILES)


def archives_for(split_files: Sequence[Path]) -> list[Archive]:
    """The archives the split files need: each date's calibration, then its drives, sorted.

    Args:
        split_files: KITTI raw split lists (``DATE/DATE_drive_NNNN_sync FRAME [SIDE]`` lines).

    Returns:
        The archives in download order.

    Raises:
        monopp.data.splits.SplitError: A file is missing or a line is malformed (it names
            the file and line).
    """
    from monopp.data.splits import SplitError, parse_kitti_split

    drives: dict[str, set[str]] = {}
    for path in split_files:
        for item in parse_kitti_split(path):
            match = FOLDER_RE.match(item.folder)
            if match is None:
                raise SplitError(
                    f"{item.line.where}: {item.folder!r} is not a KITTI raw drive folder "
                    f"DATE/DATE_drive_NNNN_sync (line: {item.line.text!r})"
                )
            drives.setdefault(match["date"], set()).add(f"{match['drive']}_sync")
    archives = []
    for date in sorted(drives):
        archives.append(Archive(date))
        archives += [Archive(date, drive) for drive in sorted(drives[date])]
    return archives


def read_checksums(path: Path) -> dict[str, str]:
    """``md5  name`` lines (md5sum's format; ``#`` comments and blank lines skipped).

    Args:
        path: The checksum file.

    Returns:
        Lower-case md5 by archive file name (the name's last path component).

    Raises:
        ValueError: A malformed line (the message names file and line).
    """
    sums = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        fields = text.split(None, 1)
        if len(fields) != 2 or not re.fullmatch(r"[0-9a-fA-F]{32}", fields[0]):
            raise ValueError(f"{path}:{number}: expected 'MD5  NAME', got {text!r}")
        sums[Path(fields[1].strip().lstrip("*")).name] = fields[0].lower()
    return sums


def _gb(size: int) -> str:
    return f"{size / 1e9:.2f} GB" if size >= 1e8 else f"{size / 1e6:.1f} MB"


def _note(message: str) -> None:
    print(f"{PROG}: note: {message}", file=sys.stderr)


def _total_from_range(header: str | None) -> tuple[int | None, int | None]:
    """(first byte, total size) of a ``Content-Range: bytes A-B/TOTAL`` (or ``*/TOTAL``)."""
    match = re.fullmatch(r"bytes\s+(?:(\d+)-\d+|\*)/(\d+|\*)", (header or "").strip())
    if match is None:
        return None, None
    first = int(match[1]) if match[1] is not None else None
    total = int(match[2]) if match[2] != "*" else None
    return first, total


def _check_space(folder: Path, needed: int, what: str) -> None:
    free = shutil.disk_usage(folder).free
    if needed > free:
        raise ArchiveError(f"not enough disk space to {what}: needs {_gb(needed)}, "
                           f"{_gb(free)} free in {folder}")


def _fetch_once(url: str, part: Path, name: str, timeout: float, progress: bool) -> None:
    """One HTTP request, appended to (or restarting) ``part``; raises on failure."""
    offset = part.stat().st_size if part.is_file() else 0
    headers = {"User-Agent": "monopp-download_kitti"}
    if offset:
        headers["Range"] = f"bytes={offset}-"
    try:
        response = urllib.request.urlopen(
            urllib.request.Request(url, headers=headers), timeout=timeout
        )
    except urllib.error.HTTPError as error:
        first, total = _total_from_range(error.headers.get("Content-Range"))
        error.close()
        if error.code == 416 and offset:
            if total == offset:
                return  # the part file already holds the whole archive
            _note(f"{name}: the server refused to resume at byte {offset}; restarting")
            part.unlink()
            return _fetch_once(url, part, name, timeout, progress)
        if error.code in RETRY_HTTP:
            raise _Retryable(f"HTTP {error.code} {error.reason}") from error
        raise ArchiveError(f"HTTP {error.code} {error.reason} from {url}") from error
    except (urllib.error.URLError, OSError) as error:
        reason = getattr(error, "reason", error)
        raise _Retryable(f"cannot reach {url}: {reason}") from error
    with response:
        length = response.headers.get("Content-Length")
        length = int(length) if length and length.isdigit() else None
        if response.status == 206:
            first, total = _total_from_range(response.headers.get("Content-Range"))
            if first is None:
                first, total = offset, (offset + length if length is not None else None)
            if first != offset:
                response.close()
                _note(f"{name}: the server resumed at byte {first}, not {offset}; restarting")
                part.unlink()
                return _fetch_once(url, part, name, timeout, progress)
            mode = "ab"
        elif response.status == 200:
            if offset:
                _note(f"{name}: the server ignored the Range request; restarting from byte 0")
            offset, total, mode = 0, length, "wb"
        else:
            raise ArchiveError(f"unexpected HTTP status {response.status} from {url}")
        if total is not None:
            _check_space(part.parent, total - offset, "download it")
        done = offset
        bar = tqdm(total=total, initial=offset, desc=name, unit="B", unit_scale=True,
                   unit_divisor=1024, disable=not progress, leave=False, file=sys.stderr)
        with open(part, mode) as f, bar:
            while True:
                try:
                    chunk = response.read(CHUNK)
                except (http.client.HTTPException, OSError) as error:
                    raise _Retryable(f"connection lost after {done} bytes ({error})") from error
                if not chunk:
                    break
                f.write(chunk)
                done += len(chunk)
                bar.update(len(chunk))
    size = part.stat().st_size
    if total is None:
        _note(f"{name}: the server sent no Content-Length; size not checked")
    elif size < total:
        raise _Retryable(f"connection closed after {size} of {total} bytes")
    elif size > total:
        part.unlink()
        raise ArchiveError(
            f"size mismatch: {size} bytes downloaded, Content-Length says {total}; "
            f"the download was deleted"
        )


def download(
    url: str, target: Path, timeout: float, retries: int, retry_wait: float, progress: bool
) -> None:
    """Fetch ``url`` to ``target`` through ``target.part``, resuming, with retries.

    Args:
        url: The archive's URL.
        target: The finished archive's path (written only once the size checks out).
        timeout: Socket timeout in seconds.
        retries: Further tries after a lost connection, a timeout or an HTTP 5xx.
        retry_wait: Seconds between tries.
        progress: Whether to show a tqdm bar.

    Raises:
        ArchiveError: The download failed for good (the .part file stays when it holds a
            correct beginning, for the next run to resume).
    """
    part = target.with_name(target.name + ".part")
    for attempt in range(retries + 1):
        try:
            _fetch_once(url, part, target.name, timeout, progress)
            break
        except _Retryable as error:
            if attempt == retries:
                kept = " (the .part file is kept: rerun to resume)" if part.is_file() else ""
                tries = f"{retries} {'retry' if retries == 1 else 'retries'}"
                raise ArchiveError(f"download failed: {error}, after {tries}{kept}") from error
            _note(f"{target.name}: {error}; retry {attempt + 1} of {retries}")
            time.sleep(retry_wait)
    os.replace(part, target)


def _md5(path: Path) -> str:
    digest = hashlib.md5()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(CHUNK), b""):
            digest.update(block)
    return digest.hexdigest()


def verify(path: Path, archive: Archive, md5: str | None) -> None:
    """Check a finished archive: md5 (when given), every member's CRC, the KITTI layout.

    Args:
        path: The downloaded zip.
        archive: What it should hold.
        md5: The expected md5, or None.

    Raises:
        ArchiveError: Naming the first problem.
    """
    if md5 is not None:
        got = _md5(path)
        if got != md5:
            raise ArchiveError(f"md5 mismatch: expected {md5} (--checksums), got {got}")
    try:
        with zipfile.ZipFile(path) as archive_zip:
            bad = archive_zip.testzip()
            names = archive_zip.namelist()
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as error:
        raise ArchiveError(f"not a readable zip archive ({error})") from error
    if bad is not None:
        raise ArchiveError(f"corrupt zip: CRC check failed for member {bad}")
    for name in names:
        unsafe = name.startswith("/") or "\\" in name or ".." in Path(name).parts
        parent_dir = name.endswith("/") and archive.prefix.startswith(name)  # "2011_09_26/"
        if unsafe or not (name.startswith(archive.prefix) or parent_dir):
            raise ArchiveError(f"unexpected member {name!r}: not under {archive.prefix}")
    if archive.drive is None:
        missing = [n for n in CALIB_FILES if archive.prefix + n not in names]
        if missing:
            raise ArchiveError(f"no {archive.prefix}{missing[0]} in the archive")
    elif not any(n.startswith(f"{archive.prefix}image_02/data/") for n in names):
        raise ArchiveError(f"no {archive.prefix}image_02/data/ in the archive")


def install(path: Path, archive: Archive, out: Path, progress: bool) -> None:
    """Unpack a verified archive into a temporary folder in ``out``, then move it into place.

    Args:
        path: The zip.
        archive: What it holds.
        out: The KITTI raw root.
        progress: Whether to show a tqdm bar.

    Raises:
        ArchiveError: Unpacking failed (nothing was moved into ``out``).
    """
    tmp = Path(tempfile.mkdtemp(dir=out, prefix=f".unzip-{archive.name}-"))
    try:
        with zipfile.ZipFile(path) as archive_zip:
            members = archive_zip.infolist()
            _check_space(out, sum(m.file_size for m in members), "unpack it")
            for member in tqdm(members, desc=f"unzip {archive.name}", unit="file",
                               disable=not progress, leave=False, file=sys.stderr):
                archive_zip.extract(member, tmp)
        (out / archive.date).mkdir(parents=True, exist_ok=True)
        if archive.drive is None:
            for name in CALIB_FILES:
                os.replace(tmp / archive.date / name, out / archive.date / name)
        else:
            os.replace(tmp / archive.date / archive.drive, out / archive.date / archive.drive)
    except (OSError, zipfile.BadZipFile, zlib.error, EOFError) as error:
        raise ArchiveError(f"unpacking failed ({error}); nothing was moved into {out}") from error
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def png_to_jpg(out: Path, quality: int, workers: int, delete_png: bool) -> int:
    """Run scripts/kitti_png_to_jpg.py's conversion over the KITTI raw root; its exit status."""
    here = str(Path(__file__).resolve().parent)
    if here not in sys.path:  # a plain import, so that its worker processes find it too
        sys.path.insert(0, here)
    import kitti_png_to_jpg

    argv = ["--data-path", str(out), "--quality", str(quality), "--workers", str(workers)]
    return kitti_png_to_jpg.main(argv + (["--delete-png"] if delete_png else []))


def _head_size(url: str, timeout: float) -> int | None:
    request = urllib.request.Request(url, method="HEAD",
                                     headers={"User-Agent": "monopp-download_kitti"})
    try:
        with urllib.request.urlopen(request, timeout=timeout) as response:
            length = response.headers.get("Content-Length")
    except (urllib.error.URLError, OSError):
        return None
    return int(length) if length and length.isdigit() else None


def _split_files(args: argparse.Namespace) -> list[Path]:
    files = [Path(f) for f in args.files or []]
    for name in args.split or []:
        folder = Path(args.splits_dir) / name
        found = sorted(folder.glob("*_files.txt"))
        if not found:
            raise ValueError(
                f"--split {name}: no *_files.txt in {folder} "
                f"(fetch the lists with scripts/download_splits.py)"
            )
        files += found
    return files


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    parser = _Parser(
        prog=PROG,
        description="Download the KITTI raw archives (drives + calibration) that split lists "
        "need, resumably, verified, unpacked into the KITTI raw layout.",
        epilog=DISK_NOTE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    src = parser.add_argument_group("which archives")
    src.add_argument("--split", action="append", metavar="NAME",
                     help="a split folder under --splits-dir; every *_files.txt in it is read "
                     "(repeat: --split eigen_zhou --split eigen)")
    src.add_argument("--splits-dir", default="splits", metavar="DIR",
                     help="folder of the split folders (default: splits)")
    src.add_argument("--files", nargs="+", metavar="FILE", help="split files to read directly")
    parser.add_argument("--out", default="data/kitti", metavar="DIR",
                        help="KITTI raw root to unpack into (default: data/kitti)")
    parser.add_argument("--archive-dir", metavar="DIR",
                        help="where the zips (and .part files) go (default: OUT/archives)")
    parser.add_argument("--base-url", default=BASE_URL,
                        help=f"where the archives are served (default: {BASE_URL})")
    parser.add_argument("--dry-run", action="store_true",
                        help="list the archives and their state; download nothing")
    parser.add_argument("--sizes", action="store_true",
                        help="with --dry-run: ask the server (HTTP HEAD) for each size")
    parser.add_argument("--checksums", metavar="FILE",
                        help="'MD5  NAME' lines; archives listed there are md5-checked")
    parser.add_argument("--keep-going", action="store_true",
                        help="after a failed archive go on with the others (default: stop)")
    parser.add_argument("--delete-archives", action="store_true",
                        help="delete each zip once it is unpacked")
    parser.add_argument("--jpeg", action="store_true",
                        help="convert each unpacked drive's image_02/03 PNGs to JPEG q92 4:2:0 "
                        "(scripts/kitti_png_to_jpg.py; train with data.image_ext=jpg)")
    parser.add_argument("--jpeg-quality", type=int, default=92, help="JPEG quality (default 92)")
    parser.add_argument("--delete-png", action="store_true",
                        help="with --jpeg: delete each PNG once its JPEG exists")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="processes for --jpeg (default: all cores)")
    parser.add_argument("--timeout", type=float, default=60.0, help="socket timeout, seconds")
    parser.add_argument("--retries", type=int, default=5,
                        help="tries after a lost connection or HTTP 5xx, per archive (default 5)")
    parser.add_argument("--retry-wait", type=float, default=10.0,
                        help="seconds between tries (default 10)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    return parser


def _state(archive: Archive, out: Path, archive_dir: Path) -> str:
    if archive.installed(out):
        return "in place"
    target = archive_dir / archive.name
    if target.is_file():
        return "downloaded, not unpacked"
    part = target.with_name(target.name + ".part")
    if part.is_file():
        return f"partial ({part.stat().st_size} bytes), will resume"
    return "to download"


def main(argv: Sequence[str] | None = None) -> int:
    """Download, verify and unpack the archives; returns the exit status."""
    args = build_parser().parse_args(argv)

    def usage(message: str) -> int:
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return 2

    if not args.split and not args.files:
        return usage("give --split NAME (repeatable) and/or --files FILE...")
    if args.sizes and not args.dry_run:
        return usage("--sizes goes with --dry-run")
    if args.delete_png and not args.jpeg:
        return usage("--delete-png goes with --jpeg")
    if not 1 <= args.jpeg_quality <= 100:
        return usage(f"--jpeg-quality {args.jpeg_quality} is not in 1..100")
    if args.retries < 0 or args.retry_wait < 0 or args.timeout <= 0:
        return usage("--retries and --retry-wait must be >= 0, --timeout > 0")
    from monopp.data.splits import SplitError

    try:
        archives = archives_for(_split_files(args))
        checksums = read_checksums(Path(args.checksums)) if args.checksums else {}
    except (SplitError, ValueError, OSError) as error:
        return usage(str(error))
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return usage(f"--out {out} is not a folder")
    archive_dir = Path(args.archive_dir) if args.archive_dir else out / "archives"
    base = args.base_url.rstrip("/")
    drives = sum(a.drive is not None for a in archives)
    summary = f"{len(archives)} archives ({len(archives) - drives} calibration, {drives} drives)"

    if args.dry_run:
        total, known = 0, 0
        for archive in archives:
            url = f"{base}/{archive.url_path}"
            size = ""
            if args.sizes:
                length = _head_size(url, args.timeout)
                size = f"  {_gb(length)}" if length is not None else "  size unknown"
                total, known = total + (length or 0), known + (length is not None)
            print(f"{url}  [{_state(archive, out, archive_dir)}]{size}")
        todo = sum(not a.installed(out) for a in archives)
        print(f"{summary}; {todo} not yet in {out}; dry run: nothing downloaded")
        if args.sizes:
            print(f"total size of the {known} archives the server reported: {_gb(total)} "
                  f"({total} bytes)")
        return 0

    out.mkdir(parents=True, exist_ok=True)
    archive_dir.mkdir(parents=True, exist_ok=True)
    failed: list[str] = []
    counts = {"unpacked": 0, "in place": 0}
    try:
        for archive in archives:
            if archive.installed(out):
                counts["in place"] += 1
                print(f"ok      {archive.name} (already in {out})")
                continue
            target = archive_dir / archive.name
            try:
                if not target.is_file():
                    download(f"{base}/{archive.url_path}", target, args.timeout, args.retries,
                             args.retry_wait, not args.quiet)
                try:
                    verify(target, archive, checksums.get(archive.name))
                except ArchiveError as error:
                    target.unlink(missing_ok=True)
                    raise ArchiveError(f"{error}; the download was deleted") from error
                install(target, archive, out, not args.quiet)
                if archive.drive and args.jpeg and png_to_jpg(
                    out, args.jpeg_quality, max(1, args.workers), args.delete_png
                ):
                    raise ArchiveError("PNG -> JPEG conversion failed (see above); the drive "
                                       "is in place, rerun to convert the rest")
            except ArchiveError as error:
                failed.append(archive.name)
                stop = "" if args.keep_going else "; stopping (--keep-going goes on)"
                print(f"{PROG}: error: {archive.name}: {error}{stop}", file=sys.stderr)
                if not args.keep_going:
                    break
                continue
            if args.delete_archives:
                target.unlink(missing_ok=True)
            counts["unpacked"] += 1
            md5 = " md5 ok," if archive.name in checksums else ""
            print(f"ok      {archive.name} (verified,{md5} unpacked into {out})")
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    untried = len(archives) - counts["unpacked"] - counts["in place"] - len(failed)
    print(f"{summary}: {counts['unpacked']} unpacked, {counts['in place']} already in place, "
          f"{len(failed)} failed" + (f" ({', '.join(failed)})" if failed else "")
          + (f", {untried} not tried (stopped at the failure)" if untried else ""))
    return 2 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
