"""Your own driving video: folders of frames or video files + intrinsics + camera height.

Layout (``data_path`` = the root)::

    <data_path>/camera.yaml               intrinsics and camera pose for every sequence
    <data_path>/drive_a/000000.jpg ...    a sequence = a folder of frames, in sorted name order
    <data_path>/drive_a/camera.yaml       (optional) this sequence's own camera file
    <data_path>/dashcam.mp4               a sequence = a video file (read with OpenCV)
    <data_path>/dashcam.yaml              (optional) this video's own camera file

Split lines are ``SEQUENCE FRAME``: SEQUENCE the folder or video relative to the root (``.``
for frames directly in the root), FRAME the 0-based position in the sorted frame list (or the
frame number in the video). Write them with the tool of this module::

    python -m monopp.data.folder --data-path DIR --out splits/mine/train_files.txt
        --stride 2 --min-diff 0.01 --val-out splits/mine/val_files.txt --val-fraction 0.1

which skips the first and last frames (targets need every source), keeps every ``stride``-th
frame and drops near-static frames: a frame whose mean absolute difference to any of its source
frames (grey thumbnails 64 px wide, intensities in [0, 1]) is below ``min_diff``.

Camera file (yaml or json)::

    fx: 960.0          # K: pixels of an image_width x image_height frame (default: the frames'
    fy: 960.0          # size), or fractions (fx, cx of the width; fy, cy of the height) with
    cx: 640.0          # normalized: true. "K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]" works too;
    cy: 360.0          # a bare 3x3 list (manydepth's json) is normalised.
    image_width: 1280
    image_height: 720
    camera_height: 1.5 # metres above the road (optional: else the configured data.camera_height)
    pitch_deg: 0.0     # optional, positive = looking down
    roll_deg: 0.0      # optional

Normalised values use the pixel-centre convention of :meth:`Intrinsics.from_normalized`
(cx_pixels = cx * W - 0.5).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from PIL import Image
from torch.utils.data import Dataset

from monopp.batch import Sample
from monopp.data.images import IMAGE_EXTENSIONS, DataError, load_rgb
from monopp.data.splits import KittiItem, parse_kitti_split, write_split
from monopp.data.transforms import Augmentation, make_sample
from monopp.geometry import Intrinsics
from monopp.geometry.two_view import TwoViewPoses, TwoViewSettings
from monopp.utils.cli import OneLineParser

__all__ = [
    "VIDEO_EXTENSIONS",
    "FolderDataset",
    "find_sequences",
    "frame_differences",
    "main",
    "make_split",
    "read_camera_file",
    "select_frames",
]

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv")
"""File name endings read as videos (compared lower-case)."""

CAMERA_NAMES = ("camera.yaml", "camera.yml", "camera.json")
PROG = "monopp.data.folder"


def is_video(path: Path) -> bool:
    """Whether ``path`` is a video file by its extension."""
    return path.is_file() and path.suffix.lower() in VIDEO_EXTENSIONS


def list_frames(folder: Path) -> list[Path]:
    """The image files of a folder in sorted name order."""
    return sorted(
        p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS
    )


def read_camera_file(path: str | Path) -> dict[str, Any]:
    """Read a camera file (yaml or json, see the module docstring).

    Args:
        path: The file.

    Returns:
        {"K": 3x3 float64, "normalized": bool, "size": (W, H) or None,
        "camera_height", "pitch_deg", "roll_deg": float or None}.

    Raises:
        DataError: Unreadable file or missing / malformed intrinsics (the message names it).
    """
    path = Path(path)
    try:
        text = path.read_text()
        data = json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
    except (OSError, ValueError, yaml.YAMLError) as error:
        raise DataError(f"unreadable camera file {path}: {error}") from error
    if isinstance(data, list):
        data = {"K": data, "normalized": True}
    if not isinstance(data, dict):
        raise DataError(f"camera file {path} must hold a mapping (fx, fy, cx, cy, ...)")
    try:
        if "K" in data:
            K = np.asarray(data["K"], dtype=np.float64)
            if K.shape == (4, 4):
                K = K[:3, :3]
            if K.shape != (3, 3):
                raise DataError(f"camera file {path}: K must be 3x3, got shape {K.shape}")
        else:
            missing = [k for k in ("fx", "fy", "cx", "cy") if k not in data]
            if missing:
                raise DataError(f"camera file {path} lacks {', '.join(missing)} (or K)")
            K = np.array(
                [[data["fx"], 0.0, data["cx"]], [0.0, data["fy"], data["cy"]], [0.0, 0.0, 1.0]],
                dtype=np.float64,
            )
        size = None
        if "image_width" in data or "image_height" in data:
            size = (int(data["image_width"]), int(data["image_height"]))
        out = {"K": K, "normalized": bool(data.get("normalized", False)), "size": size}
        for key in ("camera_height", "pitch_deg", "roll_deg"):
            out[key] = None if data.get(key) is None else float(data[key])
    except (KeyError, TypeError, ValueError) as error:
        raise DataError(f"camera file {path}: malformed value ({error!r})") from error
    if out["camera_height"] is not None and out["camera_height"] <= 0:
        raise DataError(f"camera file {path}: camera_height must be > 0 metres")
    return out


class _Video:
    """Random access to the frames of a video file (one OpenCV capture, reopened lazily)."""

    def __init__(self, path: Path):
        self.path = path
        self._capture = None

    def _open(self):
        import cv2

        if self._capture is None:
            capture = cv2.VideoCapture(str(self.path))
            if not capture.isOpened():
                raise DataError(f"cannot open video {self.path}")
            self._capture = capture
        return self._capture

    def __len__(self) -> int:
        import cv2

        return int(self._open().get(cv2.CAP_PROP_FRAME_COUNT))

    def read(self, first: int, count: int, where: str) -> list[Image.Image]:
        import cv2

        capture = self._open()
        if int(capture.get(cv2.CAP_PROP_POS_FRAMES)) != first:
            capture.set(cv2.CAP_PROP_POS_FRAMES, first)
        frames = []
        for k in range(count):
            ok, bgr = capture.read()
            if not ok:
                raise DataError(f"video {self.path} has no frame {first + k} (needed by {where})")
            frames.append(Image.fromarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
        return frames

    def __getstate__(self):
        return {"path": self.path, "_capture": None}


class FolderDataset(Dataset):
    """Frames of your own folders / videos as :class:`monopp.batch.Sample` objects.

    Args:
        data_path: The root folder.
        split_file: Split file with ``sequence frame`` lines.
        height: Training height in pixels.
        width: Training width in pixels.
        source_frames: Temporal offsets of the sources (ignored in mode "test").
        mode: "train" (augmented), "val" or "test" (target only).
        camera_file: Camera file for every sequence (default: searched, see the module).
        camera_height: Camera height in metres when the camera file has none.
        camera_pitch_deg: Pitch in degrees when the camera file has none.
        camera_roll_deg: Roll in degrees when the camera file has none.
        flip_prob: Flip probability (mode "train").
        color_jitter_prob: Colour-jitter probability (mode "train").
        brightness: Jitter brightness strength.
        contrast: Jitter contrast strength.
        saturation: Jitter saturation strength.
        hue: Jitter hue strength.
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
        camera_file: str | Path | None = None,
        camera_height: float = 1.65,
        camera_pitch_deg: float = 0.0,
        camera_roll_deg: float = 0.0,
        flip_prob: float = 0.5,
        color_jitter_prob: float = 0.5,
        brightness: float = 0.2,
        contrast: float = 0.2,
        saturation: float = 0.2,
        hue: float = 0.1,
        two_view: TwoViewSettings | None = None,
    ):
        if mode not in ("train", "val", "test"):
            raise ValueError(f"mode must be 'train', 'val' or 'test', got {mode!r}")
        self.data_path = Path(data_path)
        self.split_file = Path(split_file)
        self.items: list[KittiItem] = parse_kitti_split(split_file, sides=False)
        self.height, self.width, self.mode = int(height), int(width), mode
        self.source_frames = () if mode == "test" else tuple(int(o) for o in source_frames)
        if 0 in self.source_frames:
            raise ValueError("source_frames must not contain 0 (the target)")
        self.camera_file = Path(camera_file) if camera_file is not None else None
        self.camera_default = (
            float(camera_height),
            float(camera_pitch_deg),
            float(camera_roll_deg),
        )
        self.augment = dict(
            flip_prob=flip_prob,
            color_jitter_prob=color_jitter_prob,
            brightness=brightness,
            contrast=contrast,
            saturation=saturation,
            hue=hue,
        )
        self.two_view = None if two_view is None or mode == "test" else TwoViewPoses(two_view)
        self._frames: dict[str, list[Path] | _Video] = {}
        self._cameras: dict[str, dict[str, Any]] = {}

    def __len__(self) -> int:
        return len(self.items)

    def sequence(self, item: KittiItem) -> list[Path] | _Video:
        """The frame list (folder) or video reader of an item's sequence."""
        if item.folder not in self._frames:
            path = self.data_path / item.folder
            if path.is_dir():
                self._frames[item.folder] = list_frames(path)
            elif is_video(path):
                self._frames[item.folder] = _Video(path)
            else:
                raise DataError(
                    f"sequence {path} is neither a folder of frames nor a video "
                    f"(needed by {item.line.where})"
                )
        return self._frames[item.folder]

    def camera_path(self, item: KittiItem) -> Path | None:
        """The camera file that applies to an item, or None."""
        if self.camera_file is not None:
            return self.camera_file
        path = self.data_path / item.folder
        candidates = (
            [path / name for name in CAMERA_NAMES]
            if path.is_dir()
            else [path.with_suffix(s) for s in (".yaml", ".yml", ".json")]
        )
        candidates += [self.data_path / name for name in CAMERA_NAMES]
        return next((c for c in candidates if c.is_file()), None)

    def camera(self, item: KittiItem) -> dict[str, Any]:
        """The parsed camera file of an item (cached)."""
        if item.folder not in self._cameras:
            path = self.camera_path(item)
            if path is None:
                raise DataError(
                    f"no camera file for sequence {self.data_path / item.folder}: "
                    f"write camera.yaml (fx, fy, cx, cy, ...) into "
                    f"{self.data_path} (needed by {item.line.where})"
                )
            self._cameras[item.folder] = read_camera_file(path)
        return self._cameras[item.folder]

    def required_files(self, index: int) -> list[tuple[str, Path]]:
        """The files item ``index`` needs (frames of a folder; the video itself)."""
        item = self.items[index]
        path = self.data_path / item.folder
        if not path.is_dir():
            return [("video", path)]
        frames = self.sequence(item)
        out = []
        for offset in (0, *self.source_frames):
            k = item.frame + offset
            role = "target" if offset == 0 else f"source {offset:+d}"
            out.append(
                (
                    role,
                    frames[k] if 0 <= k < len(frames) else path / f"<frame {k} of {len(frames)}>",
                )
            )
        return out

    def _load(self, item: KittiItem, offsets: Sequence[int]) -> dict[int, Image.Image]:
        where = f"{item.line.where} {item.line.text!r}"
        frames = self.sequence(item)
        wanted = [item.frame + o for o in offsets]
        if min(wanted) < 0:
            raise DataError(f"frame {min(wanted)} does not exist (needed by {where})")
        if isinstance(frames, _Video):
            first = min(wanted)
            images = frames.read(first, max(wanted) - first + 1, where)
            return {o: images[item.frame + o - first] for o in offsets}
        if max(wanted) >= len(frames):
            raise DataError(
                f"frame {max(wanted)} does not exist: {self.data_path / item.folder}"
                f" has {len(frames)} frames (needed by {where})"
            )
        return {o: load_rgb(frames[item.frame + o], where) for o in offsets}

    def native_intrinsics(self, item: KittiItem, size: tuple[int, int]) -> Intrinsics:
        """Intrinsics at the native frame size ``size`` = (W, H)."""
        cam = self.camera(item)
        width, height = size
        K = cam["K"]
        if cam["normalized"]:
            return Intrinsics.from_normalized(K[0, 0], K[1, 1], K[0, 2], K[1, 2], height, width)
        ref_w, ref_h = cam["size"] or size
        intrinsics = Intrinsics(torch.as_tensor(K, dtype=torch.float64)[None], ref_h, ref_w)
        return intrinsics.scaled(height, width).to(dtype=torch.float32)

    def __getitem__(self, index: int) -> Sample:
        item = self.items[index]
        frames = self._load(item, (0, *self.source_frames))
        intrinsics = self.native_intrinsics(item, frames[0].size)
        cam = self.camera(item)
        values = (cam["camera_height"], cam["pitch_deg"], cam["roll_deg"])
        height, pitch, roll = (
            d if v is None else v for v, d in zip(values, self.camera_default, strict=True)
        )
        aug = Augmentation.draw(**self.augment) if self.mode == "train" else Augmentation()
        return make_sample(
            frames,
            intrinsics,
            self.height,
            self.width,
            height,
            pitch,
            roll,
            aug,
            name=item.line.text,
            pose_prior=self.two_view and self.two_view(item.line.text, frames, intrinsics.K[0]),
        )


