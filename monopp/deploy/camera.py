"""The camera of the input frames: where ``monopp.infer`` takes K, height, pitch and roll from.

The intrinsics of the input frames come, in this order, from

1. ``--intrinsics FILE`` (the camera-file format of :mod:`monopp.data.folder`) or
   ``--fx --fy --cx --cy`` (pixels of the input frames);
2. the checkpoint's own camera: a checkpoint trained on the ``folder`` dataset stores the
   camera of its camera file (:func:`training_camera`: K at the training size, the size of the
   frames it was recorded at, camera height, pitch and roll). It is scaled to each frame's size;
   a frame whose aspect ratio differs from the recorded frames' by more than
   :data:`ASPECT_TOLERANCE` is refused (it is not that camera), naming both sizes;
3. KITTI's normalised K scaled to each frame (with a warning): the camera of KITTI-trained
   (``data.intrinsics: fixed``) checkpoints.

The camera height, pitch and roll come from the flags, else the camera file, else the
checkpoint's camera, else the checkpoint's config (``data.camera_height`` ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from monopp.data.folder import read_camera_file
from monopp.data.images import DataError
from monopp.data.kitti import KITTI_NORMALIZED_K
from monopp.geometry import Intrinsics

__all__ = [
    "ASPECT_TOLERANCE",
    "FALLBACK_INTRINSICS",
    "CameraChoice",
    "CameraSetup",
    "choose_camera",
    "training_camera",
]

FALLBACK_INTRINSICS = KITTI_NORMALIZED_K
"""KITTI's normalised (fx, fy, cx, cy): the camera of ``data.intrinsics: fixed`` checkpoints."""

ASPECT_TOLERANCE = 0.01
"""Largest relative aspect-ratio difference between a frame and the checkpoint camera's frames."""


@dataclass(frozen=True)
class CameraSetup:
    """The intrinsics of the input frames, at whatever size a frame has.

    Attributes:
        K: [3,3] float64, in pixels of ``reference_size`` (or of each frame's own size when
            that is None), or normalised fractions when ``normalized``.
        normalized: K holds fractions (fx, cx of the width; fy, cy of the height), with the
            pixel-centre convention of :meth:`Intrinsics.from_normalized`.
        reference_size: (width, height) the pixel K refers to; None = each frame's own size.
        source: where the intrinsics came from, for messages and ``summary.json``.
        fallback: True when no intrinsics were given and KITTI's camera is assumed.
        aspect_size: (width, height) of the frames this camera recorded: a frame whose aspect
            ratio differs by more than :data:`ASPECT_TOLERANCE` is refused; None = any frame.
    """

    K: np.ndarray
    normalized: bool
    reference_size: tuple[int, int] | None
    source: str
    fallback: bool = False
    aspect_size: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise ValueError(f"{self.source}: K must be a finite 3x3 matrix")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise ValueError(f"{self.source}: fx and fy must be > 0, got {K[0, 0]}, {K[1, 1]}")
        for size in (self.reference_size, self.aspect_size):
            if size is not None and min(size) < 1:
                raise ValueError(f"{self.source}: image size must be positive")

    @classmethod
    def from_file(cls, path: str | Path) -> tuple[CameraSetup, dict[str, float | None]]:
        """Read a camera file (the format of :mod:`monopp.data.folder`).

        Args:
            path: yaml or json camera file.

        Returns:
            The camera and the file's {"camera_height", "pitch_deg", "roll_deg"} (None where
            the file has no value).

        Raises:
            DataError: Unreadable or malformed file (the message names it).
        """
        cam = read_camera_file(path)
        try:
            setup = cls(cam["K"], cam["normalized"], cam["size"], f"camera file {path}")
        except ValueError as error:
            raise DataError(f"bad camera file {path}: {error}") from None
        return setup, {k: cam[k] for k in ("camera_height", "pitch_deg", "roll_deg")}

    @classmethod
    def from_values(cls, fx: float, fy: float, cx: float, cy: float) -> CameraSetup:
        """Pixel intrinsics of the input frames' own size (``--fx --fy --cx --cy``)."""
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return cls(K, False, None, "--fx/--fy/--cx/--cy")

    @classmethod
    def fallback_kitti(cls) -> CameraSetup:
        """KITTI's normalised K, scaled to each frame's size (no intrinsics given)."""
        fx, fy, cx, cy = FALLBACK_INTRINSICS
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return cls(K, True, None, "KITTI normalised K (fallback)", fallback=True)

    @classmethod
    def from_checkpoint(cls, camera: dict[str, Any]) -> CameraSetup:
        """The camera a checkpoint stores (what :func:`training_camera` returned).

        Raises:
            DataError: A malformed camera entry.
        """
        try:
            width, height = (int(v) for v in camera["size"])
            native = tuple(int(v) for v in camera["native_size"])
            source = (
                f"checkpoint camera ({camera['source']}; {native[0]}x{native[1]} frames, K at "
                f"the {width}x{height} training size)"
            )
            K = np.asarray(camera["K"], dtype=np.float64)
            return cls(K, False, (width, height), source, aspect_size=native)
        except (KeyError, TypeError, ValueError) as error:
            raise DataError(f"the checkpoint's camera entry is malformed: {error!r}") from None

    def check_size(self, width: int, height: int, where: str = "a frame") -> None:
        """Refuse a frame whose aspect ratio is not that of :attr:`aspect_size`.

        Raises:
            DataError: The aspect ratios differ by more than :data:`ASPECT_TOLERANCE`
                (the message names both sizes).
        """
        if self.aspect_size is None:
            return
        ref_w, ref_h = self.aspect_size
        aspect, ref = width / height, ref_w / ref_h
        if abs(aspect / ref - 1) > ASPECT_TOLERANCE:
            raise DataError(
                f"{where} is {width}x{height} (aspect {aspect:.3f}), but the intrinsics are "
                f"the {self.source}, whose {ref_w}x{ref_h} frames have aspect {ref:.3f}: not "
                "that camera, or cropped; give its intrinsics (--intrinsics FILE or "
                "--fx/--fy/--cx/--cy)"
            )

    def intrinsics(self, width: int, height: int, where: str = "a frame") -> Intrinsics:
        """Float64 :class:`Intrinsics` (batch 1) of a ``width`` x ``height`` frame.

        Raises:
            DataError: A frame this camera cannot have recorded (:meth:`check_size`).
        """
        self.check_size(width, height, where)
        K = self.K
        if self.normalized:
            return Intrinsics.from_normalized(
                K[0, 0], K[1, 1], K[0, 2], K[1, 2], height, width, dtype=torch.float64
            )
        ref_w, ref_h = self.reference_size or (width, height)
        base = Intrinsics(torch.as_tensor(K, dtype=torch.float64)[None].clone(), ref_h, ref_w)
        return base if (ref_w, ref_h) == (width, height) else base.scaled(height, width)


