"""The per-sample image pipeline shared by every loader (PROTOCOL.md A.5).

For one sample (a target frame and its sources) the random choices are drawn ONCE
(:class:`Augmentation`): whether to flip and, if jitter is on, one set of colour-jitter
parameters (brightness, contrast and saturation factors, a hue shift and the order of the four
operations). The same choices go to every frame of the sample, so the photometric relation
between target and sources is untouched.

Pipeline (:func:`make_sample`): each frame is mirrored (if flipping) at its native size, resized
to the training size with PIL LANCZOS and turned into a float tensor in [0, 1]; the jittered
copy is made from the resized image. The geometry follows the images: K is scaled to the
training size and mirrored (``Intrinsics.flipped``: cx' = W - 1 - cx), the road normal's x
component changes sign (roll -> -roll), ground-truth poses are conjugated with the mirror
diag(-1, 1, 1, 1), depth maps and masks are mirrored.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass

import numpy as np
import torch
import torchvision.transforms.functional as TF
from PIL import Image
from torch import Tensor

from monopp.batch import Sample
from monopp.geometry import Intrinsics, road_normal

__all__ = [
    "Augmentation",
    "ColorJitterParams",
    "flip_normal",
    "flip_pose",
    "hflip",
    "make_sample",
    "resize",
    "to_tensor",
    "image_dtype",
]

MIRROR = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=torch.float64))


def _uniform(low: float, high: float, generator: torch.Generator | None) -> float:
    return float(torch.empty(1, dtype=torch.float64).uniform_(low, high, generator=generator))


@dataclass(frozen=True)
class ColorJitterParams:
    """One draw of colour-jitter parameters, applied identically to every frame of a sample.

    Attributes:
        brightness: Brightness factor (1 = unchanged).
        contrast: Contrast factor (1 = unchanged).
        saturation: Saturation factor (1 = unchanged).
        hue: Hue shift in [-0.5, 0.5] (0 = unchanged).
        order: The order in which the operations run: a permutation of (0, 1, 2, 3) =
            (brightness, contrast, saturation, hue).
    """

    brightness: float = 1.0
    contrast: float = 1.0
    saturation: float = 1.0
    hue: float = 0.0
    order: tuple[int, ...] = (0, 1, 2, 3)

    @classmethod
    def draw(
        cls,
        brightness: float = 0.2,
        contrast: float = 0.2,
        saturation: float = 0.2,
        hue: float = 0.1,
        generator: torch.Generator | None = None,
    ) -> ColorJitterParams:
        """Draw factors from [1 - s, 1 + s], the hue shift from [-hue, hue] and an order.

        Args:
            brightness: Brightness strength s.
            contrast: Contrast strength s.
            saturation: Saturation strength s.
            hue: Hue strength.
            generator: Torch random generator (default: the global one, which the DataLoader
                seeds differently in every worker).

        Returns:
            The parameters.
        """
        b = _uniform(1 - brightness, 1 + brightness, generator)
        c = _uniform(1 - contrast, 1 + contrast, generator)
        s = _uniform(1 - saturation, 1 + saturation, generator)
        h = _uniform(-hue, hue, generator)
        order = tuple(int(i) for i in torch.randperm(4, generator=generator))
        return cls(b, c, s, h, order)

    def apply(self, img: Image.Image) -> Image.Image:
        """Apply the four operations in ``order`` to an RGB PIL image.

        Args:
            img: The image.

        Returns:
            The jittered image.
        """
        for op in self.order:
            if op == 0 and self.brightness != 1.0:
                img = TF.adjust_brightness(img, self.brightness)
            elif op == 1 and self.contrast != 1.0:
                img = TF.adjust_contrast(img, self.contrast)
            elif op == 2 and self.saturation != 1.0:
                img = TF.adjust_saturation(img, self.saturation)
            elif op == 3 and self.hue != 0.0:
                img = TF.adjust_hue(img, self.hue)
        return img


@dataclass(frozen=True)
class Augmentation:
    """The random choices of one sample.

    Attributes:
        flip: Mirror every frame horizontally.
        jitter: Colour-jitter parameters, or None for no jitter.
    """

    flip: bool = False
    jitter: ColorJitterParams | None = None

    @classmethod
    def draw(
        cls,
        flip_prob: float = 0.5,
        color_jitter_prob: float = 0.5,
        brightness: float = 0.2,
        contrast: float = 0.2,
        saturation: float = 0.2,
        hue: float = 0.1,
        generator: torch.Generator | None = None,
    ) -> Augmentation:
        """Draw jitter (with probability ``color_jitter_prob``) and flip (``flip_prob``).

        Args:
            flip_prob: Probability of a horizontal flip.
            color_jitter_prob: Probability of colour jitter.
            brightness: Brightness strength.
            contrast: Contrast strength.
            saturation: Saturation strength.
            hue: Hue strength.
            generator: Torch random generator (default: the global one).

        Returns:
            The choices.
        """
        jitter = None
        if _uniform(0.0, 1.0, generator) < color_jitter_prob:
            jitter = ColorJitterParams.draw(brightness, contrast, saturation, hue, generator)
        flip = _uniform(0.0, 1.0, generator) < flip_prob
        return cls(flip=flip, jitter=jitter)


def resize(img: Image.Image, height: int, width: int) -> Image.Image:
    """Resize with PIL LANCZOS (the aspect ratio is not kept); a no-op at the same size."""
    if img.size == (width, height):
        return img
    return img.resize((width, height), Image.Resampling.LANCZOS)


def hflip(img: Image.Image) -> Image.Image:
    """Mirror an image left-right (column j -> W - 1 - j)."""
    return img.transpose(Image.Transpose.FLIP_LEFT_RIGHT)


_IMAGE_DTYPE: ContextVar[torch.dtype] = ContextVar("monopp_image_dtype", default=torch.float32)


@contextmanager
def image_dtype(dtype: torch.dtype) -> Iterator[None]:
    """Inside the block, :func:`to_tensor` gives ``dtype`` images: float32 or uint8 (0-255).

    The training loaders read items inside ``image_dtype(torch.uint8)``
    (:class:`monopp.data.loader.EightBitImages`) and turn them into floats on the device.
    """
    if dtype not in (torch.float32, torch.uint8):
        raise ValueError(f"image dtype must be torch.float32 or torch.uint8, not {dtype}")
    token = _IMAGE_DTYPE.set(dtype)
    try:
        yield
    finally:
        _IMAGE_DTYPE.reset(token)


def to_tensor(img: Image.Image) -> Tensor:
    """An 8-bit RGB PIL image as a [3,H,W] tensor.

    Float32 in [0, 1]; uint8 (0-255, the same values) inside :func:`image_dtype`.
    """
    array = np.asarray(img, dtype=np.uint8)
    if array.ndim == 2:
        array = np.repeat(array[..., None], 3, axis=-1)
    chw = torch.from_numpy(np.ascontiguousarray(array.transpose(2, 0, 1)))  # uint8 copy: cheap
    if _IMAGE_DTYPE.get() == torch.uint8:
        return chw
    return chw.to(torch.float32).div_(255.0)


def flip_pose(T: Tensor) -> Tensor:
    """A relative pose [...,4,4] in the mirrored camera frame: M T M, M = diag(-1, 1, 1, 1)."""
    mirror = MIRROR.to(dtype=T.dtype, device=T.device)
    return mirror @ T @ mirror


def flip_normal(normal: Tensor) -> Tensor:
    """A normal [...,3] in the mirrored camera frame: the x component changes sign."""
    out = normal.clone()
    out[..., 0] = -out[..., 0]
    return out


def _poses(poses: Mapping[int, np.ndarray], flip: bool) -> dict[int, Tensor]:
    out = {}
    for offset, T in poses.items():
        T = torch.as_tensor(np.asarray(T, dtype=np.float64))
        out[offset] = (flip_pose(T) if flip else T).float()
    return out


def make_sample(
    frames: Mapping[int, Image.Image],
    intrinsics: Intrinsics,
    height: int,
    width: int,
    camera_height: float,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
    augmentation: Augmentation | None = None,
    name: str = "",
    depth_gt: np.ndarray | None = None,
    poses_gt: Mapping[int, np.ndarray] | None = None,
    dynamic_mask: np.ndarray | None = None,
    pose_prior: Mapping[int, np.ndarray] | None = None,
) -> Sample:
    """Turn the frames of one sample at native size into a :class:`Sample`.

    Args:
        frames: {offset: RGB image}, offset 0 the target; all of one native size.
        intrinsics: Intrinsics (batch 1) of the native images, before any flip.
        height: Training height.
        width: Training width.
        camera_height: Camera height above the road in metres.
        pitch_deg: Camera pitch in degrees (positive = looking down).
        roll_deg: Camera roll in degrees.
        augmentation: The sample's random choices (None = no flip, no jitter).
        name: The sample's identifier.
        depth_gt: [Hg,Wg] ground-truth depth (0 = invalid) aligned with the native images, kept
            at its own resolution (only mirrored).
        poses_gt: {offset: 4x4 T_src_tgt} for the source offsets, in the unflipped camera frame.
        dynamic_mask: [Hn,Wn] bool mask of moving objects; resized (nearest) to the training size.
        pose_prior: {offset: 4x4 T_src_tgt} two-view estimates (unit translation, NaN where
            none) in the unflipped camera frame (:class:`monopp.geometry.two_view.TwoViewPoses`).

    Returns:
        The sample; K, normal, poses, depth and mask describe the images as delivered.
    """
    aug = augmentation or Augmentation()
    if 0 not in frames:
        raise ValueError("frames must hold the target (offset 0)")
    native = frames[0].size
    for offset, img in frames.items():
        if img.size != native:
            raise ValueError(
                f"{name}: frame {offset:+d} has size {img.size[0]}x{img.size[1]}, "
                f"the target {native[0]}x{native[1]}"
            )
    if (intrinsics.width, intrinsics.height) != native:
        raise ValueError(
            f"{name}: intrinsics refer to {intrinsics.width}x{intrinsics.height}, "
            f"the images are {native[0]}x{native[1]}"
        )

    plain: dict[int, Tensor] = {}
    jittered: dict[int, Tensor] = {}
    for offset, img in frames.items():
        if aug.flip:
            img = hflip(img)
        img = resize(img, height, width)
        plain[offset] = to_tensor(img)
        jittered[offset] = to_tensor(aug.jitter.apply(img)) if aug.jitter else plain[offset]

    K = intrinsics.scaled(height, width)
    if aug.flip:
        K = K.flipped()
    normal = road_normal(math.radians(pitch_deg), math.radians(roll_deg), dtype=torch.float32)[0]
    if aug.flip:
        normal = flip_normal(normal)

    depth = None
    if depth_gt is not None:
        array = np.ascontiguousarray(depth_gt[:, ::-1] if aug.flip else depth_gt, np.float32)
        depth = torch.from_numpy(array)[None]
    poses = None if poses_gt is None else _poses(poses_gt, aug.flip)
    prior = None if pose_prior is None else _poses(pose_prior, aug.flip)
    mask = None
    if dynamic_mask is not None:
        img = Image.fromarray(np.asarray(dynamic_mask, dtype=np.uint8) * 255)
        if aug.flip:
            img = hflip(img)
        img = img.resize((width, height), Image.Resampling.NEAREST)
        mask = torch.from_numpy(np.array(img) > 127)[None]

    sources = {o: plain[o] for o in sorted(plain) if o != 0}
    return Sample(
        target=plain[0],
        sources=sources,
        target_aug=jittered[0],
        sources_aug={o: jittered[o] for o in sources},
        K=K.K[0].float(),
        camera_height=float(camera_height),
        normal=normal,
        depth_gt=depth,
        poses_gt=poses,
        pose_prior=prior,
        dynamic_mask=mask,
        flipped=aug.flip,
        name=name,
    )
