"""Throughput of the KITTI-layout loader (images per second), for the benchmark table.

With no ``--data-path`` it builds a KITTI raw folder in a temporary directory from the 40 real
frames of ``../shared/data/kitti_raw_2011_09_26_image02_seq40`` (symlinks, plus the 2011_09_26
calibration) and a split of frames 1..38 (listed 20 times over, 760 lines), then runs the
training loader (shuffled, augmentation on, sources -1 and +1) at 640x192:

    python scripts/benchmark_loader.py --workers 2 --batch-size 12 --batches 40

It prints samples/s and images/s (each sample decodes 3 frames: target and two sources),
measured after the first batch (worker start-up excluded), and the bytes of images one batch
carries, once with the images sent as uint8 (what the trainer does: exact for 8-bit frames,
turned into float32 after the copy to the device, the conversion timed here) and once as
float32 (``--transport`` picks one). The folder and the timing are
:mod:`monopp.perf.loader`'s, which ``python -m monopp.benchmark`` runs too.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
from pathlib import Path

import torch

from monopp.perf.loader import fake_kitti, loader_throughput

REPO = Path(__file__).resolve().parents[1]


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
    parser.add_argument(
        "--transport",
        default="both",
        choices=("uint8", "float32", "both"),
        help="image dtype through the loader: uint8 (what the trainer sends) or float32; "
        "both = one row each, measured one after the other (default)",
    )
    parser.add_argument(
        "--pin-memory", action="store_true", help="pin the batches (what a CUDA run does)"
    )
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
        transports = ("uint8", "float32") if args.transport == "both" else (args.transport,)
        results = {}
        for transport in transports:
            try:
                results[transport] = loader_throughput(
                    root,
                    split,
                    args.workers,
                    args.batch_size,
                    args.batches,
                    args.height,
                    args.width,
                    args.image_ext,
                    uint8_images=transport == "uint8",
                    pin_memory=args.pin_memory,
                )
            except ValueError as error:
                print(f"benchmark_loader.py: error: {error}", file=sys.stderr)
                return 2
        print(
            f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"torch {torch.__version__}, {torch.get_num_threads()} intra-op threads"
        )
        print(
            f"loader: KITTI raw {args.image_ext}, {args.width}x{args.height}, "
            f"{args.workers} workers, batch {args.batch_size}, {args.batches} batches timed"
            + (", pinned" if args.pin_memory else "")
        )
        for transport, result in results.items():
            print(
                f"{transport:>7}: {result['samples_per_s']:.1f} samples/s = "
                f"{result['images_per_s']:.1f} images/s ({result['frames_per_sample']} frames "
                f"per sample), {result['batch_bytes'] / 2**20:.1f} MiB of images a batch"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
