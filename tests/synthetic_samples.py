"""In-memory Samples of the synthetic world, for trainer tests (no disk, no loader)."""

from __future__ import annotations

import torch
from torch.utils.data import Dataset

from monopp.batch import Sample
from monopp.data.synthetic import make_scene


def scene_sample(
    seed: int, width: int = 128, height: int = 64, standstill: bool = False, **kw
) -> Sample:
    s = make_scene(width=width, height=height, num_frames=3, seed=seed, **kw)

    def img(k: int) -> torch.Tensor:
        return torch.as_tensor(s.images[k]).permute(2, 0, 1).float().contiguous()

    target = img(1)
    sources = {-1: target.clone(), 1: target.clone()} if standstill else {-1: img(0), 1: img(2)}
    return Sample(
        target=target,
        sources=sources,
        target_aug=target,
        sources_aug=sources,
        K=torch.as_tensor(s.K).float(),
        camera_height=float(s.height),
        normal=torch.as_tensor(s.normals[1]).float(),
        depth_gt=torch.as_tensor(s.depths[1]).float()[None],
        name=f"scene{seed}",
    )


class SceneSamples(Dataset):
    """``n`` rendered triplets; item i is scene seed ``first_seed + i``."""

    def __init__(self, n: int = 4, first_seed: int = 0, **kw):
        self.items = [scene_sample(first_seed + i, **kw) for i in range(n)]

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> Sample:
        return self.items[index]