# ----------------------------------------------------------------------------------------------
# Split tool


def find_sequences(data_path: str | Path) -> list[str]:
    """Every sequence under a root: folders holding frames and video files, relative paths.

    Args:
        data_path: The root.

    Returns:
        Sorted relative paths (``.`` for frames directly in the root).
    """
    root = Path(data_path)
    out = []
    for path in sorted([root, *root.rglob("*")]):
        if path.is_dir() and any(
            p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file() for p in path.iterdir()
        ):
            out.append(path.relative_to(root).as_posix() or ".")
        elif is_video(path):
            out.append(path.relative_to(root).as_posix())
    return out


def _thumbnail(img: Image.Image, width: int) -> np.ndarray:
    img = img.convert("L")
    height = max(1, round(img.height * width / img.width))
    return (
        np.asarray(img.resize((width, height), Image.Resampling.BILINEAR), dtype=np.float32) / 255.0
    )


def sequence_thumbnails(path: Path, width: int = 64) -> np.ndarray:
    """Grey thumbnails [F,h,width] in [0, 1] of every frame of a folder or video."""
    thumbs = []
    if path.is_dir():
        for frame in list_frames(path):
            try:
                with Image.open(frame) as img:
                    img.draft("L", (width * 4, width * 4))
                    thumbs.append(_thumbnail(img, width))
            except (OSError, SyntaxError, ValueError) as error:
                # stop: a frame training cannot read either must not end up in the split
                raise DataError(
                    f"unreadable frame {frame}: {error} (replace or delete it, then rerun)"
                ) from error
    else:
        import cv2

        capture = cv2.VideoCapture(str(path))
        if not capture.isOpened():
            raise DataError(f"cannot open video {path}")
        while True:
            ok, bgr = capture.read()
            if not ok:
                break
            thumbs.append(_thumbnail(Image.fromarray(bgr[..., ::-1].copy()), width))
        capture.release()
    if not thumbs:
        raise DataError(f"sequence {path} has no frames")
    return np.stack(thumbs)


