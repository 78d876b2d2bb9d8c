"""The test splits of the depth evaluation: their images at the prediction size and their GT.

:func:`build_eval_dataset` serves every split of :data:`SPLITS`: KITTI Eigen (GT from an
exported npz or the Velodyne scans), the Eigen benchmark (the npz or the annotated maps),
Cityscapes (the npy maps, top 3/4) and the synthetic world (its dense GT). Which pixels of
each split's GT are scored is :func:`monopp.evaluation.scoring.evaluation_mask`;
:func:`synthetic_labels` reads the synthetic world's label maps for the per-class scores.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from monopp.data.images import DataError

__all__ = ["KITTI_CAMERA", "SPLITS", "build_eval_dataset", "synthetic_labels"]

SPLITS = ("eigen", "eigen_benchmark", "cityscapes", "synthetic")

KITTI_CAMERA = (1.65, 0.0, 0.0)
"""KITTI camera height (m), pitch and roll (deg), PROTOCOL.md F.1."""


def _sample_gt(sample: Any, where: str) -> np.ndarray:
    if sample.depth_gt is None:
        raise DataError(f"no GT depth for {sample.name!r}: missing {where}")
    gt = np.asarray(sample.depth_gt, dtype=np.float32)
    return gt[0] if gt.ndim == 3 else gt


def build_eval_dataset(
    split: str,
    data_path: str | Path,
    split_file: str | Path,
    height: int,
    width: int,
    data_cfg: Any = None,
    gt: str | Path | None = None,
    image_ext: str | None = None,
) -> tuple[Any, Callable[[int, Any], np.ndarray], str]:
    """The test images of a split at the prediction size, and where their GT comes from.

    * ``eigen``: GT from ``gt`` (a ``gt_depths.npz`` of ``python -m monopp.export_gt``), else
      ``gt_depths.npz`` beside the split file, else computed per image from the Velodyne
      scans under ``data_path`` (PROTOCOL C.2).
    * ``eigen_benchmark``: the npz likewise, else the annotated maps
      ``proj_depth/groundtruth/image_02`` under ``data_path`` (C.3).
    * ``cityscapes``: the ``{i:03d}_depth.npy`` maps of folder ``gt`` (default: ``gt_depths``
      beside the split file), top 3/4 (E.4).
    * ``synthetic``: the dense GT of the synthetic dataset at ``data_path`` (KITTI layout:
      ``proj_depth/groundtruth``; Cityscapes layout: ``gt_depths`` beside the split file).

    Camera height / pitch / roll (for camera-height scaling) come from the files where the
    dataset has them (Cityscapes and synthetic camera jsons), else from ``data_cfg`` when it
    describes KITTI, else KITTI's 1.65 m, pitch 0 (PROTOCOL F.1).

    Args:
        split: One of :data:`SPLITS`.
        data_path: Dataset root.
        split_file: The split's test file.
        height: Prediction height (the network's, or the external disparities').
        width: Prediction width.
        data_cfg: The checkpoint's :class:`monopp.config.DataConfig` (image extension,
            intrinsics mode, camera); None = the defaults.
        gt: GT file (KITTI npz) or folder (Cityscapes npy maps).
        image_ext: KITTI image extension (default: the checkpoint's; png for synthetic).

    Returns:
        (dataset of :class:`monopp.batch.Sample`, ``ground_truth(index, sample)``, a
        description of the GT source).

    Raises:
        DataError: GT file missing or of the wrong length.
    """
    import dataclasses

    from monopp.config import DataConfig
    from monopp.data.cityscapes import CityscapesEvalDataset
    from monopp.data.kitti import KittiRawDataset
    from monopp.data.loader import dataset_kind
    from monopp.evaluation.kitti_gt import load_gt_npz, velodyne_depth_map

    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    data_cfg = data_cfg if data_cfg is not None else DataConfig()
    data_path, split_file = Path(data_path), Path(split_file)
    if split in ("eigen", "eigen_benchmark"):
        kind = "kitti"
    elif split == "cityscapes":
        kind = "cityscapes"
    else:
        probe = dataclasses.replace(DataConfig(), dataset="synthetic", data_path=str(data_path))
        kind = dataset_kind(probe)

    if kind == "cityscapes":
        gt_dir = Path(gt) if gt is not None else None
        if gt_dir is not None and not gt_dir.is_dir():
            raise DataError(f"--gt {gt_dir} is not a folder of {{i:03d}}_depth.npy maps")
        # data.cityscapes_camera of the checkpoint's run: "config" uses its camera for every
        # image (the depth metrics do not read it; the camera-height row does)
        camera = {}
        if data_cfg is not None and data_cfg.cityscapes_camera == "config":
            camera = {
                "camera_source": "config",
                "camera_height": data_cfg.camera_height,
                "camera_pitch_deg": data_cfg.camera_pitch_deg,
                "camera_roll_deg": data_cfg.camera_roll_deg,
            }
        dataset = CityscapesEvalDataset(
            data_path,
            split_file,
            height=height,
            width=width,
            gt_dir=gt_dir,
            load_depth=True,
            **camera,
        )

        def from_npy(index: int, sample: Any) -> np.ndarray:
            return _sample_gt(sample, str(dataset.gt_path(index)))

        return dataset, from_npy, str(dataset.gt_dir)

    own = (data_cfg.camera_height, data_cfg.camera_pitch_deg, data_cfg.camera_roll_deg)
    camera = own if split == "synthetic" or data_cfg.dataset == "kitti" else KITTI_CAMERA
    ext = image_ext or ("png" if split == "synthetic" else data_cfg.image_ext)
    maps = None
    if split != "synthetic":
        npz = Path(gt) if gt is not None else split_file.parent / "gt_depths.npz"
        if gt is not None and not npz.is_file():
            raise DataError(f"--gt file {npz} not found (write it with python -m monopp.export_gt)")
        if npz.is_file():
            maps = load_gt_npz(npz)
    dataset = KittiRawDataset(
        data_path,
        split_file,
        height=height,
        width=width,
        source_frames=(),
        mode="test",
        image_ext=ext,
        intrinsics=data_cfg.intrinsics,
        camera_height=camera[0],
        camera_pitch_deg=camera[1],
        camera_roll_deg=camera[2],
        load_depth=maps is None and split != "eigen",
    )
    if maps is not None:
        if len(maps) != len(dataset):
            raise DataError(
                f"GT file {npz} holds {len(maps)} maps, the split {split_file} {len(dataset)} lines"
            )
        return dataset, lambda index, sample: maps[index], str(npz)
    if split == "eigen":

        def from_velodyne(index: int, sample: Any) -> np.ndarray:
            item = dataset.items[index]
            velo = data_path / item.folder / "velodyne_points" / "data" / f"{item.frame:010d}.bin"
            if not velo.is_file():
                raise DataError(f"missing velodyne file {velo} (needed by {item.line.where})")
            depth = velodyne_depth_map(data_path / item.date, velo, cam=2, vel_depth=True)
            return depth.astype(np.float32)

        return dataset, from_velodyne, f"velodyne scans under {data_path}"

    def from_png(index: int, sample: Any) -> np.ndarray:
        return _sample_gt(sample, str(dataset.depth_path(dataset.items[index])))

    return dataset, from_png, f"proj_depth/groundtruth maps under {data_path}"


def synthetic_labels(
    dataset: Any, data_path: str | Path
) -> Callable[[int, Any], np.ndarray] | None:
    """The label maps of a synthetic world's test images, for the per-class scores.

    The KITTI layout of ``python -m monopp.data.synthetic`` writes
    ``<drive>/labels/%010d.png`` (uint8 ids of ``LABEL_NAMES``) beside every frame's GT.

    Args:
        dataset: :func:`build_eval_dataset`'s dataset of the ``synthetic`` split.
        data_path: The world's root.

    Returns:
        ``labels(index, sample)`` -> [H, W] uint8 ids, or None when the world has no label
        maps (its first test image has none: the Cityscapes layout, or a folder that is no
        synthetic world).

    Raises:
        DataError: (from the returned function) a test image's label map is missing or
            unreadable while the first image had one.
    """
    import cv2

    items = getattr(dataset, "items", None)
    if not items:
        return None
    root = Path(data_path)

    def path_of(index: int) -> Path:
        item = items[index]
        return root / item.folder / "labels" / f"{item.frame:010d}.png"

    if not path_of(0).is_file():
        return None

    def read(index: int, sample: Any) -> np.ndarray:
        path = path_of(index)
        labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
        if labels is None or labels.ndim != 2:
            raise DataError(
                f"label map {path} is missing or not a single-channel image (the other test "
                f"images of {root} have one)"
            )
        return labels

    return read