# ----------------------------------------------------------------------------------------------
# The camera a checkpoint stores


def _frame_size(dataset: Any, item: Any) -> tuple[int, int]:
    """(width, height) of an item's target frame, from the image header or the video."""
    from PIL import Image

    sequence = dataset.sequence(item)
    if isinstance(sequence, list):
        with Image.open(sequence[item.frame]) as image:
            return image.size
    return sequence.read(item.frame, 1, item.line.where)[0].size


def training_camera(dataset: Any) -> dict[str, Any] | None:
    """The one camera of a training set, as a checkpoint stores it; None if there is none.

    Only the ``folder`` dataset (:class:`monopp.data.folder.FolderDataset`) has its camera in
    a camera file; every other dataset, a training set of several different cameras and a
    camera file that cannot be read give None (the checkpoint then stores no camera).

    Args:
        dataset: The training set.

    Returns:
        {"K": 3x3 list, pixels of the training size, "size": [W, H] training size,
        "native_size": [W, H] of the recorded frames, "camera_height", "pitch_deg",
        "roll_deg": floats (the camera file's, else the dataset's configured ones),
        "source": "camera file PATH"} or None.
    """
    from monopp.data.folder import FolderDataset

    if not isinstance(dataset, FolderDataset):
        return None
    found: dict[str, dict[str, Any]] = {}
    try:
        for item in dataset.items:
            if item.folder in found:
                continue
            cam = dataset.camera(item)
            native = tuple(cam["size"] or _frame_size(dataset, item))
            K = cam["K"]
            if cam["normalized"]:
                base = Intrinsics.from_normalized(
                    K[0, 0], K[1, 1], K[0, 2], K[1, 2], native[1], native[0], dtype=torch.float64
                )
            else:
                ref_w, ref_h = cam["size"] or native
                base = Intrinsics(torch.as_tensor(K, dtype=torch.float64)[None], ref_h, ref_w)
            K_train = base.scaled(dataset.height, dataset.width).K[0].numpy()
            values = (cam["camera_height"], cam["pitch_deg"], cam["roll_deg"])
            height, pitch, roll = (
                d if v is None else v for v, d in zip(values, dataset.camera_default, strict=True)
            )
            found[item.folder] = {
                "K": K_train.tolist(),
                "size": [dataset.width, dataset.height],
                "native_size": [int(native[0]), int(native[1])],
                "camera_height": float(height),
                "pitch_deg": float(pitch),
                "roll_deg": float(roll),
                "source": f"camera file {dataset.camera_path(item)}",
            }
    except (DataError, OSError, IndexError):
        return None
    cameras = list(found.values())
    if not cameras:
        return None
    first = cameras[0]
    for other in cameras[1:]:
        same = np.allclose(other["K"], first["K"], rtol=1e-6, atol=1e-9) and all(
            math.isclose(other[k], first[k], abs_tol=1e-9)
            for k in ("camera_height", "pitch_deg", "roll_deg")
        )
        ratio = (other["native_size"][0] / other["native_size"][1]) / (
            first["native_size"][0] / first["native_size"][1]
        )
        if not same or abs(ratio - 1) > ASPECT_TOLERANCE:
            return None
    return first


