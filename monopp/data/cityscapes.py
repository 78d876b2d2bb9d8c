"""Cityscapes loaders, PROTOCOL.md E.2-E.5.

Training / validation read the preprocessed triplets (``scripts/prepare_cityscapes.py`` or the
SfMLearner layout)::

    <data_path>/<city>/<stem>.jpg          frames t-2 | t | t+2 side by side (3W x H, 1024x384)
    <data_path>/<city>/<stem>_cam.txt      "fx,0,cx,0,fy,cy,0,0,1": K in pixels of one W x H frame
    <data_path>/<city>/<stem>_camera.json  the Cityscapes camera json of the triplet

The left third is source -1, the middle the target, the right third source +1. Evaluation
(:class:`CityscapesEvalDataset`) reads the test set::

    <data_path>/leftImg8bit/test/<city>/<stem>_leftImg8bit.png    cropped to the top 3/4
    <data_path>/camera_trainvaltest/camera/test/<city>/<stem>_camera.json   (or camera/test/...)

Camera height, pitch and roll are read per image from its Cityscapes camera json (extrinsic
z = height above the ground, pitch and roll in radians; PROTOCOL F.2): the two calibrations
(1.22 m at 0.038 rad, 1.18 m at 0.05 rad) must not be mixed up. A triplet's json is
``<city>/<stem>_camera.json`` beside it (``scripts/prepare_cityscapes.py`` writes it: the first
json of the sequence, the same one its ``_cam.txt`` came from), else
``{camera_trainvaltest/camera,camera}/{train,val,test}/<city>/<stem>_camera.json`` under the
data root (the synthetic layout). A missing json, or one without z, pitch or roll, is a
:class:`DataError` naming the file, unless ``camera_source="config"``
(``data.cityscapes_camera: config``) says to use the configured height / pitch / roll for every
image. The test images always need their json for K; ``camera_source`` only decides where
their height / pitch / roll come from.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch.utils.data import Dataset

from monopp.batch import Sample
from monopp.data.images import DataError, load_rgb
from monopp.data.splits import CityscapesItem, parse_cityscapes_split
from monopp.data.transforms import Augmentation, make_sample
from monopp.geometry import Intrinsics

__all__ = [
    "CAMERA_SOURCES",
    "CityscapesEvalDataset",
    "CityscapesPreprocessedDataset",
    "depth_from_disparity",
    "find_camera_json",
    "read_cam_txt",
    "read_cityscapes_camera",
]

CAMERA_ROOTS = ("camera_trainvaltest/camera", "camera")
"""Folders (relative to the data root) searched for ``<split>/<city>/<stem>_camera.json``."""

CAMERA_SOURCES = ("per_image", "config")
"""Where height / pitch / roll come from: each image's camera json, or the configured values."""


