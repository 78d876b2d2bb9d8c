"""KITTI raw (synced + rectified) loader, PROTOCOL.md section A.

Layout (``data_path`` = the folder holding the date folders)::

    <data_path>/<date>/calib_cam_to_cam.txt              P_rect_02 / P_rect_03 (intrinsics="calib")
    <data_path>/<date>/<drive>/image_02/data/%010d.png   left colour camera (side l / 2)
    <data_path>/<date>/<drive>/image_03/data/%010d.png   right colour camera (side r / 3)

Optional files, used when present (the synthetic world writes all of them):

    <drive>/camera.json (or <date>/camera.json)   camera height (m), pitch_deg, roll_deg and K
                                                  in pixels: overrides the configured camera
                                                  and switches K to the calibration
    <drive>/poses.txt                             per frame the 12 numbers of the 3x4
                                                  camera-to-world matrix -> ``poses_gt``
    <drive>/dynamic_mask/%010d.png                uint8 0/255 moving objects -> ``dynamic_mask``
    <drive>/proj_depth/groundtruth/image_02/%010d.png
                                                  uint16 metres * 256 -> ``depth_gt`` (mode
                                                  "test", or ``load_depth=True``)

Poses and dynamic masks describe camera 2; they are used only for left-camera lines.
Intrinsics: "fixed" = the normalised K (0.58, 1.92, 0.5, 0.5) for every image (monodepth2),
"calib" = P_rect_0{2,3} of the date's calib_cam_to_cam.txt, scaled from the native image size.
Temporal neighbours are frame +- offset in the same drive; a missing one is an error naming the
file and the split line (no black stand-in images).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from monopp.batch import Sample
from monopp.data.images import DataError, load_depth_png, load_mask_png, load_rgb
from monopp.data.splits import KittiItem, parse_kitti_split
from monopp.data.transforms import Augmentation, make_sample
from monopp.geometry import Intrinsics
from monopp.geometry.two_view import TwoViewPoses, TwoViewSettings

__all__ = [
    "KITTI_NORMALIZED_K",
    "KittiRawDataset",
    "read_calib_file",
    "read_camera_json",
    "read_poses",
    "relative_pose",
]

KITTI_NORMALIZED_K = (0.58, 1.92, 0.5, 0.5)
"""monodepth2's fixed normalised KITTI intrinsics (fx / W, fy / H, cx / W, cy / H)."""

_NUMERIC = set("0123456789.e+- ")
MODES = ("train", "val", "test")


def read_calib_file(path: str | Path) -> dict[str, Any]:
    """Parse a KITTI calibration text file of ``key: values`` lines (PROTOCOL C.1 step 1).

    A value becomes a float64 array only if every character is in ``0123456789.e+-`` or a
    space (so ``calib_time: 09-Jan-2012 13:57:47`` stays a string).

    Args:
        path: The calibration file.

    Returns:
        {key: float64 array or string}.

    Raises:
        DataError: The file is missing.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"missing calibration file {path}")
    out: dict[str, Any] = {}
    for line in path.read_text().splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            continue
        value = value.strip()
        if value and set(value) <= _NUMERIC:
            try:
                out[key.strip()] = np.array([float(v) for v in value.split()], dtype=np.float64)
                continue
            except ValueError:
                pass
        out[key.strip()] = value
    return out


def read_camera_json(path: str | Path) -> dict[str, Any]:
    """Read a per-drive ``camera.json`` (camera height, pitch, roll, K).

    Keys: ``height`` (metres, also accepted as ``camera_height``), ``pitch_deg``, ``roll_deg``
    (default 0), optional ``K`` (3x3 pixels) with ``width`` / ``height_px`` (the image size
    it refers to).

    Args:
        path: The json file.

    Returns:
        {"camera_height", "pitch_deg", "roll_deg", "K" (3x3 array or None), "size" ((W, H) or
        None)}.

    Raises:
        DataError: Unreadable json or no camera height.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise DataError(f"unreadable camera file {path}: {error}") from error
    height = data.get("camera_height", data.get("height"))
    if not isinstance(height, (int, float)) or height <= 0:
        raise DataError(f"camera file {path} has no positive 'height' (camera height in m)")
    K = data.get("K")
    size = None
    if K is not None:
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise DataError(f"camera file {path}: K must be 3x3, got shape {K.shape}")
        if "width" in data and "height_px" in data:
            size = (int(data["width"]), int(data["height_px"]))
    return {
        "camera_height": float(height),
        "pitch_deg": float(data.get("pitch_deg", 0.0)),
        "roll_deg": float(data.get("roll_deg", 0.0)),
        "K": K,
        "size": size,
    }