# ----------------------------------------------------------------------------------------------
# What monopp.infer uses


@dataclass(frozen=True)
class CameraChoice:
    """The camera of a run and where each part came from.

    Attributes:
        camera: The intrinsics of the input frames.
        camera_height: Camera height above the road in metres.
        height_source: Where the height came from (``--camera-height``, ``camera file``,
            ``checkpoint camera``, ``checkpoint data.camera_height``).
        pitch_deg: Camera pitch in degrees (positive = looking down).
        roll_deg: Camera roll in degrees.
        warning: A warning for the console (KITTI's K assumed), or None.
    """

    camera: CameraSetup
    camera_height: float
    height_source: str
    pitch_deg: float
    roll_deg: float
    warning: str | None = None


def choose_camera(
    given: CameraSetup | None,
    file_values: dict[str, float | None],
    checkpoint_camera: dict[str, Any] | None,
    data: Any,
    camera_height: float | None = None,
    pitch_deg: float | None = None,
    roll_deg: float | None = None,
) -> CameraChoice:
    """The camera of a run: the given one, else the checkpoint's, else KITTI's (module doc).

    Args:
        given: Intrinsics from ``--intrinsics`` or ``--fx/--fy/--cx/--cy``; None = none given.
        file_values: The camera file's {"camera_height", "pitch_deg", "roll_deg"} (None where
            absent; empty without a camera file).
        checkpoint_camera: The checkpoint's camera entry (``model.training_camera``) or None.
        data: The checkpoint's data config (``cfg.data``).
        camera_height: ``--camera-height`` or None.
        pitch_deg: ``--pitch`` or None.
        roll_deg: ``--roll`` or None.

    Returns:
        The :class:`CameraChoice`.

    Raises:
        DataError: A malformed camera entry in the checkpoint.
    """
    stored = checkpoint_camera or {}
    warning = None
    camera = given
    if camera is None and checkpoint_camera is not None:
        camera = CameraSetup.from_checkpoint(checkpoint_camera)
    if camera is None:
        camera = CameraSetup.fallback_kitti()
        warning = (
            "no intrinsics given (--intrinsics FILE or --fx/--fy/--cx/--cy): assuming "
            "KITTI's normalised K (fx 0.58 W, fy 1.92 H, cx 0.5 W, cy 0.5 H) scaled to "
            f"each frame (checkpoint trained on '{data.dataset}', data.intrinsics="
            f"{data.intrinsics}); depth and point clouds are only metric for such a camera"
        )
        if data.dataset == "folder":
            warning += (
                "; this checkpoint stores no camera of its own (saved before checkpoints "
                "carried one, or trained on several cameras): pass the camera file it was "
                f"trained with, e.g. --intrinsics {Path(data.data_path) / 'camera.yaml'}"
            )

    def pick(flag: float | None, flag_name: str, key: str, config_name: str) -> tuple:
        options = (
            (flag, flag_name),
            (file_values.get(key), "camera file"),
            (stored.get(key), "checkpoint camera"),
            (getattr(data, config_name), f"checkpoint data.{config_name}"),
        )
        return next((float(v), source) for v, source in options if v is not None)

    height, height_source = pick(camera_height, "--camera-height", "camera_height", "camera_height")
    pitch, _ = pick(pitch_deg, "--pitch", "pitch_deg", "camera_pitch_deg")
    roll, _ = pick(roll_deg, "--roll", "roll_deg", "camera_roll_deg")
    return CameraChoice(camera, height, height_source, pitch, roll, warning)