def frame_differences(thumbs: np.ndarray, offset: int) -> np.ndarray:
    """Mean |thumb[t] - thumb[t + offset]| per frame t (NaN where t + offset is outside)."""
    n = len(thumbs)
    out = np.full(n, np.nan)
    for t in range(max(0, -offset), min(n, n - offset)):
        out[t] = float(np.abs(thumbs[t] - thumbs[t + offset]).mean())
    return out


def select_frames(
    thumbs: np.ndarray,
    source_frames: Sequence[int] = (-1, 1),
    stride: int = 1,
    min_diff: float = 0.01,
) -> tuple[list[int], dict[str, int]]:
    """The target frames of a sequence (see the module docstring for the rules).

    Args:
        thumbs: [F,h,w] grey thumbnails in [0, 1].
        source_frames: Source offsets every target needs.
        stride: Keep every ``stride``-th candidate (counted from the first one).
        min_diff: Drop a frame whose mean absolute difference to any source is below this.

    Returns:
        (kept frame numbers, counts {"frames", "edge", "stride", "static", "kept"}).
    """
    n = len(thumbs)
    low, high = max(0, -min(source_frames)), n - 1 - max(0, max(source_frames))
    candidates = list(range(low, high + 1))
    strided = candidates[::stride]
    diffs = {o: frame_differences(thumbs, o) for o in source_frames}
    kept = [t for t in strided if all(diffs[o][t] >= min_diff for o in source_frames)]
    counts = {
        "frames": n,
        "edge": n - len(candidates),
        "stride": len(candidates) - len(strided),
        "static": len(strided) - len(kept),
        "kept": len(kept),
    }
    return kept, counts


