"""Metric depth for images, folders of frames and videos: the machinery behind ``monopp.infer``.

Pipeline per frame: the RGB frame (any size) is resized to the model's training size with the
training resize (PIL LANCZOS, :func:`monopp.data.transforms.resize`), the student predicts
depth in metres there, and the depth is upsampled back to the frame's own size (bilinear,
pixel centres aligned). The intrinsics of the frame's own size describe the PLY; the same
camera scaled to the training size (:meth:`Intrinsics.scaled`) is used for the camera-height
check, which runs on the prediction at the training size:

    estimated height = median of N . X over the flat-road mask (:func:`flat_area_mask`)

of the predicted depth. A well-trained metric model gives estimated / configured close to 1;
a camera very unlike the training one (focal length, mounting height) shows up here first.

Outputs per frame ``<name>``: ``<name>_depth.npy`` (float32 metres, frame size),
``<name>_depth.png`` (uint16 millimetres, see :func:`depth_to_png_mm`), ``<name>_disp.png``
(colour-mapped disparity) and optionally ``<name>.ply`` (coloured camera-frame points). All
files are first written to a hidden staging folder inside the output folder and moved into
place only when every frame succeeded, so a failed run leaves nothing half-written.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from torch import Tensor
from tqdm import tqdm

from monopp.data.folder import VIDEO_EXTENSIONS, list_frames, read_camera_file
from monopp.data.images import IMAGE_EXTENSIONS, DataError, load_rgb
from monopp.data.kitti import KITTI_NORMALIZED_K
from monopp.data.transforms import resize, to_tensor
from monopp.geometry import Intrinsics, camera_height_from_depth, flat_area_mask, road_normal
from monopp.inference import DepthModel
from monopp.utils.pointcloud import DEFAULT_MAX_RANGE, depth_to_points, write_ply
from monopp.utils.visualize import colorize

__all__ = [
    "FALLBACK_INTRINSICS",
    "CameraSetup",
    "Frame",
    "FrameSource",
    "PlyOptions",
    "depth_to_png_mm",
    "estimate_camera_height",
    "format_summary",
    "height_statistics",
    "open_frames",
    "predict_batch",
    "run_inference",
    "staged_output",
    "write_frame_outputs",
]

FALLBACK_INTRINSICS = KITTI_NORMALIZED_K
"""KITTI's normalised (fx, fy, cx, cy): the camera of ``data.intrinsics: fixed`` checkpoints."""

MAX_PNG_DEPTH = 65.535
"""Largest depth a uint16 millimetre PNG holds (metres)."""


