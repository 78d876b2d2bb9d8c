"""One factory for every dataset and its DataLoader, driven by :class:`DataConfig`.

``build_dataset(cfg, split, mode)`` picks the reader from ``cfg.dataset``:

* ``kitti``: :class:`KittiRawDataset` (every mode).
* ``cityscapes``: :class:`CityscapesPreprocessedDataset` for "train" / "val",
  :class:`CityscapesEvalDataset` for "test".
* ``folder``: :class:`FolderDataset` (own frames or videos).
* ``synthetic``: the synthetic world's files through the same readers: the KITTI reader when
  ``data_path`` holds a date folder with ``calib_cam_to_cam.txt`` (or ``synthetic_info.json``
  says ``"layout": "kitti"``), else the Cityscapes readers.

``split`` is a split name (a folder of ``cfg.splits_dir`` holding ``train_files.txt`` /
``val_files.txt`` / ``test_files.txt``) or the path of a split file; None = ``cfg.split``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch
from torch.utils.data import DataLoader, Dataset

from monopp.batch import collate
from monopp.config import Config, DataConfig
from monopp.data.splits import split_path
from monopp.data.transforms import image_dtype
from monopp.geometry.two_view import TwoViewSettings

__all__ = ["build_dataset", "build_loader", "dataset_kind", "two_view_settings"]

MODES = ("train", "val", "test")


def dataset_kind(cfg: DataConfig) -> str:
    """The reader a config uses: "kitti", "cityscapes" or "folder" (synthetic resolved)."""
    if cfg.dataset != "synthetic":
        return cfg.dataset
    root = Path(cfg.data_path)
    info = root / "synthetic_info.json"
    if info.is_file():
        try:
            layout = json.loads(info.read_text()).get("layout")
        except (OSError, ValueError):
            layout = None
        if layout in ("kitti", "cityscapes"):
            return layout
    return "kitti" if any(root.glob("*/calib_cam_to_cam.txt")) else "cityscapes"


def two_view_settings(cfg: Config) -> TwoViewSettings | None:
    """The two-view estimate's settings when something reads it, else None.

    Read by the pose prior (a stage with ``prior`` > 0) and by ``model.road_normal`` "motion"
    (the camera pitch from the estimates' directions of travel; KITTI-layout and folder data
    only: without them "motion" falls back to the pose net's directions).
    """
    prior = any(stage.prior > 0 for _, stage in cfg.schedule.stages)
    motion = cfg.model.road_normal == "motion" and dataset_kind(cfg.data) in ("kitti", "folder")
    if not (prior or motion):
        return None
    return TwoViewSettings(**dataclasses.asdict(cfg.loss.two_view))


def build_dataset(
    cfg: DataConfig,
    split: str | Path | None = None,
    mode: str = "train",
    load_depth: bool | None = None,
    two_view: TwoViewSettings | None = None,
) -> Dataset:
    """The dataset of a config for one mode.

    Args:
        cfg: The data config.
        split: Split name or split file (None = ``cfg.split``).
        mode: "train" (augmented), "val" (no augmentation) or "test" (target only, GT depth).
        load_depth: Read ground-truth depth maps when present (default: mode "test"; KITTI
            layout and the Cityscapes test set).
        two_view: Estimate each sample's two-view source poses (``Sample.pose_prior``) with
            these settings (:func:`two_view_settings` of the config; KITTI layout and folder
            datasets only).

    Returns:
        A map-style dataset of :class:`monopp.batch.Sample`.

    Raises:
        SplitError: The split file is missing or malformed.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    kind = dataset_kind(cfg)
    path = split_path(cfg.splits_dir, cfg.split if split is None else split, mode)
    camera = dict(
        camera_height=cfg.camera_height,
        camera_pitch_deg=cfg.camera_pitch_deg,
        camera_roll_deg=cfg.camera_roll_deg,
    )
    augment = dict(
        flip_prob=cfg.flip_prob,
        color_jitter_prob=cfg.color_jitter_prob,
        brightness=cfg.brightness,
        contrast=cfg.contrast,
        saturation=cfg.saturation,
        hue=cfg.hue,
    )
    size = dict(height=cfg.height, width=cfg.width)
    if kind == "kitti":
        from monopp.data.kitti import KittiRawDataset

        return KittiRawDataset(
            cfg.data_path,
            path,
            source_frames=cfg.source_frames,
            mode=mode,
            image_ext=cfg.image_ext,
            intrinsics=cfg.intrinsics,
            load_depth=load_depth,
            two_view=two_view,
            **size,
            **camera,
            **augment,
        )
    if kind == "cityscapes":
        if two_view is not None:
            raise ValueError(
                "the two-view pose prior (schedule.<stage>.prior > 0) is not read by the "
                f"Cityscapes dataset ({cfg.data_path}); use a folder or KITTI-layout dataset"
            )
        from monopp.data.cityscapes import CityscapesEvalDataset, CityscapesPreprocessedDataset

        if mode == "test":
            return CityscapesEvalDataset(
                cfg.data_path,
                path,
                load_depth=load_depth is not False,
                camera_source=cfg.cityscapes_camera,
                **size,
                **camera,
            )
        return CityscapesPreprocessedDataset(
            cfg.data_path,
            path,
            source_frames=cfg.source_frames,
            mode=mode,
            camera_source=cfg.cityscapes_camera,
            **size,
            **camera,
            **augment,
        )
    if kind == "folder":
        from monopp.data.folder import FolderDataset

        return FolderDataset(
            cfg.data_path,
            path,
            source_frames=cfg.source_frames,
            mode=mode,
            two_view=two_view,
            **size,
            **camera,
            **augment,
        )
    raise ValueError(f"unknown dataset {cfg.dataset!r}")


class EightBitImages(Dataset):
    """A dataset whose items carry their 8-bit frames as uint8 tensors (0-255).

    Frames decoded from 8-bit files are exact in uint8, a quarter of the float32 bytes
    through the workers' shared memory, the pinned-memory copy and the host-to-device copy,
    and the worker skips the float conversion; :meth:`monopp.batch.Batch.images_as_float`
    restores the very same floats on the device. Datasets that make images another way (the
    in-memory synthetic scenes) keep delivering floats. Items are read inside
    :func:`monopp.data.transforms.image_dtype`; keys pass through unchanged.
    """

    def __init__(self, dataset: Dataset):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key):
        with image_dtype(torch.uint8):
            return self.dataset[key]