def make_split(
    data_path: str | Path,
    sequences: Sequence[str] | None = None,
    source_frames: Sequence[int] = (-1, 1),
    stride: int = 1,
    min_diff: float = 0.01,
    val_fraction: float = 0.0,
    progress: bool = False,
) -> tuple[list[str], list[str], dict[str, dict[str, int]]]:
    """Split lines for own data.

    Args:
        data_path: The root folder.
        sequences: Relative sequence paths (default: every sequence under the root).
        source_frames: Source offsets every target needs.
        stride: Keep every ``stride``-th frame.
        min_diff: Near-static threshold (mean absolute grey difference in [0, 1]).
        val_fraction: Fraction of each sequence's kept frames (its last ones) for validation.
        progress: Show a progress bar.

    Returns:
        (train lines, val lines, per-sequence counts).
    """
    from tqdm import tqdm

    root = Path(data_path)
    sequences = list(sequences) if sequences else find_sequences(root)
    train, val, stats = [], [], {}
    for seq in tqdm(sequences, desc="sequences", disable=not progress):
        kept, counts = select_frames(
            sequence_thumbnails(root / seq), source_frames, stride, min_diff
        )
        n_val = int(round(len(kept) * val_fraction))
        cut = len(kept) - n_val
        train += [f"{seq} {t}" for t in kept[:cut]]
        val += [f"{seq} {t}" for t in kept[cut:]]
        stats[seq] = counts
    return train, val, stats



