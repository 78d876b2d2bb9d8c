"""The files ``monopp.infer`` writes per frame, and the staging that makes a run all or nothing.

Per frame ``<name>``: ``<name>_depth.npy`` (float32 metres, frame size), ``<name>_depth.png``
(uint16 millimetres, see :func:`depth_to_png_mm`), ``<name>_disp.png`` (colour-mapped
disparity, see :func:`disparity_rgb`) and optionally ``<name>.ply`` (coloured camera-frame
points). All files are first written to a hidden staging folder inside the output folder
(:func:`staged_output`) and moved into place only when every frame succeeded, so a failed run
leaves nothing half-written.

The disparity colours are either on a fixed metric scale (:data:`DEFAULT_COLOUR_RANGE`,
3-80 m: disparity 1/80 to 1/3 per metre, clipped), the same in every frame and every run, so
that frames can be compared and a depth map collapsed to a few metres everywhere looks flat;
or normalised per frame (``colour_range=None``: the 5th to 95th percentile of the frame's
disparity), which shows the most detail in each frame but not its scale. The default's near
end is 3 m rather than 1 m because a road camera sees little nearer than that (the road at
the bottom of a KITTI frame is about 5 m away) and the scale is linear in 1 / depth: from 1 m,
a street scene's 5-80 m would fill only the darkest fifth of the colour map.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch import Tensor

from monopp.data.images import DataError
from monopp.utils.pointcloud import DEFAULT_MAX_RANGE, depth_to_points, write_ply
from monopp.utils.visualize import colorize

__all__ = [
    "DEFAULT_COLOUR_RANGE",
    "MAX_PNG_DEPTH",
    "PlyOptions",
    "check_colour_range",
    "depth_to_png_mm",
    "describe_colour_range",
    "disparity_rgb",
    "staged_output",
    "write_frame_outputs",
]

MAX_PNG_DEPTH = 65.535
"""Largest depth a uint16 millimetre PNG holds (metres)."""

DEFAULT_COLOUR_RANGE = (3.0, 80.0)
"""(nearest, farthest) depth in metres of the fixed disparity colour scale (the default)."""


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


def disparity_rgb(
    depth: np.ndarray, colour_range: tuple[float, float] | None = DEFAULT_COLOUR_RANGE
) -> np.ndarray:
    """The colour-mapped disparity (1 / depth) of a depth map, as 8-bit RGB.

    Args:
        depth: [H,W] depth in metres (<= 0 or not finite = invalid: black).
        colour_range: (nearest, farthest) depth in metres of the fixed scale: disparity
            1/farthest is the darkest colour, 1/nearest the brightest, clipped beyond; None =
            per frame, the 5th to 95th percentile of this map's disparity.

    Returns:
        [H,W,3] uint8.
    """
    depth_t = torch.from_numpy(np.asarray(depth, dtype=np.float32))
    valid = torch.isfinite(depth_t) & (depth_t > 0)
    disp = torch.where(valid, 1.0 / depth_t.clamp(min=1e-6), torch.full_like(depth_t, math.nan))
    if colour_range is None:
        rgb = colorize(disp)
    else:
        near, far = check_colour_range(colour_range)
        rgb = colorize(disp, 1.0 / far, 1.0 / near)
    rgb = rgb.permute(1, 2, 0).numpy()
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


def check_colour_range(colour_range: tuple[float, float]) -> tuple[float, float]:
    """``colour_range`` as floats, checked: 0 < nearest < farthest, both finite.

    Raises:
        ValueError: A range that is not two finite depths 0 < nearest < farthest.
    """
    near, far = (float(v) for v in colour_range)
    if not (math.isfinite(near) and math.isfinite(far) and 0 < near < far):
        raise ValueError(
            f"colour range must be two depths 0 < MIN < MAX in metres, got {near:g} {far:g}"
        )
    return near, far


def describe_colour_range(colour_range: tuple[float, float] | None) -> str:
    """One line on how ``<name>_disp.png`` is coloured (console, README)."""
    if colour_range is None:
        return (
            "disparity colours: per frame (5th-95th percentile of each frame's disparity: "
            "not comparable across frames)"
        )
    near, far = check_colour_range(colour_range)
    return (
        f"disparity colours: fixed metric scale {near:g}-{far:g} m (1/depth from 1/{far:g} "
        f"to 1/{near:g} per metre, clipped; the same in every frame)"
    )


def write_frame_outputs(
    folder: str | Path,
    name: str,
    image: Image.Image,
    depth: np.ndarray,
    K: np.ndarray | Tensor,
    ply: PlyOptions | None = None,
    colour_range: tuple[float, float] | None = DEFAULT_COLOUR_RANGE,
) -> list[str]:
    """Write one frame's depth (npy + mm png), disparity png and optional PLY.

    Args:
        folder: Destination folder.
        name: File stem.
        image: The RGB frame (colours of the PLY); its size must equal the depth's.
        depth: [H,W] depth in metres.
        K: [3,3] intrinsics of the ``H`` x ``W`` frame.
        ply: Write ``<name>.ply`` with these options; None = no point cloud.
        colour_range: The disparity PNG's colour scale (see :func:`disparity_rgb`).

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
    Image.fromarray(disparity_rgb(depth, colour_range)).save(folder / files[2])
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
