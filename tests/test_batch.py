import pytest
import torch

from monopp.batch import Sample, collate


def sample(name="a", offsets=(-1, 1), depth=True, size=(8, 16)):
    h, w = size
    img = torch.rand(3, h, w)
    return Sample(
        target=img,
        sources={o: img * 0.5 for o in offsets},
        target_aug=img.clone(),
        sources_aug={o: img * 0.25 for o in offsets},
        K=torch.tensor([[10.0, 0, 7.5], [0, 10.0, 3.5], [0, 0, 1]]),
        camera_height=1.65,
        normal=torch.tensor([0.0, 1.0, 0.0]),
        depth_gt=torch.ones(1, 20, 30) if depth else None,
        flipped=name == "b",
        name=name,
    )


def test_collate_stacks_the_contract():
    batch = collate([sample("a"), sample("b")])
    assert batch.batch_size == 2 and batch.offsets == (-1, 1)
    assert batch.target.shape == (2, 3, 8, 16) and batch.sources[1].shape == (2, 3, 8, 16)
    assert batch.intrinsics.K.shape == (2, 3, 3) and (
        batch.intrinsics.height,
        batch.intrinsics.width,
    ) == (8, 16)
    assert torch.equal(batch.camera_height, torch.tensor([1.65, 1.65]))
    assert batch.normal.shape == (2, 3) and batch.depth_gt.shape == (2, 1, 20, 30)
    assert batch.flipped.tolist() == [False, True] and batch.names == ["a", "b"]
    assert batch.poses_gt is None and batch.dynamic_mask is None
    moved = batch.to("cpu")
    assert torch.equal(moved.sources[-1], batch.sources[-1])


def test_collate_optional_fields_and_errors():
    assert collate([sample("a"), sample("b", depth=False)]).depth_gt is None
    ragged = sample("c")
    ragged.depth_gt = torch.ones(1, 21, 30)  # another KITTI date, another native size
    depth = collate([sample("a"), ragged]).depth_gt
    assert isinstance(depth, list) and [d.shape for d in depth] == [(1, 20, 30), (1, 21, 30)]
    assert collate([sample(offsets=())]).sources == {}
    with pytest.raises(ValueError, match="offsets"):
        collate([sample(offsets=(-1, 1)), sample(offsets=(-1,))])
    with pytest.raises(ValueError, match="size"):
        collate([sample(size=(8, 16)), sample("c", size=(8, 32))])
    with pytest.raises(ValueError, match="at least one"):
        collate([])