def read_poses(path: str | Path) -> np.ndarray:
    """Read ``poses.txt``: per line (= frame) the 12 row-major numbers of a 3x4 matrix.

    Args:
        path: The poses file.

    Returns:
        [F,4,4] float64 camera-to-world matrices T_world_cam, frame k in row k.

    Raises:
        DataError: A line without exactly 12 numbers (named with its line number).
    """
    path = Path(path)
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        try:
            values = [float(v) for v in line.split()]
        except ValueError as error:
            raise DataError(f"{path}:{number}: not a number ({error})") from error
        if len(values) != 12:
            raise DataError(f"{path}:{number}: expected 12 numbers, got {len(values)}")
        rows.append(values)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    if rows:
        poses[:, :3, :] = np.asarray(rows, dtype=np.float64).reshape(-1, 3, 4)
    return poses


def relative_pose(T_world_src: np.ndarray, T_world_tgt: np.ndarray) -> np.ndarray:
    """T_src_tgt = inv(T_world_src) @ T_world_tgt (maps target-frame points to the source).

    Args:
        T_world_src: 4x4 camera-to-world matrix of the source frame.
        T_world_tgt: 4x4 camera-to-world matrix of the target frame.

    Returns:
        The 4x4 relative pose.
    """
    R, t = T_world_src[:3, :3], T_world_src[:3, 3]
    inv = np.eye(4)
    inv[:3, :3] = R.T
    inv[:3, 3] = -R.T @ t
    return inv @ T_world_tgt


