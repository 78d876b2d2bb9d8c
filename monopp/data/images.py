"""Reading images, depth maps and masks from disk, failing loudly on anything wrong.

Every reader takes ``where``: the split line (``file:line``) that asked for the file, so that a
missing or broken file is reported together with the line that needs it. Nothing is ever
replaced by a black image.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageFile, UnidentifiedImageError

__all__ = [
    "IMAGE_EXTENSIONS",
    "DataError",
    "image_size",
    "load_depth_png",
    "load_mask_png",
    "load_rgb",
]

ImageFile.LOAD_TRUNCATED_IMAGES = False  # a truncated file is an error, not a grey tail

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".tif", ".tiff", ".webp")
"""File name endings that count as images in a folder of frames (compared lower-case)."""


class DataError(RuntimeError):
    """A file that a split line needs is missing, unreadable or inconsistent."""


def _suffix(where: str | None) -> str:
    return f" (needed by {where})" if where else ""


def _missing(path: Path, where: str | None, what: str) -> DataError:
    hint = ""
    if path.suffix.lower() in (".png", ".jpg"):
        other = path.with_suffix(".jpg" if path.suffix.lower() == ".png" else ".png")
        if other.is_file():
            hint = f"; {other.name} exists: set data.image_ext={other.suffix[1:]}"
    return DataError(f"missing {what} {path}{_suffix(where)}{hint}")


def _open(path: Path, where: str | None, what: str) -> Image.Image:
    """Open and fully decode an image file."""
    if not path.is_file():
        raise _missing(path, where, what)
    try:
        with Image.open(path) as img:
            img.load()  # decode now; the file closes on leaving the block
        return img
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as error:
        raise DataError(f"unreadable {what} {path}{_suffix(where)}: {error}") from error


def load_rgb(path: str | Path, where: str | None = None) -> Image.Image:
    """Read an image file as an 8-bit RGB PIL image.

    Args:
        path: The image file.
        where: What asked for it (a split line), named in errors.

    Returns:
        The decoded RGB image.

    Raises:
        DataError: The file is missing, truncated or not an image.
    """
    img = _open(Path(path), where, "image")
    return img if img.mode == "RGB" else img.convert("RGB")


def image_size(path: str | Path, where: str | None = None) -> tuple[int, int]:
    """The (width, height) of an image from its header, without decoding the pixels.

    Args:
        path: The image file.
        where: What asked for it, named in errors.

    Returns:
        (width, height) in pixels.

    Raises:
        DataError: The file is missing or not an image.
    """
    path = Path(path)
    if not path.is_file():
        raise _missing(path, where, "image")
    try:
        with Image.open(path) as img:
            return img.size
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as error:
        raise DataError(f"unreadable image {path}{_suffix(where)}: {error}") from error


def load_depth_png(path: str | Path, where: str | None = None) -> np.ndarray:
    """Read a KITTI-style 16-bit depth PNG (metres * 256, 0 = invalid).

    Args:
        path: The PNG file.
        where: What asked for it, named in errors.

    Returns:
        [H, W] float32 depth in metres, 0 where invalid.

    Raises:
        DataError: The file is missing, unreadable or not a single-channel 16-bit image.
    """
    path = Path(path)
    img = _open(path, where, "depth map")
    array = np.asarray(img)
    if array.ndim != 2 or array.dtype not in (np.uint16, np.int32, np.uint8):
        raise DataError(
            f"depth map {path}{_suffix(where)} must be a single-channel 16-bit PNG, got mode "
            f"{img.mode} with shape {array.shape}"
        )
    return array.astype(np.float32) / 256.0


def load_mask_png(path: str | Path, where: str | None = None) -> np.ndarray:
    """Read a binary mask PNG (uint8, 0 = off, anything else = on).

    Args:
        path: The PNG file.
        where: What asked for it, named in errors.

    Returns:
        [H, W] bool mask.

    Raises:
        DataError: The file is missing or unreadable.
    """
    path = Path(path)
    img = _open(path, where, "mask")
    if img.mode not in ("L", "1") and not img.mode.startswith("I"):
        img = img.convert("L")
    return np.asarray(img) > 0