# ----------------------------------------------------------------------------------------------
# Camera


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
        fallback: True when no intrinsics were given and the checkpoint's camera is assumed.
    """

    K: np.ndarray
    normalized: bool
    reference_size: tuple[int, int] | None
    source: str
    fallback: bool = False

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise ValueError(f"{self.source}: K must be a finite 3x3 matrix")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise ValueError(f"{self.source}: fx and fy must be > 0, got {K[0, 0]}, {K[1, 1]}")
        if self.reference_size is not None and min(self.reference_size) < 1:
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

    def intrinsics(self, width: int, height: int) -> Intrinsics:
        """Float64 :class:`Intrinsics` (batch 1) of a ``width`` x ``height`` frame."""
        K = self.K
        if self.normalized:
            return Intrinsics.from_normalized(
                K[0, 0], K[1, 1], K[0, 2], K[1, 2], height, width, dtype=torch.float64
            )
        ref_w, ref_h = self.reference_size or (width, height)
        base = Intrinsics(torch.as_tensor(K, dtype=torch.float64)[None].clone(), ref_h, ref_w)
        return base if (ref_w, ref_h) == (width, height) else base.scaled(height, width)


# ----------------------------------------------------------------------------------------------
# Input frames


@dataclass
class Frame:
    """One input frame.

    Attributes:
        name: output file stem.
        image: the frame, 8-bit RGB.
        source: the file it came from (``VIDEO#k`` for frame k of a video).
    """

    name: str
    image: Image.Image
    source: str


class FrameSource:
    """The frames of an image file, a folder of images or a video, in order.

    Build with :func:`open_frames`; iterate once; use as a context manager (closes a video).
    """

    def __init__(
        self,
        path: Path,
        kind: str,
        total: int | None,
        files: Sequence[Path] = (),
        names: Sequence[str] = (),
        capture: Any = None,
        first: np.ndarray | None = None,
        every: int = 1,
    ):
        self.path, self.kind, self.total = path, kind, total
        self._files, self._names = list(files), list(names)
        self._capture, self._first, self.every = capture, first, every

    def __iter__(self) -> Iterator[Frame]:
        if self.kind != "video":
            for path, name in zip(self._files, self._names, strict=True):
                yield Frame(name, load_rgb(path), str(path))
            return
        yield self._video_frame(0, self._first)
        self._first = None
        index = 0
        while True:
            index += 1
            if index % self.every:
                if not self._capture.grab():
                    break
                continue
            ok, bgr = self._capture.read()
            if not ok:
                break
            yield self._video_frame(index, bgr)

    def _video_frame(self, index: int, bgr: np.ndarray) -> Frame:
        rgb = np.ascontiguousarray(bgr[..., ::-1])
        return Frame(f"{self.path.stem}_{index:06d}", Image.fromarray(rgb), f"{self.path}#{index}")

    def close(self) -> None:
        """Release the video capture (if any)."""
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _unique_names(files: Sequence[Path]) -> list[str]:
    """File stems, or the full file name (dots to underscores) where stems collide."""
    stems = [f.stem for f in files]
    return [f.name.replace(".", "_") if stems.count(f.stem) > 1 else f.stem for f in files]


def open_frames(path: str | Path, every: int = 1) -> FrameSource:
    """Open an image file, a folder of images or a video file, checking it is readable.

    An image file is decoded now; a folder must hold at least one image (its images are
    decoded when read); a video must open and yield a first frame.

    Args:
        path: The input.
        every: Keep every ``every``-th frame (of a folder or a video; 1 = all).

    Returns:
        The :class:`FrameSource`.

    Raises:
        DataError: Missing or unreadable input (the message names the path).
    """
    path = Path(path)
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    if path.is_dir():
        files = list_frames(path)[::every]
        if not files:
            raise DataError(f"input folder {path} holds no images ({', '.join(IMAGE_EXTENSIONS)})")
        return FrameSource(path, "folder", len(files), files, _unique_names(files))
    if not path.exists():
        raise DataError(f"input {path} does not exist")
    if not path.is_file():
        raise DataError(f"input {path} is neither a file nor a folder")
    if path.suffix.lower() in VIDEO_EXTENSIONS:
        import cv2

        capture = cv2.VideoCapture(str(path))
        ok, first = capture.read() if capture.isOpened() else (False, None)
        if not ok:
            capture.release()
            raise DataError(f"cannot open video {path} (OpenCV reads no frame from it)")
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        total = math.ceil(count / every) if count > 0 else None
        return FrameSource(path, "video", total, capture=capture, first=first, every=every)
    try:
        load_rgb(path)
    except DataError as error:
        raise DataError(
            f"unreadable input {path}: not an image or a video "
            f"({', '.join(VIDEO_EXTENSIONS)}): {error}"
        ) from None
    return FrameSource(path, "image", 1, [path], [path.stem])


# ----------------------------------------------------------------------------------------------
# Prediction


def predict_batch(
    model: DepthModel, images: Sequence[Image.Image]
) -> tuple[list[np.ndarray], Tensor]:
    """Metric depth for a batch of frames of any sizes.

    Args:
        model: The student (eval mode) on its device.
        images: RGB frames (sizes may differ).

    Returns:
        The depth of each frame at its own size ([H,W] float32 metres, bilinear upsampling
        from the training size) and the raw prediction [B,1,h,w] at the training size
        (float32, on the CPU).
    """
    device = next(model.parameters()).device
    batch = torch.stack([to_tensor(resize(img, model.height, model.width)) for img in images])
    with torch.inference_mode():
        depth = model(batch.to(device)).float()
        out = []
        for k, img in enumerate(images):
            width, height = img.size
            d = depth[k : k + 1]
            if (height, width) != tuple(d.shape[-2:]):
                d = F.interpolate(d, size=(height, width), mode="bilinear", align_corners=False)
            out.append(d[0, 0].cpu().numpy().astype(np.float32))
    return out, depth.cpu()


def estimate_camera_height(
    depth: Tensor, K: Tensor, normal: Tensor, camera_height: float
) -> np.ndarray:
    """Camera height implied by each depth map: median N . X over its flat-road mask.

    Args:
        depth: [B,1,H,W] depth in metres (<= 0 = unknown).
        K: [B,3,3] intrinsics of the ``H`` x ``W`` depth maps.
        normal: [B,3] or [3] road normal (camera towards road).
        camera_height: the configured height, which the flat-area mask's gamma test uses.

    Returns:
        [B] float64 heights in metres, NaN where the mask holds no pixel.
    """
    depth = depth.detach().cpu()
    K = torch.as_tensor(K).to(depth.dtype).reshape(-1, 3, 3).expand(depth.shape[0], 3, 3)
    normal = torch.as_tensor(normal).to(depth.dtype).reshape(-1, 3).expand(depth.shape[0], 3)
    mask = flat_area_mask(depth, K, normal, float(camera_height))
    return camera_height_from_depth(depth, K, normal, mask).double().numpy()


# ----------------------------------------------------------------------------------------------
# Output files


@dataclass(frozen=True)
class PlyOptions:
    """How point clouds are written.

    Attributes:
        binary: binary little-endian (else ascii).
        max_range: skip points farther than this from the camera (metres); None = keep all.
        stride: keep every ``stride``-th pixel row and column.
    """

    binary: bool = True
    max_range: float | None = DEFAULT_MAX_RANGE
    stride: int = 1


def depth_to_png_mm(depth: np.ndarray) -> np.ndarray:
    """Depth in metres as uint16 millimetres: round(depth * 1000).

    0 = invalid (depth <= 0 or not finite); depths over 65.535 m saturate at 65535.
    """
    depth = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(depth) & (depth > 0)
    mm = np.rint(np.where(valid, np.minimum(depth, MAX_PNG_DEPTH), 0.0) * 1000.0)
    return mm.astype(np.uint16)


def _disparity_rgb(depth: np.ndarray) -> np.ndarray:
    depth_t = torch.from_numpy(np.asarray(depth, dtype=np.float32))
    valid = torch.isfinite(depth_t) & (depth_t > 0)
    disp = torch.where(valid, 1.0 / depth_t.clamp(min=1e-6), torch.full_like(depth_t, math.nan))
    rgb = colorize(disp).permute(1, 2, 0).numpy()
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


def write_frame_outputs(
    folder: str | Path,
    name: str,
    image: Image.Image,
    depth: np.ndarray,
    K: np.ndarray | Tensor,
    ply: PlyOptions | None = None,
) -> list[str]:
    """Write one frame's depth (npy + mm png), disparity png and optional PLY.

    Args:
        folder: Destination folder.
        name: File stem.
        image: The RGB frame (colours of the PLY); its size must equal the depth's.
        depth: [H,W] depth in metres.
        K: [3,3] intrinsics of the ``H`` x ``W`` frame.
        ply: Write ``<name>.ply`` with these options; None = no point cloud.

    Returns:
        The file names written (relative to ``folder``).
    """
    folder = Path(folder)
    depth = np.asarray(depth, dtype=np.float32)
    if image.size != (depth.shape[1], depth.shape[0]):
        raise ValueError(f"{name}: image {image.size} and depth {depth.shape} differ in size")
    files = [f"{name}_depth.npy", f"{name}_depth.png", f"{name}_disp.png"]
    np.save(folder / files[0], depth)
    Image.fromarray(depth_to_png_mm(depth)).save(folder / files[1])
    Image.fromarray(_disparity_rgb(depth)).save(folder / files[2])
    if ply is not None:
        cloud = depth_to_points(
            depth, K, np.asarray(image.convert("RGB")), max_range=ply.max_range, stride=ply.stride
        )
        write_ply(folder / f"{name}.ply", cloud.points, cloud.colors, binary=ply.binary)
        files.append(f"{name}.ply")
    return files


@contextmanager
def staged_output(folder: str | Path) -> Iterator[Path]:
    """A hidden staging folder inside ``folder`` whose files move into ``folder`` on success.

    On any exception the staging folder is deleted, and so are the folders this call created.

    Raises:
        DataError: ``folder`` exists and is not a folder, or cannot be created.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise DataError(f"output {folder} exists and is not a folder")
    created = [p for p in (folder, *folder.parents) if not p.exists()]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=".monopp-infer-", dir=folder))
    except OSError as error:
        raise DataError(f"cannot create output folder {folder}: {error}") from None
    try:
        yield stage
        for item in sorted(stage.iterdir()):
            os.replace(item, folder / item.name)
        stage.rmdir()
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        for path in created:  # deepest first
            try:
                path.rmdir()
            except OSError:
                break
        raise