class KittiRawDataset(Dataset):
    """KITTI raw frames (target + temporal sources) as :class:`monopp.batch.Sample` objects.

    Args:
        data_path: Root folder holding the date folders.
        split_file: Split file with ``folder frame side`` lines.
        height: Training height in pixels.
        width: Training width in pixels.
        source_frames: Temporal offsets of the sources (ignored in mode "test").
        mode: "train" (augmented), "val" (no augmentation) or "test" (target only, GT depth).
        image_ext: "png" or "jpg".
        intrinsics: "fixed" (normalised KITTI K) or "calib" (calib_cam_to_cam.txt).
        camera_height: Camera height in metres (unless a camera.json gives it).
        camera_pitch_deg: Camera pitch in degrees (unless a camera.json gives it).
        camera_roll_deg: Camera roll in degrees (unless a camera.json gives it).
        flip_prob: Flip probability (mode "train").
        color_jitter_prob: Colour-jitter probability (mode "train").
        brightness: Jitter brightness strength.
        contrast: Jitter contrast strength.
        saturation: Jitter saturation strength.
        hue: Jitter hue strength.
        load_depth: Read ``proj_depth/groundtruth`` depth when present (default: mode "test").
        two_view: Also estimate each source's two-view pose (``Sample.pose_prior``, for
            ``schedule.<stage>.prior``) with these settings; None = not estimated.
    """

    def __init__(
        self,
        data_path: str | Path,
        split_file: str | Path,
        height: int = 192,
        width: int = 640,
        source_frames: Sequence[int] = (-1, 1),
        mode: str = "train",
        image_ext: str = "png",
        intrinsics: str = "fixed",
        camera_height: float = 1.65,
        camera_pitch_deg: float = 0.0,
        camera_roll_deg: float = 0.0,
        flip_prob: float = 0.5,
        color_jitter_prob: float = 0.5,
        brightness: float = 0.2,
        contrast: float = 0.2,
        saturation: float = 0.2,
        hue: float = 0.1,
        load_depth: bool | None = None,
        two_view: TwoViewSettings | None = None,
    ):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if intrinsics not in ("fixed", "calib"):
            raise ValueError(f"intrinsics must be 'fixed' or 'calib', got {intrinsics!r}")
        self.data_path = Path(data_path)
        self.split_file = Path(split_file)
        self.items: list[KittiItem] = parse_kitti_split(split_file)
        self.height, self.width = int(height), int(width)
        self.mode = mode
        self.source_frames = () if mode == "test" else tuple(int(o) for o in source_frames)
        if 0 in self.source_frames:
            raise ValueError("source_frames must not contain 0 (the target)")
        self.two_view = None if two_view is None or mode == "test" else TwoViewPoses(two_view)
        self.image_ext = image_ext.lstrip(".")
        self.intrinsics = intrinsics
        self.camera = (float(camera_height), float(camera_pitch_deg), float(camera_roll_deg))
        self.augment = dict(
            flip_prob=flip_prob,
            color_jitter_prob=color_jitter_prob,
            brightness=brightness,
            contrast=contrast,
            saturation=saturation,
            hue=hue,
        )
        self.load_depth = mode == "test" if load_depth is None else bool(load_depth)
        self._calib: dict[str, dict[str, Any]] = {}
        self._camera_json: dict[str, dict[str, Any] | None] = {}
        self._poses: dict[str, np.ndarray | None] = {}

    def __len__(self) -> int:
        return len(self.items)

    # -- paths ---------------------------------------------------------------------------------

    def image_path(self, item: KittiItem, frame: int) -> Path:
        """The image file of ``frame`` in the drive and camera of ``item``."""
        return (
            self.data_path
            / item.folder
            / f"image_0{item.camera}"
            / "data"
            / f"{frame:010d}.{self.image_ext}"
        )

    def depth_path(self, item: KittiItem) -> Path:
        """The projected ground-truth depth PNG of the item's frame."""
        return (
            self.data_path
            / item.folder
            / "proj_depth"
            / "groundtruth"
            / f"image_0{item.camera}"
            / f"{item.frame:010d}.png"
        )

    def required_files(self, index: int) -> list[tuple[str, Path]]:
        """The files item ``index`` needs: [("target" | "source -1" | ..., path)]."""
        item = self.items[index]
        files = [("target", self.image_path(item, item.frame))]
        for offset in self.source_frames:
            files.append((f"source {offset:+d}", self.image_path(item, item.frame + offset)))
        return files

    # -- per-drive metadata (cached per worker) -------------------------------------------------

    def _calibration(self, item: KittiItem) -> dict[str, Any]:
        date = item.date
        if date not in self._calib:
            self._calib[date] = read_calib_file(self.data_path / date / "calib_cam_to_cam.txt")
        return self._calib[date]

    def _camera_file(self, item: KittiItem) -> dict[str, Any] | None:
        if item.folder not in self._camera_json:
            found = None
            for folder in (self.data_path / item.folder, self.data_path / item.date):
                if (folder / "camera.json").is_file():
                    found = read_camera_json(folder / "camera.json")
                    break
            self._camera_json[item.folder] = found
        return self._camera_json[item.folder]

    def _drive_poses(self, item: KittiItem) -> np.ndarray | None:
        if item.folder not in self._poses:
            path = self.data_path / item.folder / "poses.txt"
            self._poses[item.folder] = read_poses(path) if path.is_file() else None
        return self._poses[item.folder]

    def native_intrinsics(self, item: KittiItem, size: tuple[int, int]) -> Intrinsics:
        """Intrinsics of the item's camera at the native image size ``size`` = (W, H)."""
        width, height = size
        camera = self._camera_file(item)
        if self.intrinsics == "fixed" and camera is None:
            return Intrinsics.from_normalized(*KITTI_NORMALIZED_K, height=height, width=width)
        calib_path = self.data_path / item.date / "calib_cam_to_cam.txt"
        if calib_path.is_file() or camera is None or camera["K"] is None:
            calib = self._calibration(item)
            key = f"P_rect_0{item.camera}"
            if key not in calib:
                raise DataError(f"{calib_path} has no {key} (needed by {item.line.where})")
            P, ref = calib[key], calib.get(f"S_rect_0{item.camera}")
            if not isinstance(P, np.ndarray) or P.size != 12:
                raise DataError(
                    f"{calib_path}: {key} must hold 12 numbers (3x4), got {str(P)[:60]!r} "
                    f"(needed by {item.line.where})"
                )
            if ref is not None and (not isinstance(ref, np.ndarray) or ref.size != 2):
                raise DataError(
                    f"{calib_path}: S_rect_0{item.camera} must hold 2 numbers (width height), "
                    f"got {str(ref)[:60]!r} (needed by {item.line.where})"
                )
            K = P.reshape(3, 4)[:, :3]
            ref_size = (int(round(ref[0])), int(round(ref[1]))) if ref is not None else size
        else:
            K, ref_size = camera["K"], camera["size"] or size
        K = torch.as_tensor(K, dtype=torch.float64)[None]
        return Intrinsics(K, ref_size[1], ref_size[0]).scaled(height, width).to(dtype=torch.float32)

    def camera_pose(self, item: KittiItem) -> tuple[float, float, float]:
        """(camera height m, pitch deg, roll deg) of the item: camera.json or the settings."""
        camera = self._camera_file(item)
        if camera is None:
            return self.camera
        return camera["camera_height"], camera["pitch_deg"], camera["roll_deg"]

    # -- loading -------------------------------------------------------------------------------

    def _load_frame(self, item: KittiItem, offset: int):
        frame = item.frame + offset
        where = item.line.where + f" {item.line.text!r}"
        if frame < 0:
            raise DataError(f"frame {frame} (offset {offset:+d}) does not exist: needed by {where}")
        return load_rgb(self.image_path(item, frame), where)

    def __getitem__(self, index: int) -> Sample:
        item = self.items[index]
        offsets = (0, *self.source_frames)
        frames = {o: self._load_frame(item, o) for o in offsets}
        size = frames[0].size
        for o, img in frames.items():
            if img.size != size:
                raise DataError(
                    f"{self.image_path(item, item.frame + o)} is {img.size[0]}x"
                    f"{img.size[1]}, its target {size[0]}x{size[1]} "
                    f"({item.line.where})"
                )
        K = self.native_intrinsics(item, size)
        camera_height, pitch, roll = self.camera_pose(item)

        poses_gt = dynamic = depth = None
        left = item.camera == 2
        poses = self._drive_poses(item) if left else None
        if poses is not None and self.source_frames:
            last = item.frame + max(self.source_frames)
            if last >= len(poses):
                raise DataError(
                    f"{self.data_path / item.folder / 'poses.txt'} has {len(poses)} lines, "
                    f"frame {last} needs line {last + 1} (needed by {item.line.where})"
                )
            poses_gt = {
                o: relative_pose(poses[item.frame + o], poses[item.frame])
                for o in self.source_frames
            }
        mask_path = self.data_path / item.folder / "dynamic_mask" / f"{item.frame:010d}.png"
        if left and mask_path.is_file():
            dynamic = load_mask_png(mask_path, item.line.where)
        if self.load_depth and self.depth_path(item).is_file():
            depth = load_depth_png(self.depth_path(item), item.line.where)

        aug = Augmentation.draw(**self.augment) if self.mode == "train" else Augmentation()
        return make_sample(
            frames,
            K,
            self.height,
            self.width,
            camera_height,
            pitch,
            roll,
            aug,
            name=item.line.text,
            depth_gt=depth,
            poses_gt=poses_gt,
            dynamic_mask=dynamic,
            pose_prior=self.two_view and self.two_view(item.line.text, frames, K.K[0]),
        )
