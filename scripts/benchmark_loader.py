"""Throughput of the KITTI-layout loader (images per second), for the benchmark table.

With no ``--data-path`` it builds a KITTI raw folder in a temporary directory from the 40 real
frames of ``../shared/data/kitti_raw_2011_09_26_image02_seq40`` (symlinks, plus the 2011_09_26
calibration) and a split of frames 1..38 (listed 20 times over, 760 lines), then runs the
training loader (shuffled, augmentation on, sources -1 and +1) at 640x192:

    python scripts/benchmark_loader.py --workers 2 --batch-size 12 --batches 40

It prints samples/s and images/s (each sample decodes 3 frames: target and two sources),
measured after the first batch (worker start-up excluded).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import torch

from monopp.config import DataConfig
from monopp.data.loader import build_loader

REPO = Path(__file__).resolve().parents[1]
DRIVE = "2011_09_26/2011_09_26_drive_0001_sync"


def fake_kitti(root: Path, shared: Path, repeats: int = 20) -> Path:
    """A KITTI raw folder of the 40 shared frames (symlinked) and a split file; the split.

    The split lists frames 1..38 ``repeats`` times over, so that an epoch is long enough for
    the workers' prefetching to reach a steady state (short epochs measure start-up).
    """
    frames = shared / "data" / "kitti_raw_2011_09_26_image02_seq40" / "input"
    calib = (
        shared
        / "data"
        / "kitti_2011_09_26_calib"
        / "test_data"
        / "kitti"
        / "2011_09_26_calib"
        / "2011_09_26"
    )
    if not frames.is_dir() or not calib.is_dir():
        raise FileNotFoundError(f"the shared KITTI samples are not under {shared}")
    data = root / DRIVE / "image_02" / "data"
    data.parent.mkdir(parents=True)
    data.symlink_to(frames.resolve(), target_is_directory=True)
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt"):
        (root / "2011_09_26" / name).symlink_to((calib / name).resolve())
    count = len(list(frames.glob("*.png")))
    split = root / "train_files.txt"
    split.write_text("".join(f"{DRIVE} {i} l\n" for i in range(1, count - 1)) * repeats)
    return split


def main(argv=None) -> int:
    """Run the benchmark; returns the exit status."""
    parser = argparse.ArgumentParser(description="KITTI-layout loader throughput.")
    parser.add_argument(
        "--data-path", help="KITTI raw root (default: a folder of the shared seq40 frames)"
    )
    parser.add_argument("--split-file", help="split file (with --data-path)")
    parser.add_argument(
        "--shared",
        default=os.environ.get("MONOPP_SHARED", REPO.parent / "shared"),
        help="the shared folder (default: ../shared or $MONOPP_SHARED)",
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=12)
    parser.add_argument("--batches", type=int, default=40, help="batches timed")
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--image-ext", default="png", choices=("png", "jpg"))
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="monopp_bench_") as tmp:
        if args.data_path:
            if not args.split_file:
                parser.error("--data-path needs --split-file")
            root, split = Path(args.data_path), Path(args.split_file)
        else:
            root = Path(tmp)
            try:
                split = fake_kitti(root, Path(args.shared))
            except FileNotFoundError as error:
                print(f"benchmark_loader.py: error: {error}", file=sys.stderr)
                return 2
        cfg = DataConfig(
            data_path=str(root),
            height=args.height,
            width=args.width,
            image_ext=args.image_ext,
            num_workers=args.workers,
        )
        loader = build_loader(cfg, split, mode="train", batch_size=args.batch_size, drop_last=True)
        per_epoch = len(loader)
        if per_epoch == 0:
            print("benchmark_loader.py: error: fewer samples than one batch", file=sys.stderr)
            return 2
        iterator, seen, start, frames = iter(loader), 0, None, 1 + len(cfg.source_frames)
        while seen < args.batches:
            try:
                batch = next(iterator)
            except StopIteration:
                iterator = iter(loader)
                continue
            if start is None:
                start = time.perf_counter()  # after the first batch: workers are up
            else:
                seen += 1
                assert batch.target.shape[-2:] == (args.height, args.width)
        elapsed = time.perf_counter() - start
        samples = seen * args.batch_size
        print(
            f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"torch {torch.__version__}, {torch.get_num_threads()} intra-op threads"
        )
        print(
            f"loader: KITTI raw {args.image_ext}, {args.width}x{args.height}, "
            f"{args.workers} workers, batch {args.batch_size}, {args.batches} batches timed"
        )
        print(
            f"{samples / elapsed:.1f} samples/s = {frames * samples / elapsed:.1f} images/s "
            f"({frames} frames per sample)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