def read_cityscapes_camera(path: str | Path, require_angles: bool = False) -> dict[str, float]:
    """Read a Cityscapes ``*_camera.json``.

    Args:
        path: The json file.
        require_angles: Refuse a json without extrinsic pitch or roll (the loaders, which build
            the road normal from them); False reads an absent angle as 0 (the GT export,
            which needs only fx and the baseline).

    Returns:
        {"fx", "fy", "u0", "v0" (pixels), "baseline" (m), "camera_height" (extrinsic z, m),
        "pitch_deg", "roll_deg"}.

    Raises:
        DataError: Unreadable json or missing keys.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        ext, intr = data["extrinsic"], data["intrinsic"]
        if require_angles:
            absent = [key for key in ("pitch", "roll") if key not in ext]
            if absent:
                raise DataError(
                    f"Cityscapes camera file {path} has no extrinsic {' or '.join(absent)} "
                    f"(radians; needed for the road normal)"
                )
        return {
            "fx": float(intr["fx"]),
            "fy": float(intr["fy"]),
            "u0": float(intr["u0"]),
            "v0": float(intr["v0"]),
            "baseline": float(ext.get("baseline", 0.0)),
            "camera_height": float(ext["z"]),
            "pitch_deg": math.degrees(float(ext.get("pitch", 0.0))),
            "roll_deg": math.degrees(float(ext.get("roll", 0.0))),
        }
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise DataError(f"unreadable Cityscapes camera file {path}: {error!r}") from error


def read_cam_txt(path: str | Path, where: str | None = None) -> np.ndarray:
    """Read a preprocessed ``<stem>_cam.txt`` (9 comma-separated numbers, row-major 3x3).

    Args:
        path: The file.
        where: The split line that needs it, named in errors.

    Returns:
        The 3x3 float64 K in pixels.

    Raises:
        DataError: Missing file or not 9 numbers.
    """
    path = Path(path)
    suffix = f" (needed by {where})" if where else ""
    if not path.is_file():
        raise DataError(f"missing intrinsics file {path}{suffix}")
    try:
        values = [float(v) for v in path.read_text().replace(",", " ").split()]
    except ValueError as error:
        raise DataError(f"malformed intrinsics file {path}{suffix}: {error}") from error
    if len(values) != 9:
        raise DataError(f"intrinsics file {path}{suffix} must hold 9 numbers, got {len(values)}")
    return np.asarray(values, dtype=np.float64).reshape(3, 3)


def find_camera_json(
    root: Path,
    city: str,
    stem: str,
    splits: Sequence[str] = ("train", "val", "test"),
    same_sequence: bool = True,
) -> Path | None:
    """The camera json of a stem, or of the first frame of its sequence, or None.

    Args:
        root: The Cityscapes data root.
        city: The city.
        stem: ``city_SEQUENCE_FRAME``.
        splits: Sub-folders of the camera folders to search, in order.
        same_sequence: Fall back to the first (sorted) json of the same city and sequence.

    Returns:
        The path, or None when there is none.
    """
    folders = [root / base / split / city for base in CAMERA_ROOTS for split in splits]
    for folder in folders:
        path = folder / f"{stem}_camera.json"
        if path.is_file():
            return path
    if same_sequence:
        prefix = "_".join(stem.split("_")[:2])
        for folder in folders:
            if folder.is_dir():
                matches = sorted(folder.glob(f"{prefix}_*_camera.json"))
                if matches:
                    return matches[0]
    return None


def depth_from_disparity(disparity_png: str | Path, fx: float, baseline: float) -> np.ndarray:
    """Cityscapes GT depth from its 16-bit disparity PNG (PROTOCOL E.1 / E.4).

    d = (p - 1) / 256 for p > 0; depth = fx * baseline / d; p = 0 (and d = 0) is invalid (0).

    Args:
        disparity_png: The ``*_disparity.png``.
        fx: Focal length in pixels of the full-resolution image.
        baseline: Stereo baseline in metres.

    Returns:
        [H, W] float32 depth in metres, 0 where invalid.

    Raises:
        DataError: Missing or unreadable PNG.
    """
    path = Path(disparity_png)
    if not path.is_file():
        raise DataError(f"missing disparity file {path}")
    try:
        with Image.open(path) as img:
            p = np.asarray(img).astype(np.float64)
    except OSError as error:
        raise DataError(f"unreadable disparity file {path}: {error}") from error
    d = np.where(p > 0, (p - 1.0) / 256.0, 0.0)
    depth = np.zeros_like(d)
    valid = d > 0
    depth[valid] = fx * baseline / d[valid]
    return depth.astype(np.float32)


def _check_camera_source(camera_source: str) -> str:
    if camera_source not in CAMERA_SOURCES:
        raise ValueError(
            f"camera_source must be one of {CAMERA_SOURCES} (data.cityscapes_camera), "
            f"got {camera_source!r}"
        )
    return camera_source


class CityscapesPreprocessedDataset(Dataset):
    """Preprocessed Cityscapes triplets (PROTOCOL E.3) as :class:`monopp.batch.Sample` objects.

    Args:
        data_path: Folder of ``<city>/<stem>.jpg``, ``<stem>_cam.txt`` and
            ``<stem>_camera.json`` (camera jsons are also searched in the camera folders under
            it).
        split_file: Split file with ``city stem`` lines.
        height: Training height in pixels.
        width: Training width in pixels.
        source_frames: Source offsets, a subset of (-1, 1).
        mode: "train" (augmented) or "val".
        camera_height: Camera height in metres of every image (``camera_source="config"``).
        camera_pitch_deg: Pitch in degrees of every image (``camera_source="config"``).
        camera_roll_deg: Roll in degrees of every image (``camera_source="config"``).
        camera_source: "per_image": height / pitch / roll from each triplet's camera json (a
            missing one is a DataError); "config": the three values above for every image.
        flip_prob: Flip probability (mode "train").
        color_jitter_prob: Colour-jitter probability (mode "train").
        brightness: Jitter brightness strength.
        contrast: Jitter contrast strength.
        saturation: Jitter saturation strength.
        hue: Jitter hue strength.
        image_ext: Extension of the triplet images.
    """

    def __init__(
        self,
        data_path: str | Path,
        split_file: str | Path,
        height: int = 192,
        width: int = 512,
        source_frames: Sequence[int] = (-1, 1),
        mode: str = "train",
        camera_height: float = 1.22,
        camera_pitch_deg: float = 2.18,
        camera_roll_deg: float = 0.0,
        camera_source: str = "per_image",
        flip_prob: float = 0.5,
        color_jitter_prob: float = 0.5,
        brightness: float = 0.2,
        contrast: float = 0.2,
        saturation: float = 0.2,
        hue: float = 0.1,
        image_ext: str = "jpg",
    ):
        if mode not in ("train", "val"):
            raise ValueError(
                f"mode must be 'train' or 'val' (test: CityscapesEvalDataset), got {mode!r}"
            )
        self.source_frames = tuple(int(o) for o in source_frames)
        if not set(self.source_frames) <= {-1, 1} or not self.source_frames:
            raise ValueError(
                f"preprocessed Cityscapes triplets hold the offsets -1 and +1 only, "
                f"got source_frames={list(self.source_frames)}"
            )
        self.camera_source = _check_camera_source(camera_source)
        self.data_path = Path(data_path)
        self.split_file = Path(split_file)
        self.items: list[CityscapesItem] = parse_cityscapes_split(split_file)
        self.height, self.width, self.mode = int(height), int(width), mode
        self.image_ext = image_ext.lstrip(".")
        self.augment = dict(
            flip_prob=flip_prob,
            color_jitter_prob=color_jitter_prob,
            brightness=brightness,
            contrast=contrast,
            saturation=saturation,
            hue=hue,
        )
        self.configured_camera = (
            float(camera_height),
            float(camera_pitch_deg),
            float(camera_roll_deg),
        )

    def __len__(self) -> int:
        return len(self.items)

    def image_path(self, item: CityscapesItem) -> Path:
        """The triplet image of an item."""
        return self.data_path / item.city / f"{item.stem}.{self.image_ext}"

    def camera_path(self, item: CityscapesItem) -> Path:
        """The camera json of an item.

        ``<city>/<stem>_camera.json`` beside the triplet, else the stem's json in the camera
        folders (the synthetic layout); the path beside the triplet when neither exists.
        """
        beside = self.data_path / item.city / f"{item.stem}_camera.json"
        if beside.is_file():
            return beside
        found = find_camera_json(self.data_path, item.city, item.stem, same_sequence=False)
        return found if found is not None else beside

    def required_files(self, index: int) -> list[tuple[str, Path]]:
        """The files item ``index`` needs."""
        item = self.items[index]
        files = [
            ("triplet", self.image_path(item)),
            ("intrinsics", self.data_path / item.city / f"{item.stem}_cam.txt"),
        ]
        if self.camera_source == "per_image":
            files.append(("camera", self.camera_path(item)))
        return files

    def camera(self, index: int) -> tuple[float, float, float]:
        """(height in m, pitch in degrees, roll in degrees) of item ``index``.

        Raises:
            DataError: ``camera_source`` "per_image" and the item's camera json is missing or
                lacks z, pitch or roll.
        """
        if self.camera_source == "config":
            return self.configured_camera
        item = self.items[index]
        path = self.camera_path(item)
        if not path.is_file():
            raise DataError(
                f"missing camera file {path} (needed by {item.line.where} {item.line.text!r}); "
                f"scripts/prepare_cityscapes.py writes <stem>_camera.json beside each triplet "
                f"(rerun it on the same --out to add them), or set data.cityscapes_camera: "
                f"config to use data.camera_height / camera_pitch_deg / camera_roll_deg for "
                f"every image"
            )
        cam = read_cityscapes_camera(path, require_angles=True)
        return cam["camera_height"], cam["pitch_deg"], cam["roll_deg"]

    def __getitem__(self, index: int) -> Sample:
        item = self.items[index]
        where = f"{item.line.where} {item.line.text!r}"
        triplet = load_rgb(self.image_path(item), where)
        full_w, h = triplet.size
        if full_w % 3:
            raise DataError(
                f"triplet image {self.image_path(item)} is {full_w} px wide, not a "
                f"multiple of 3 ({where})"
            )
        w = full_w // 3
        thirds = {-1: 0, 0: 1, 1: 2}
        frames = {
            o: triplet.crop((thirds[o] * w, 0, thirds[o] * w + w, h))
            for o in (0, *self.source_frames)
        }
        K = read_cam_txt(self.data_path / item.city / f"{item.stem}_cam.txt", where)
        intrinsics = Intrinsics(torch.as_tensor(K, dtype=torch.float32)[None], h, w)
        camera_height, pitch, roll = self.camera(index)
        aug = Augmentation.draw(**self.augment) if self.mode == "train" else Augmentation()
        return make_sample(
            frames,
            intrinsics,
            self.height,
            self.width,
            camera_height,
            pitch,
            roll,
            aug,
            name=item.line.text,
        )


class CityscapesEvalDataset(Dataset):
    """The Cityscapes test images (PROTOCOL E.5), target only, top 3/4 crop.

    Args:
        data_path: Cityscapes root holding ``leftImg8bit/test`` and the camera jsons.
        split_file: ``cityscapes/test_files.txt`` (``city stem`` lines).
        height: Network height in pixels.
        width: Network width in pixels.
        gt_dir: Folder of ``{i:03d}_depth.npy`` GT maps (line i); default: ``gt_depths`` beside
            the split file. Used when present.
        load_depth: Read the GT maps when present.
        camera_height: Camera height in metres of every image (``camera_source="config"``).
        camera_pitch_deg: Pitch in degrees of every image (``camera_source="config"``).
        camera_roll_deg: Roll in degrees of every image (``camera_source="config"``).
        camera_source: "per_image": height / pitch / roll from each image's camera json;
            "config": the three values above. K always comes from the json, so a missing
            json is a DataError either way.
    """

    def __init__(
        self,
        data_path: str | Path,
        split_file: str | Path,
        height: int = 192,
        width: int = 512,
        gt_dir: str | Path | None = None,
        load_depth: bool = True,
        camera_height: float = 1.22,
        camera_pitch_deg: float = 2.18,
        camera_roll_deg: float = 0.0,
        camera_source: str = "per_image",
    ):
        self.camera_source = _check_camera_source(camera_source)
        self.configured_camera = (
            float(camera_height),
            float(camera_pitch_deg),
            float(camera_roll_deg),
        )
        self.data_path = Path(data_path)
        self.split_file = Path(split_file)
        self.items: list[CityscapesItem] = parse_cityscapes_split(split_file)
        self.height, self.width = int(height), int(width)
        self.gt_dir = Path(gt_dir) if gt_dir is not None else self.split_file.parent / "gt_depths"
        self.load_depth = load_depth

    def __len__(self) -> int:
        return len(self.items)

    def image_path(self, item: CityscapesItem) -> Path:
        """The full-resolution test image of an item."""
        return self.data_path / "leftImg8bit" / "test" / item.city / f"{item.stem}_leftImg8bit.png"

    def camera_path(self, item: CityscapesItem) -> Path:
        """The camera json of an item (the first existing candidate, else the standard path)."""
        found = find_camera_json(
            self.data_path, item.city, item.stem, splits=("test",), same_sequence=False
        )
        if found is not None:
            return found
        return self.data_path / CAMERA_ROOTS[0] / "test" / item.city / f"{item.stem}_camera.json"

    def gt_path(self, index: int) -> Path:
        """The GT depth file of line ``index``."""
        return self.gt_dir / f"{index:03d}_depth.npy"

    def required_files(self, index: int) -> list[tuple[str, Path]]:
        """The files item ``index`` needs."""
        item = self.items[index]
        return [("target", self.image_path(item)), ("camera", self.camera_path(item))]

    def __getitem__(self, index: int) -> Sample:
        item = self.items[index]
        where = f"{item.line.where} {item.line.text!r}"
        image = load_rgb(self.image_path(item), where)
        full_w, full_h = image.size
        crop_h = full_h * 3 // 4
        image = image.crop((0, 0, full_w, crop_h))
        camera_path = self.camera_path(item)
        if not camera_path.is_file():
            raise DataError(f"missing camera file {camera_path} (needed by {where})")
        cam = read_cityscapes_camera(camera_path, require_angles=self.camera_source == "per_image")
        if self.camera_source == "config":
            camera_height, pitch, roll = self.configured_camera
        else:
            camera_height, pitch, roll = cam["camera_height"], cam["pitch_deg"], cam["roll_deg"]
        K = torch.tensor([[cam["fx"], 0.0, cam["u0"]], [0.0, cam["fy"], cam["v0"]], [0, 0, 1]])
        intrinsics = Intrinsics(K[None], full_h, full_w).cropped(0, 0, crop_h, full_w)
        depth = None
        if self.load_depth and self.gt_path(index).is_file():
            gt = np.load(self.gt_path(index)).astype(np.float32)
            depth = gt[: int(round(0.75 * gt.shape[0]))]
        return make_sample(
            {0: image},
            intrinsics,
            self.height,
            self.width,
            camera_height,
            pitch,
            roll,
            name=item.line.text,
            depth_gt=depth,
        )