# ----------------------------------------------------------------------------------------------
# The whole run


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def height_statistics(estimates: Sequence[float], configured: float) -> dict[str, Any]:
    """Mean / median estimated camera height and min / max ratio to the configured one.

    Args:
        estimates: Per-frame estimates in metres (NaN = no estimate).
        configured: The configured camera height in metres.

    Returns:
        {"configured", "frames_with_estimate", "mean", "median", "ratio_min",
        "ratio_max"}; the statistics are None when no frame has an estimate.
    """
    values = np.asarray([e for e in estimates if math.isfinite(e)], dtype=np.float64)
    stats: dict[str, Any] = {"configured": float(configured), "frames_with_estimate": len(values)}
    if len(values):
        ratio = values / configured
        stats.update(
            mean=float(values.mean()),
            median=float(np.median(values)),
            ratio_min=float(ratio.min()),
            ratio_max=float(ratio.max()),
        )
    else:
        stats.update(mean=None, median=None, ratio_min=None, ratio_max=None)
    return stats


def _batches(frames: FrameSource, size: int) -> Iterator[list[Frame]]:
    batch: list[Frame] = []
    for frame in frames:
        batch.append(frame)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


def run_inference(
    model: DepthModel,
    frames: FrameSource,
    camera: CameraSetup,
    output: str | Path,
    camera_height: float,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
    ply: PlyOptions | None = None,
    batch_size: int = 4,
    progress: bool = True,
    info: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Predict and write every frame, then ``summary.json``; all or nothing.

    Args:
        model: The student (eval mode) on its device.
        frames: The input frames.
        camera: Intrinsics of the input frames.
        output: Output folder (created if needed).
        camera_height: Configured camera height in metres (the check's reference).
        pitch_deg: Camera pitch in degrees (positive = looking down), for the road normal.
        roll_deg: Camera roll in degrees.
        ply: Write point clouds with these options; None = none.
        batch_size: Frames per forward pass.
        progress: Show a progress bar over frames.
        info: Extra entries for ``summary.json`` (checkpoint, settings).

    Returns:
        The summary (what ``summary.json`` holds).

    Raises:
        DataError: A frame cannot be read; nothing is left in ``output`` then.
    """
    output = Path(output)
    normal = road_normal(math.radians(pitch_deg), math.radians(roll_deg), dtype=torch.float64)
    records: list[dict[str, Any]] = []
    with staged_output(output) as stage:
        bar = tqdm(total=frames.total, desc="depth", unit="frame", disable=not progress)
        try:
            for batch in _batches(frames, batch_size):
                depths, raw = predict_batch(model, [f.image for f in batch])
                K_in = [camera.intrinsics(*f.image.size) for f in batch]
                K_model = torch.cat([k.scaled(model.height, model.width).K for k in K_in])
                heights = estimate_camera_height(raw, K_model, normal, camera_height)
                for frame, depth, K, h in zip(batch, depths, K_in, heights, strict=True):
                    files = write_frame_outputs(stage, frame.name, frame.image, depth, K.K[0], ply)
                    records.append(
                        {
                            "name": frame.name,
                            "source": frame.source,
                            "width": frame.image.size[0],
                            "height": frame.image.size[1],
                            "K": K.K[0].tolist(),
                            "files": files,
                            "camera_height": _finite_or_none(h),
                            "height_ratio": _finite_or_none(h / camera_height),
                        }
                    )
                bar.update(len(batch))
        finally:
            bar.close()
        summary = {
            **(info or {}),
            "input": str(frames.path),
            "input_kind": frames.kind,
            "output": str(output),
            "model_size": {"height": model.height, "width": model.width},
            "intrinsics": {"source": camera.source, "fallback": camera.fallback},
            "pitch_deg": float(pitch_deg),
            "roll_deg": float(roll_deg),
            "num_frames": len(records),
            "files": [name for r in records for name in r["files"]],
            "camera_height": {
                **height_statistics(
                    [
                        math.nan if r["camera_height"] is None else r["camera_height"]
                        for r in records
                    ],
                    camera_height,
                ),
                "per_frame": [r["camera_height"] for r in records],
            },
            "frames": records,
        }
        (stage / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def format_summary(summary: dict[str, Any], max_frames: int = 10) -> list[str]:
    """Human-readable lines for the end of a run.

    Args:
        summary: What :func:`run_inference` returned.
        max_frames: List per-frame heights when there are at most this many frames.

    Returns:
        The lines.
    """
    out = Path(summary["output"])
    hs = summary["camera_height"]
    n = summary["num_frames"]
    kinds = "depth .npy/.png, disparity .png" + (
        ", .ply" if any(f.endswith(".ply") for f in summary["files"]) else ""
    )
    source = summary.get("camera_height_source", "")
    lines = [
        f"wrote {n} frame{'s' * (n != 1)} to {out} ({kinds}) and {out / 'summary.json'}",
        f"camera height: configured {hs['configured']:.3f} m" + (f" ({source})" if source else ""),
    ]
    if hs["frames_with_estimate"]:
        lines += [
            f"  estimated from the predicted road (median N.X over the flat-area mask) in "
            f"{hs['frames_with_estimate']}/{n} frames: mean {hs['mean']:.3f} m, "
            f"median {hs['median']:.3f} m",
            f"  ratio estimated/configured: min {hs['ratio_min']:.3f}, max {hs['ratio_max']:.3f}",
        ]
    else:
        lines.append("  no frame has a flat road area in its prediction: no estimate")
    if n <= max_frames:
        for record in summary["frames"]:
            h = record["camera_height"]
            text = "n/a" if h is None else f"{h:.3f} m (ratio {record['height_ratio']:.3f})"
            lines.append(f"  {record['name']}: {text}")
    return lines