def build_loader(
    cfg: DataConfig,
    split: str | Path | None = None,
    mode: str = "train",
    batch_size: int = 12,
    shuffle: bool | None = None,
    drop_last: bool | None = None,
    num_workers: int | None = None,
    seed: int = 0,
    pin_memory: bool | None = None,
    dataset: Dataset | None = None,
    uint8_images: bool = False,
) -> DataLoader:
    """A DataLoader of :class:`monopp.batch.Batch` for a config.

    Args:
        cfg: The data config.
        split: Split name or file (None = ``cfg.split``).
        mode: "train", "val" or "test".
        batch_size: Samples per batch.
        shuffle: Shuffle (default: mode "train").
        drop_last: Drop the last incomplete batch (default: mode "train").
        num_workers: Worker processes (default: ``cfg.num_workers``); workers persist across
            epochs.
        seed: Seed of the shuffling order.
        pin_memory: Pinned host memory (default: when CUDA is available).
        dataset: Use this dataset instead of building one.
        uint8_images: Deliver 8-bit frames as uint8 (:class:`EightBitImages`); call
            :meth:`Batch.images_as_float` after the copy to the device. The trainer's
            loaders do this.

    Returns:
        The loader; its batches are :class:`monopp.batch.Batch` objects.
    """
    dataset = dataset if dataset is not None else build_dataset(cfg, split, mode)
    workers = cfg.num_workers if num_workers is None else int(num_workers)
    generator = torch.Generator()
    generator.manual_seed(seed)
    return DataLoader(
        EightBitImages(dataset) if uint8_images else dataset,
        batch_size=batch_size,
        shuffle=mode == "train" if shuffle is None else shuffle,
        drop_last=mode == "train" if drop_last is None else drop_last,
        num_workers=workers,
        collate_fn=collate,
        pin_memory=torch.cuda.is_available() if pin_memory is None else pin_memory,
        persistent_workers=workers > 0,
        generator=generator,
    )
