"""Pinhole intrinsics that stay consistent with image resizing, cropping and flipping.

Pixel centres sit at integer coordinates: pixel (i, j) is p = (u, v) = (j, i), and an image
of width W spans u in [-0.5, W - 0.5]. Resizing by a factor s therefore maps a coordinate c
to c' = (c + 0.5) s - 0.5, and normalised coordinates x_n in [0, 1] (edge to edge) map to
u = x_n W - 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from monopp.geometry._checks import check_tensor

__all__ = ["Intrinsics"]


@dataclass(frozen=True)
class Intrinsics:
    """Camera matrices for a batch of images of one size.

    Attributes:
        K: [B,3,3] pixel intrinsics (fx, skew, cx; 0, fy, cy; 0, 0, 1).
        height: image height in pixels that K refers to.
        width: image width in pixels that K refers to.
    """

    K: Tensor
    height: int
    width: int

    def __post_init__(self) -> None:
        check_tensor("K", self.K, ("B", 3, 3))
        for name in ("height", "width"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"argument '{name}' must be a positive int, got {value!r}")

    @classmethod
    def from_normalized(
        cls,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        height: int,
        width: int,
        batch_size: int = 1,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> Intrinsics:
        """Build pixel intrinsics from normalised ones (fractions of the image size).

        Focal lengths scale with the size; principal points follow the pixel-centre
        convention, u = x_n W - 0.5. (Monodepth2 uses cx = x_n W, half a pixel to the right.)

        Args:
            fx: focal length as a fraction of the width (KITTI: 0.58).
            fy: focal length as a fraction of the height (KITTI: 1.92).
            cx: principal point as a fraction of the width, edge to edge (KITTI: 0.5).
            cy: principal point as a fraction of the height (KITTI: 0.5).
            height: image height in pixels.
            width: image width in pixels.
            batch_size: number of copies in the batch.
            dtype: floating dtype of K.
            device: device of K.
        """
        K = torch.tensor(
            [[fx * width, 0.0, cx * width - 0.5], [0.0, fy * height, cy * height - 0.5], [0, 0, 1]],
            dtype=dtype,
            device=device,
        )
        return cls(K.expand(batch_size, 3, 3).clone(), height, width)

    @property
    def batch_size(self) -> int:
        """Number of cameras in the batch."""
        return self.K.shape[0]

    @property
    def inverse(self) -> Tensor:
        """[B,3,3] closed-form inverse of K (upper triangular, no general solve)."""
        K = self.K
        fx, s, cx = K[:, 0, 0], K[:, 0, 1], K[:, 0, 2]
        fy, cy = K[:, 1, 1], K[:, 1, 2]
        zero, one = torch.zeros_like(fx), torch.ones_like(fx)
        rows = [
            torch.stack([1 / fx, -s / (fx * fy), (s * cy - cx * fy) / (fx * fy)], dim=-1),
            torch.stack([zero, 1 / fy, -cy / fy], dim=-1),
            torch.stack([zero, zero, one], dim=-1),
        ]
        return torch.stack(rows, dim=-2)

    def scaled(self, height: int, width: int) -> Intrinsics:
        """Intrinsics of the same camera after resizing the image to ``height`` x ``width``.

        f' = f s and c' = (c + 0.5) s - 0.5 per axis, with s = new size / old size.
        """
        sx, sy = width / self.width, height / self.height
        K = self.K.clone()
        K[:, 0, 0] = self.K[:, 0, 0] * sx
        K[:, 0, 1] = self.K[:, 0, 1] * sx
        K[:, 0, 2] = (self.K[:, 0, 2] + 0.5) * sx - 0.5
        K[:, 1, 1] = self.K[:, 1, 1] * sy
        K[:, 1, 2] = (self.K[:, 1, 2] + 0.5) * sy - 0.5
        return Intrinsics(K, height, width)

    def cropped(self, top: int, left: int, height: int, width: int) -> Intrinsics:
        """Intrinsics of the crop whose top-left pixel is (row ``top``, column ``left``)."""
        if top < 0 or left < 0 or top + height > self.height or left + width > self.width:
            raise ValueError(
                f"crop (top={top}, left={left}, height={height}, width={width}) leaves the "
                f"{self.height}x{self.width} image"
            )
        K = self.K.clone()
        K[:, 0, 2] = self.K[:, 0, 2] - left
        K[:, 1, 2] = self.K[:, 1, 2] - top
        return Intrinsics(K, height, width)

    def flipped(self) -> Intrinsics:
        """Intrinsics of the horizontally mirrored image (u' = W - 1 - u).

        Mirroring the image equals mirroring the camera frame's x axis, so fx stays, the
        skew changes sign and cx' = W - 1 - cx.
        """
        K = self.K.clone()
        K[:, 0, 1] = -self.K[:, 0, 1]
        K[:, 0, 2] = (self.width - 1) - self.K[:, 0, 2]
        return Intrinsics(K, self.height, self.width)

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> Intrinsics:
        """Move K to another device and/or dtype."""
        return Intrinsics(self.K.to(device=device, dtype=dtype), self.height, self.width)

    def normalized(self) -> Tensor:
        """[B,4] normalised (fx, fy, cx, cy), the inverse of :meth:`from_normalized`."""
        K = self.K
        return torch.stack(
            [
                K[:, 0, 0] / self.width,
                K[:, 1, 1] / self.height,
                (K[:, 0, 2] + 0.5) / self.width,
                (K[:, 1, 2] + 0.5) / self.height,
            ],
            dim=-1,
        )
