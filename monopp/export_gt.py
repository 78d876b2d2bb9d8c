"""Export evaluation ground truth: ``python -m monopp.export_gt --data-path DIR --split NAME``.

* ``eigen``: Velodyne scans projected into camera 2 (LiDAR-x depth), PROTOCOL.md C.1-C.2.
* ``eigen_benchmark``: the annotated 16-bit depth maps, C.3.
* ``cityscapes``: depth = fx * baseline / disparity from the Cityscapes disparity PNGs and
  camera jsons, E.4; written as ``{i:03d}_depth.npy`` files (line i of the split).

KITTI output: ``gt_depths.npz`` with key ``data`` (object array, C.4), by default
``<splits-dir>/<split>/gt_depths.npz``. Usage errors exit with status 2, missing data with 1,
each with a one-line message naming the path.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from monopp.utils.cli import OneLineParser

PROG = "monopp.export_gt"
SPLITS = ("eigen", "eigen_benchmark", "cityscapes")


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``monopp.export_gt``.

    Returns:
        The parser.
    """
    parser = OneLineParser(
        prog=PROG,
        description="Export the ground-truth depth of a test split.",
        epilog="example: python -m monopp.export_gt --data-path data/kitti --split eigen",
    )
    parser.add_argument(
        "--data-path",
        required=True,
        metavar="DIR",
        help="KITTI raw root (date folders) or Cityscapes root",
    )
    parser.add_argument("--split", required=True, choices=SPLITS, help="which test split")
    parser.add_argument(
        "--split-file",
        metavar="FILE",
        help="the split's test file (default: SPLITS_DIR/SPLIT/test_files.txt)",
    )
    parser.add_argument(
        "--splits-dir",
        default="splits",
        metavar="DIR",
        help="folder of the split folders (default: splits)",
    )
    parser.add_argument(
        "--output",
        metavar="PATH",
        help="KITTI: the .npz to write (default: beside the split file); "
        "cityscapes: the folder of .npy files (default: gt_depths beside it)",
    )
    return parser


def _export_cityscapes(data_path: Path, split_file: Path, output: Path) -> int:
    import numpy as np
    from tqdm import tqdm

    from monopp.data.cityscapes import (
        depth_from_disparity,
        find_camera_json,
        read_cityscapes_camera,
    )
    from monopp.data.images import DataError
    from monopp.data.splits import parse_cityscapes_split

    items = parse_cityscapes_split(split_file)
    output.mkdir(parents=True, exist_ok=True)
    for i, item in enumerate(tqdm(items, desc="cityscapes GT", unit="frame")):
        name = f"{item.stem}_disparity.png"
        candidates = [
            data_path / base / "test" / item.city / name
            for base in ("disparity", "disparity_trainvaltest/disparity")
        ]
        disparity = next((c for c in candidates if c.is_file()), candidates[0])
        camera = find_camera_json(
            data_path, item.city, item.stem, splits=("test",), same_sequence=False
        )
        if camera is None:
            raise DataError(
                f"missing camera json of {item.stem} under {data_path} "
                f"(needed by {item.line.where})"
            )
        if not disparity.is_file():
            raise DataError(f"missing disparity file {disparity} (needed by {item.line.where})")
        cam = read_cityscapes_camera(camera)
        depth = depth_from_disparity(disparity, cam["fx"], cam["baseline"])
        np.save(output / f"{i:03d}_depth.npy", depth)
    print(f"wrote {len(items)} depth maps to {output}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line.

    Args:
        argv: The arguments without the program name; None = ``sys.argv[1:]``.

    Returns:
        The exit status: 0 done, 1 missing or broken data, 2 usage error.
    """
    args = build_parser().parse_args(argv)

    def fail(message: str, status: int) -> int:
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return status

    data_path = Path(args.data_path)
    if not data_path.is_dir():
        return fail(f"--data-path {data_path} is not a folder", 2)
    split_file = Path(args.split_file or Path(args.splits_dir) / args.split / "test_files.txt")
    if not split_file.is_file():
        return fail(
            f"split file {split_file} not found (download the lists with "
            f"scripts/download_splits.py)",
            2,
        )

    from monopp.data.images import DataError
    from monopp.data.splits import SplitError

    try:
        if args.split == "cityscapes":
            output = Path(args.output) if args.output else split_file.parent / "gt_depths"
            if output.exists() and not output.is_dir():
                return fail(f"--output {output} must be a folder for cityscapes", 2)
            return _export_cityscapes(data_path, split_file, output)

        from monopp.evaluation.kitti_gt import export_kitti_gt, save_gt_npz

        output = Path(args.output) if args.output else split_file.parent / "gt_depths.npz"
        if output.is_dir():
            return fail(f"--output {output} is a folder; give the .npz file to write", 2)
        maps = export_kitti_gt(data_path, split_file, args.split, progress=True)
        save_gt_npz(output, maps)
    except SplitError as error:
        return fail(str(error), 2)
    except DataError as error:
        return fail(str(error), 1)
    valid = sum(int((m > 0).sum()) for m in maps)
    print(f"wrote {len(maps)} depth maps ({valid} valid pixels) to {output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
