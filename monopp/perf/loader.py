"""Throughput of the KITTI-layout training loader (samples per second).

:func:`fake_kitti` lays the 40 real KITTI frames of the shared sample folder
(``kitti_raw_2011_09_26_image02_seq40``, 1242x375 PNGs, with the 2011_09_26 calibration) out
as a KITTI raw tree of symlinks; :func:`synthetic_kitti` renders a KITTI raw tree of the
synthetic world instead, for a checkout without the shared folder. :func:`loader_throughput`
runs the training loader (shuffled, augmentation on, sources -1 and +1) over it and times
the batches after the first one (worker start-up excluded). ``scripts/benchmark_loader.py``
and ``python -m monopp.benchmark`` both use these.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from monopp.batch import IMAGE_FIELDS
from monopp.config import DataConfig
from monopp.data.loader import build_loader

__all__ = ["DRIVE", "fake_kitti", "loader_throughput", "synthetic_kitti"]

DRIVE = "2011_09_26/2011_09_26_drive_0001_sync"


def fake_kitti(root: Path, shared: Path, repeats: int = 20) -> Path:
    """A KITTI raw folder of the 40 shared frames (symlinked) and a split file; the split.

    The split lists frames 1..38 ``repeats`` times over, so that an epoch is long enough for
    the workers' prefetching to reach a steady state (short epochs measure start-up).

    Raises:
        FileNotFoundError: The shared frames or calibration are missing.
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


def synthetic_kitti(
    root: Path, width: int = 1242, height: int = 375, frames: int = 8, repeats: int = 40
) -> Path:
    """A KITTI raw folder of one rendered synthetic sequence and a split file; the split.

    Frames are PNGs at KITTI's raw size by default, so the loader decodes and resizes as
    much as on KITTI (about half a second per rendered frame on a small CPU: keep ``frames``
    small; the split lists frames 1..frames-2 ``repeats`` times over).
    """
    import cv2
    import numpy as np

    from monopp.data.synthetic import kitti_calib_text, make_scene

    scene = make_scene(width=width, height=height, num_frames=frames, seed=0)
    data = root / DRIVE / "image_02" / "data"
    data.mkdir(parents=True)
    for k, image in enumerate(scene.images):
        rgb = np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)
        cv2.imwrite(str(data / f"{k:010d}.png"), np.ascontiguousarray(rgb[..., ::-1]))
    cam_to_cam, velo_to_cam, _ = kitti_calib_text(scene.K, width, height)
    (root / "2011_09_26" / "calib_cam_to_cam.txt").write_text(cam_to_cam)
    (root / "2011_09_26" / "calib_velo_to_cam.txt").write_text(velo_to_cam)
    split = root / "train_files.txt"
    split.write_text("".join(f"{DRIVE} {i} l\n" for i in range(1, frames - 1)) * repeats)
    return split


def _image_bytes(batch) -> int:
    total = 0
    for name in IMAGE_FIELDS:
        x = getattr(batch, name)
        for t in x.values() if isinstance(x, dict) else [x]:
            total += t.numel() * t.element_size()
    return total


def loader_throughput(
    root: str | Path,
    split: str | Path,
    workers: int = 2,
    batch_size: int = 12,
    batches: int = 40,
    height: int = 192,
    width: int = 640,
    image_ext: str = "png",
    uint8_images: bool = False,
    pin_memory: bool = False,
) -> dict[str, Any]:
    """Samples per second of the training loader over a KITTI raw folder.

    With ``uint8_images`` the batches travel as uint8 (as the trainer sends them) and the
    timing includes turning them back into float32 in the main process.

    Args:
        root: The KITTI raw root (``data.data_path``).
        split: A split file of its lines.
        workers: DataLoader worker processes.
        batch_size: Samples per batch.
        batches: Batches timed (after one untimed batch).
        height: Training height.
        width: Training width.
        image_ext: "png" or "jpg".
        uint8_images: Images as uint8 through the loader (:func:`monopp.batch.collate_uint8`).
        pin_memory: Pin the batches (what a CUDA run does).

    Returns:
        {"samples_per_s", "images_per_s", "frames_per_sample", "workers", "batch_size",
        "batches", "height", "width", "image_ext", "uint8_images", "pin_memory",
        "batch_bytes"} (``batch_bytes``: the image bytes of one batch as it crosses from the
        workers).

    Raises:
        ValueError: The split holds fewer samples than one batch.
    """
    cfg = DataConfig(
        data_path=str(root), height=height, width=width, image_ext=image_ext, num_workers=workers
    )
    loader = build_loader(
        cfg,
        Path(split),
        mode="train",
        batch_size=batch_size,
        drop_last=True,
        uint8_images=uint8_images,
        pin_memory=pin_memory,
    )
    if len(loader) == 0:
        raise ValueError("fewer samples than one batch")
    frames = 1 + len(cfg.source_frames)
    iterator, seen, start, batch_bytes = iter(loader), 0, None, 0
    while seen < batches:
        try:
            batch = next(iterator)
        except StopIteration:
            iterator = iter(loader)
            continue
        if start is None:
            start = time.perf_counter()  # after the first batch: the workers are up
            batch_bytes = _image_bytes(batch)
        else:
            batch = batch.images_as_float()
            seen += 1
            if tuple(batch.target.shape[-2:]) != (height, width):
                raise RuntimeError(f"loader gave {tuple(batch.target.shape)}, not {height}x{width}")
    elapsed = time.perf_counter() - start
    samples = seen * batch_size
    return {
        "samples_per_s": samples / elapsed,
        "images_per_s": frames * samples / elapsed,
        "frames_per_sample": frames,
        "workers": workers,
        "batch_size": batch_size,
        "batches": batches,
        "height": height,
        "width": width,
        "image_ext": image_ext,
        "uint8_images": uint8_images,
        "pin_memory": pin_memory,
        "batch_bytes": batch_bytes,
    }
