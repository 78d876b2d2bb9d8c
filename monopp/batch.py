"""The batch contract: what every data loader yields and every training step consumes.

One :class:`Sample` is one target frame with its source frames, as a dataset returns it
(no batch dimension); :func:`collate` stacks samples into a :class:`Batch` (leading batch
dimension everywhere). Field names, shapes and units are the contract; loaders for KITTI,
Cityscapes, the synthetic world and a user's own video all fill it the same way.

Images are float in [0, 1], RGB, at the training size (or uint8 0-255 where a training loader
sends 8-bit frames as they are: :meth:`Batch.images_as_float` turns them into floats).
``target`` / ``sources`` are what the losses compare; ``target_aug`` / ``sources_aug`` are the
colour-jittered copies the networks see (equal to the plain ones when jitter is off). Geometry
(K, normal) always describes the images as delivered, after resizing and flipping.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import torch
from torch import Tensor

from monopp.geometry import Intrinsics

__all__ = ["Sample", "Batch", "collate", "IMAGE_FIELDS"]

IMAGE_FIELDS = ("target", "sources", "target_aug", "sources_aug")
"""The fields that hold images (a tensor or an {offset: tensor} dict each)."""


@dataclass
class Sample:
    """One training or evaluation item (no batch dimension).

    Attributes:
        target: [3,H,W] target frame I_t.
        sources: {offset: [3,H,W]} source frames, keyed by temporal offset (e.g. -1, +1).
        target_aug: [3,H,W] jittered target (network input).
        sources_aug: {offset: [3,H,W]} jittered sources (pose-net input).
        K: [3,3] pixel intrinsics at (H, W).
        camera_height: camera height above the road in metres.
        normal: [3] road normal in the camera frame (camera towards road), after flipping.
        depth_gt: [1,Hg,Wg] ground-truth depth in metres (0 = invalid), or None.
        poses_gt: {offset: [4,4]} ground-truth T_src_tgt per source, or None.
        dynamic_mask: [1,H,W] bool, pixels on moving objects, or None.
        flipped: whether the images were mirrored.
        name: a printable identifier (e.g. the split line).
        pose_prior: {offset: [4,4]} two-view T_src_tgt (rotation and unit translation; NaN
            where the estimate failed), or None (``schedule.<stage>.prior``).
    """

    target: Tensor
    sources: dict[int, Tensor]
    target_aug: Tensor
    sources_aug: dict[int, Tensor]
    K: Tensor
    camera_height: float
    normal: Tensor
    depth_gt: Tensor | None = None
    poses_gt: dict[int, Tensor] | None = None
    dynamic_mask: Tensor | None = None
    flipped: bool = False
    name: str = ""
    pose_prior: dict[int, Tensor] | None = None


@dataclass
class Batch:
    """A collated batch (leading dimension B everywhere).

    Attributes:
        target: [B,3,H,W] target frames.
        sources: {offset: [B,3,H,W]} source frames.
        target_aug: [B,3,H,W] jittered targets.
        sources_aug: {offset: [B,3,H,W]} jittered sources.
        intrinsics: :class:`Intrinsics` with K [B,3,3] at (H, W).
        camera_height: [B] metres.
        normal: [B,3] road normals.
        depth_gt: [B,1,Hg,Wg], or a list of [1,Hg,Wg] when the samples' GT sizes differ (KITTI
            dates have different native sizes), or None (present only when every sample has it).
        poses_gt: {offset: [B,4,4]} or None.
        dynamic_mask: [B,1,H,W] bool or None.
        flipped: [B] bool.
        names: the samples' identifiers.
        pose_prior: {offset: [B,4,4]} two-view T_src_tgt (NaN rows where none) or None.
    """

    target: Tensor
    sources: dict[int, Tensor]
    target_aug: Tensor
    sources_aug: dict[int, Tensor]
    intrinsics: Intrinsics
    camera_height: Tensor
    normal: Tensor
    depth_gt: Tensor | list[Tensor] | None = None
    poses_gt: dict[int, Tensor] | None = None
    dynamic_mask: Tensor | None = None
    flipped: Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.bool))
    names: list[str] = field(default_factory=list)
    pose_prior: dict[int, Tensor] | None = None

    @property
    def batch_size(self) -> int:
        """Number of samples."""
        return self.target.shape[0]

    @property
    def offsets(self) -> tuple[int, ...]:
        """Source offsets in sorted order."""
        return tuple(sorted(self.sources))

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Batch:
        """Copy every tensor to ``device`` (a new Batch; this one is unchanged)."""

        def move(x):
            if isinstance(x, Tensor):
                return x.to(device, non_blocking=non_blocking)
            if isinstance(x, dict):
                return {k: move(v) for k, v in x.items()}
            if isinstance(x, list):
                return [move(v) for v in x]
            if isinstance(x, Intrinsics):
                return Intrinsics(move(x.K), x.height, x.width)
            return x

        return Batch(**{f.name: move(getattr(self, f.name)) for f in fields(self)})

    def _map_images(self, fn) -> Batch:
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        for name in IMAGE_FIELDS:
            x = values[name]
            values[name] = {k: fn(v) for k, v in x.items()} if isinstance(x, dict) else fn(x)
        return Batch(**values)

    def images_as_float(self) -> Batch:
        """Images as float32 in [0, 1] (on their device); float images are kept as they are.

        The training loaders deliver 8-bit frames as uint8 (exact, a quarter of the bytes
        through the workers' shared memory, pinned memory and the host-to-device copy:
        :class:`monopp.data.loader.EightBitImages`); the step calls this after the copy.
        """
        if self.target.dtype != torch.uint8:
            return self
        return self._map_images(lambda t: t.to(torch.float32).div_(255.0))

    def pin_memory(self) -> Batch:
        """Pinned-memory copy, called by DataLoader(pin_memory=True)."""

        def pin(x):
            if isinstance(x, Tensor):
                return x.pin_memory()
            if isinstance(x, dict):
                return {k: pin(v) for k, v in x.items()}
            if isinstance(x, list):
                return [pin(v) for v in x]
            if isinstance(x, Intrinsics):
                return Intrinsics(pin(x.K), x.height, x.width)
            return x

        return Batch(**{f.name: pin(getattr(self, f.name)) for f in fields(self)})


def _stack_optional(values: Sequence[Tensor | None]) -> Tensor | None:
    return torch.stack(list(values)) if all(v is not None for v in values) else None


def _stack_or_list(values: Sequence[Tensor | None]) -> Tensor | list[Tensor] | None:
    """Stack equal-sized tensors; keep a list when sizes differ; None if any is missing."""
    if any(v is None for v in values):
        return None
    if len({tuple(v.shape) for v in values}) == 1:
        return torch.stack(list(values))
    return list(values)


def _stack_dicts(values: Sequence[dict[int, Tensor] | None]) -> dict[int, Tensor] | None:
    if not values or any(v is None for v in values):
        return None
    keys = set(values[0])
    if any(set(v) != keys for v in values):
        raise ValueError(f"samples disagree on source offsets: {[sorted(v) for v in values]}")
    return {k: torch.stack([v[k] for v in values]) for k in sorted(keys)}


def collate(samples: Sequence[Sample]) -> Batch:
    """Stack samples into a :class:`Batch` (the DataLoader ``collate_fn``)."""
    if not samples:
        raise ValueError("collate needs at least one sample")
    height, width = samples[0].target.shape[-2:]
    for s in samples:
        if tuple(s.target.shape[-2:]) != (height, width):
            raise ValueError(
                f"sample '{s.name}' has size {tuple(s.target.shape[-2:])}, "
                f"expected {(height, width)}"
            )
    K = torch.stack([s.K for s in samples])
    return Batch(
        target=torch.stack([s.target for s in samples]),
        sources=_stack_dicts([s.sources for s in samples]),
        target_aug=torch.stack([s.target_aug for s in samples]),
        sources_aug=_stack_dicts([s.sources_aug for s in samples]),
        intrinsics=Intrinsics(K, int(height), int(width)),
        camera_height=torch.tensor([float(s.camera_height) for s in samples], dtype=K.dtype),
        normal=torch.stack([s.normal for s in samples]).to(K.dtype),
        depth_gt=_stack_or_list([s.depth_gt for s in samples]),
        poses_gt=_stack_dicts([s.poses_gt for s in samples]),
        dynamic_mask=_stack_optional([s.dynamic_mask for s in samples]),
        flipped=torch.tensor([s.flipped for s in samples], dtype=torch.bool),
        names=[s.name for s in samples],
        pose_prior=_stack_dicts([s.pose_prior for s in samples]),
    )