def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of the split tool."""
    parser = OneLineParser(
        prog=PROG, description="Write split files for your own folders of frames or videos."
    )
    parser.add_argument("--data-path", required=True, help="root folder of the sequences")
    parser.add_argument(
        "--sequence",
        action="append",
        default=[],
        help="a sequence (folder or video) relative to the root; repeatable "
        "(default: every one found)",
    )
    parser.add_argument("--out", required=True, help="train split file to write")
    parser.add_argument("--val-out", help="validation split file to write")
    parser.add_argument(
        "--val-fraction",
        type=float,
        default=0.0,
        help="fraction of each sequence's frames (its last ones) for validation",
    )
    parser.add_argument("--stride", type=int, default=1, help="keep every N-th frame")
    parser.add_argument(
        "--min-diff",
        type=float,
        default=0.01,
        help="drop frames whose mean grey difference to a source is below this",
    )
    parser.add_argument(
        "--source-frames",
        type=int,
        nargs="+",
        default=[-1, 1],
        help="source offsets each target needs (default: -1 1)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the split tool; returns the exit status (2 = usage error)."""
    args = build_parser().parse_args(argv)

    def usage(message: str) -> int:
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return 2

    root = Path(args.data_path)
    if not root.is_dir():
        return usage(f"--data-path {root} is not a folder")
    if args.stride < 1:
        return usage(f"--stride must be >= 1, got {args.stride}")
    if not 0.0 <= args.val_fraction < 1.0:
        return usage(f"--val-fraction must be in [0, 1), got {args.val_fraction}")
    if args.val_fraction > 0 and not args.val_out:
        return usage("--val-fraction needs --val-out")
    if 0 in args.source_frames:
        return usage("--source-frames must not contain 0 (the target)")
    for seq in args.sequence:
        if not (root / seq).exists():
            return usage(f"--sequence {root / seq} does not exist")
    sequences = args.sequence or find_sequences(root)
    if not sequences:
        return usage(f"no folders of frames or videos under {root}")
    try:
        train, val, stats = make_split(
            root,
            sequences,
            args.source_frames,
            args.stride,
            args.min_diff,
            args.val_fraction,
            progress=True,
        )
    except DataError as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 1
    for seq, c in stats.items():
        print(
            f"{seq}: {c['frames']} frames, {c['kept']} kept ({c['edge']} at the ends, "
            f"{c['stride']} by stride, {c['static']} near-static)"
        )
    print(f"wrote {write_split(args.out, train)} lines to {args.out}")
    if args.val_out:
        print(f"wrote {write_split(args.val_out, val)} lines to {args.val_out}")
    if not train:
        print(f"{PROG}: warning: no training frames kept", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
