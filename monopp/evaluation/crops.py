"""Evaluation crops: the Garg crop of KITTI Eigen (PROTOCOL.md D.6) and the Cityscapes crop (E.6).

Both return a boolean mask of the GT image size, True inside the scored window.

* Garg crop: rows ``[int(0.40810811 H), int(0.99189189 H))``, columns
  ``[int(0.03594771 W), int(0.96405229 W))``, the products in float64 and truncated, so that
  H = 370 ends at row 366 (0.99189189 * 370 = 366.99999...), not 367.
* Cityscapes crop: rows 256:768, columns 192:1856 of the 2048 x 768 GT (the top 3/4 of the
  2048 x 1024 map). For other sizes (the synthetic Cityscapes layout) the same fractions are
  used with integer arithmetic: rows ``[H // 3, H)``, columns ``[3 W // 32, 29 W // 32)``,
  which give exactly 256:768 and 192:1856 at 768 x 2048.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "GARG_CROP",
    "cityscapes_crop",
    "cityscapes_crop_bounds",
    "garg_crop",
    "garg_crop_bounds",
]

GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
"""(top, bottom, left, right) fractions of the Garg crop (monodepth2's "eigen" crop)."""


def _check_size(height: int, width: int) -> tuple[int, int]:
    if isinstance(height, bool) or isinstance(width, bool):
        raise ValueError(f"height and width must be ints, got {height!r}, {width!r}")
    height, width = int(height), int(width)
    if height < 1 or width < 1:
        raise ValueError(f"height and width must be positive, got {height} x {width}")
    return height, width


def garg_crop_bounds(height: int, width: int) -> tuple[int, int, int, int]:
    """(top, bottom, left, right) of the Garg crop: rows top:bottom, columns left:right.

    Args:
        height: GT image height (pixels).
        width: GT image width (pixels).

    Returns:
        The half-open window, truncated exactly as the reference (int32 of float64 products).
    """
    height, width = _check_size(height, width)
    top, bottom, left, right = GARG_CROP
    crop = np.array(
        [top * height, bottom * height, left * width, right * width], dtype=np.float64
    ).astype(np.int32)
    return int(crop[0]), int(crop[1]), int(crop[2]), int(crop[3])


def garg_crop(height: int, width: int) -> np.ndarray:
    """The Garg crop as a boolean [H, W] mask (True = scored), PROTOCOL.md D.6.

    Args:
        height: GT image height (pixels).
        width: GT image width (pixels).

    Returns:
        [H, W] bool.
    """
    top, bottom, left, right = garg_crop_bounds(height, width)
    mask = np.zeros((int(height), int(width)), dtype=bool)
    mask[top:bottom, left:right] = True
    return mask


def cityscapes_crop_bounds(height: int, width: int) -> tuple[int, int, int, int]:
    """(top, bottom, left, right) of the Cityscapes eval crop of a top-3/4 GT map.

    Args:
        height: Height of the (already top-3/4 cropped) GT map, 768 for Cityscapes.
        width: Its width, 2048 for Cityscapes.

    Returns:
        The half-open window: (256, 768, 192, 1856) at 768 x 2048.
    """
    height, width = _check_size(height, width)
    return height // 3, height, 3 * width // 32, 29 * width // 32


def cityscapes_crop(height: int, width: int) -> np.ndarray:
    """The Cityscapes eval crop as a boolean [H, W] mask (True = scored), PROTOCOL.md E.6.

    Args:
        height: Height of the top-3/4 GT map (768 for Cityscapes).
        width: Its width (2048).

    Returns:
        [H, W] bool.
    """
    top, bottom, left, right = cityscapes_crop_bounds(height, width)
    mask = np.zeros((int(height), int(width)), dtype=bool)
    mask[top:bottom, left:right] = True
    return mask
