"""Data doctor: ``python -m monopp.data.check --config FILE [--split S] [--mode M] [a.b=v ...]``.

Checks a split against the disk with the same dataset code that training uses: every split
line parses; every target and every temporal neighbour exists; image headers are readable;
the frames of a sample share one size; with ``--decode`` every image is fully decoded (finds
truncated files). Prints a summary (sizes, extensions, counts) and the first problems, each
naming the file and the split line. Exit status: 0 all good, 1 problems found, 2 usage error
(bad config, split file not found).
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from monopp.utils.cli import OneLineParser

PROG = "monopp.data.check"
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")



def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``monopp.data.check``.

    Returns:
        The parser.
    """
    parser = OneLineParser(
        prog=PROG,
        description="Check a split against the files on disk.",
        epilog="example: python -m monopp.data.check --config configs/kitti_monopp.yaml "
        "--mode val data.data_path=/data/kitti",
    )
    parser.add_argument(
        "--config",
        action="append",
        default=[],
        metavar="FILE",
        help="yaml config file; repeat to merge several",
    )
    parser.add_argument("--split", help="split name or split file (default: data.split)")
    parser.add_argument(
        "--mode",
        default="train",
        choices=("train", "val", "test"),
        help="which file of the split and which frames (default: train)",
    )
    parser.add_argument(
        "--decode",
        action="store_true",
        help="fully decode every image (slow; finds truncated files)",
    )
    parser.add_argument(
        "--show", type=int, default=20, metavar="N", help="print at most N problems (default: 20)"
    )
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides")
    return parser


def check_dataset(dataset, decode: bool = False, progress: bool = True) -> dict:
    """Check every item of a dataset that has ``required_files``.

    Args:
        dataset: A monopp dataset.
        decode: Fully decode the images.
        progress: Show a progress bar.

    Returns:
        {"items", "ok" (lines without problems), "counts" (problem kind -> number of distinct
        files), "problems" (one message per broken file, naming the first line that needs it),
        "sizes" (distinct images per "WxH"), "extensions" (distinct images per extension)}.
    """
    from tqdm import tqdm

    from monopp.data.images import DataError, image_size, load_rgb

    sizes: dict[Path, tuple[int, int] | str] = {}
    counts: Counter = Counter()
    size_hist: Counter = Counter()
    ext_hist: Counter = Counter()
    problems: list[str] = []
    ok = 0

    def size_of(path: Path, where: str) -> tuple[int, int] | str:
        if path not in sizes:
            try:
                sizes[path] = image_size(path, where)
                if decode:
                    load_rgb(path, where)
            except DataError as error:
                sizes[path] = str(error)
        return sizes[path]

    reported: set[Path] = set()

    def report(kind: str, path: Path, message: str) -> None:
        if path not in reported:  # each broken file once, with the first line needing it
            reported.add(path)
            counts[kind] += 1
            problems.append(message)

    for index in tqdm(range(len(dataset)), desc="checking", unit="line", disable=not progress):
        item = dataset.items[index]
        where = f"{item.line.where} {item.line.text!r}"
        bad = False
        sample_sizes = set()
        for role, path in dataset.required_files(index):
            path = Path(path)
            if not path.is_file():
                kind = (
                    "missing target"
                    if role == "target"
                    else ("missing neighbour" if role.startswith("source") else f"missing {role}")
                )
                note = ""
                if path.suffix.lower() in (".png", ".jpg"):
                    other = path.with_suffix(".jpg" if path.suffix.lower() == ".png" else ".png")
                    if other.is_file():
                        note = f" ({other.suffix} exists: wrong data.image_ext?)"
                report(kind, path, f"{kind}: {path}{note} (needed by {where})")
                bad = True
                continue
            if path.suffix.lower() not in _IMAGE_SUFFIXES:
                continue
            size = size_of(path, where)
            if isinstance(size, str):
                report("unreadable image", path, size)
                bad = True
                continue
            if path not in reported:
                reported.add(path)
                ext_hist[path.suffix.lower()] += 1
                size_hist[f"{size[0]}x{size[1]}"] += 1
            sample_sizes.add(size)
        if len(sample_sizes) > 1:
            counts["size mismatch"] += 1
            problems.append(f"frames of different sizes {sorted(sample_sizes)} ({where})")
            bad = True
        ok += not bad
    return {
        "items": len(dataset),
        "ok": ok,
        "counts": counts,
        "problems": problems,
        "sizes": size_hist,
        "extensions": ext_hist,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Run the data doctor.

    Args:
        argv: The arguments without the program name; None = ``sys.argv[1:]``.

    Returns:
        0 when every line is fine, 1 when problems were found, 2 for usage errors.
    """
    args = build_parser().parse_args(argv)
    from monopp.config import ConfigError, load_config
    from monopp.data.images import DataError
    from monopp.data.loader import build_dataset
    from monopp.data.splits import SplitError

    def fail(message: str, status: int) -> int:
        for line in message.splitlines():
            print(f"{PROG}: error: {line}", file=sys.stderr)
        return status

    try:
        cfg = load_config(args.config, args.overrides)
    except ConfigError as error:
        return fail(str(error), 2)
    data = cfg.data
    if not Path(data.data_path).is_dir():
        return fail(f"data.data_path {data.data_path} is not a folder", 2)
    try:
        dataset = build_dataset(data, args.split, args.mode)
    except SplitError as error:
        text = str(error)
        return fail(text, 2 if "not found" in text else 1)
    except (DataError, ValueError) as error:
        return fail(str(error), 1)

    report = check_dataset(dataset, decode=args.decode)
    print(f"dataset {data.dataset} ({type(dataset).__name__}) at {data.data_path}")
    print(
        f"split {dataset.split_file} ({args.mode}): {report['items']} lines, "
        f"{report['ok']} ok, {report['items'] - report['ok']} with problems"
    )
    if report["sizes"]:
        sizes = ", ".join(f"{k} x{v}" for k, v in report["sizes"].most_common())
        print(f"image sizes: {sizes}")
    if report["extensions"]:
        print("extensions: " + ", ".join(f"{k} x{v}" for k, v in report["extensions"].items()))
    for kind, n in sorted(report["counts"].items()):
        print(f"{kind}: {n}")
    shown = report["problems"][: max(args.show, 0)]
    for problem in shown:
        print(f"  {problem}")
    if len(report["problems"]) > len(shown):
        print(f"  ... and {len(report['problems']) - len(shown)} more")
    return 0 if report["ok"] == report["items"] else 1


if __name__ == "__main__":
    sys.exit(main())
