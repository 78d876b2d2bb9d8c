"""Synthetic-world fixtures for the loss tests: a target frame, two sources and exact truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from monopp.data.synthetic import make_scene
from monopp.geometry import pixel_grid


@dataclass
class Triplet:
    target: torch.Tensor  # [1,3,H,W]
    sources: dict[int, torch.Tensor]  # {-1, +1: [1,3,H,W]}
    depth: torch.Tensor  # [1,1,H,W], 0 = sky
    T: dict[int, torch.Tensor]  # GT T_src_tgt [1,4,4]
    K: torch.Tensor  # [1,3,3]
    normal: torch.Tensor  # [1,3]
    height: float
    dynamic: torch.Tensor  # [1,1,H,W] bool
    observed: dict[int, torch.Tensor]  # where each target pixel really is in each source [1,2,H,W]
    labels: torch.Tensor  # [1,1,H,W]
    pixels: torch.Tensor  # [1,2,H,W]


def _observed_source_pixels(scene, tgt: int, src: int) -> np.ndarray:
    """Source pixel of every target pixel (exact, moving cars included); -1e3 off the source."""
    q, front = scene.observed_source_pixels(tgt, src)
    return np.where(front[..., None], q, -1e3)


def make_triplet(width=192, height=64, seed=3, moving_objects=3, lead_car=True, **kw) -> Triplet:
    s = make_scene(
        width=width,
        height=height,
        num_frames=3,
        seed=seed,
        moving_objects=moving_objects,
        lead_car=lead_car,
        **kw,
    )
    assert np.allclose(s.box_yaws[None].repeat(3, 0), s.box_yaws), "boxes keep their yaw"

    def img(k):
        return torch.as_tensor(s.images[k], dtype=torch.float64).permute(2, 0, 1)[None]

    def t(x):
        return torch.as_tensor(np.ascontiguousarray(x), dtype=torch.float64)

    return Triplet(
        target=img(1),
        sources={-1: img(0), 1: img(2)},
        depth=t(s.depths[1])[None, None],
        T={o: t(s.relative_pose(1 + o, 1))[None] for o in (-1, 1)},
        K=t(s.K)[None],
        normal=t(s.normals[1])[None],
        height=float(s.height),
        dynamic=torch.as_tensor(s.dynamic_masks[1])[None, None],
        observed={
            o: t(np.moveaxis(_observed_source_pixels(s, 1, 1 + o), -1, 0))[None] for o in (-1, 1)
        },
        labels=torch.as_tensor(s.labels[1].astype(np.int64))[None, None],
        pixels=pixel_grid(height, width, dtype=torch.float64),
    )
