"""8-bit frames travel through the training loader as uint8 (a quarter of the bytes), exactly."""

from pathlib import Path

import pytest
import torch
from kitti_layout import tiny_kitti_config
from synthetic_samples import SceneSamples

from monopp.batch import collate
from monopp.config import load_config
from monopp.data.loader import EightBitImages, build_dataset, build_loader
from monopp.data.transforms import image_dtype
from monopp.trainer import EpochSampler, Trainer

REPO = Path(__file__).resolve().parents[2]


def _kitti_cfg(tmp_path, **kw):
    return tiny_kitti_config(tmp_path, modes=("train",), **kw)


def _seeded(dataset, index, seed=3):
    torch.manual_seed(seed)  # the flip and the jitter are drawn from torch's generator
    return dataset[index]


def test_decoded_frames_with_jitter_and_flips_round_trip_bit_for_bit(tmp_path):
    cfg = _kitti_cfg(tmp_path, flip_prob=0.5, color_jitter_prob=1.0)
    dataset = build_dataset(cfg, mode="train")
    floats = [_seeded(dataset, i, i) for i in range(len(dataset))]
    eight = EightBitImages(dataset)
    sent = [_seeded(eight, i, i) for i in range(len(dataset))]
    assert not torch.equal(floats[0].target, floats[0].target_aug)  # jitter on
    assert {s.flipped for s in floats} == {True, False}  # both flips drawn
    batch_f, batch_u = collate(floats), collate(sent)
    assert batch_u.target.dtype == torch.uint8 and batch_u.target_aug.dtype == torch.uint8
    assert all(v.dtype == torch.uint8 for v in batch_u.sources.values())
    assert all(v.dtype == torch.uint8 for v in batch_u.sources_aug.values())
    back = batch_u.images_as_float()
    assert back.target.dtype == torch.float32
    assert torch.equal(back.target, batch_f.target)
    assert torch.equal(back.target_aug, batch_f.target_aug)
    for offset in batch_f.offsets:
        assert torch.equal(back.sources[offset], batch_f.sources[offset])
        assert torch.equal(back.sources_aug[offset], batch_f.sources_aug[offset])
    # everything that is not an image is untouched
    assert torch.equal(back.intrinsics.K, batch_f.intrinsics.K)
    assert torch.equal(back.normal, batch_f.normal) and back.names == batch_f.names
    assert batch_f.images_as_float() is batch_f  # float images: nothing to convert


def test_image_dtype_is_scoped_and_checked(tmp_path):
    dataset = build_dataset(_kitti_cfg(tmp_path, flip_prob=0.0), mode="train")
    with image_dtype(torch.uint8):
        assert dataset[0].target.dtype == torch.uint8
    assert dataset[0].target.dtype == torch.float32  # restored after the block
    with pytest.raises(ValueError, match="float16"):
        with image_dtype(torch.float16):
            pass


def test_the_uint8_loader_carries_a_quarter_of_the_bytes(tmp_path):
    cfg = _kitti_cfg(tmp_path, flip_prob=0.0, color_jitter_prob=0.0)
    plain = next(iter(build_loader(cfg, mode="train", batch_size=2, shuffle=False)))
    loader = build_loader(cfg, mode="train", batch_size=2, shuffle=False, uint8_images=True)
    small = next(iter(loader))
    assert small.target.element_size() * 4 == plain.target.element_size()
    assert torch.equal(small.images_as_float().sources[1], plain.sources[1])


def test_the_trainer_sends_uint8_and_its_step_sees_the_same_floats(tmp_path):
    cfg = load_config(
        [str(REPO / "configs" / "synthetic_tiny.yaml")],
        ["model.num_scales=1", "train.val_every_epochs=0", "data.num_workers=0"],
    )
    trainer = Trainer(cfg, SceneSamples(n=4), run_dir=tmp_path / "run")
    loader = trainer._loader(trainer.train_set, trainer.sampler)
    # rendered in memory, not decoded from 8-bit files: these stay float
    assert next(iter(loader)).target.dtype == torch.float32
    kitti = build_dataset(_kitti_cfg(tmp_path, flip_prob=0.0), mode="train")
    sampler = EpochSampler(len(kitti), 0, True, 0, 1)
    assert next(iter(trainer._loader(kitti, sampler))).target.dtype == torch.uint8
    quantised = collate([SceneSamples(n=2)[i] for i in range(2)])
    quantised = quantised._map_images(lambda t: (t.clamp(0, 1) * 255).round().to(torch.uint8))
    twin = Trainer(cfg, SceneSamples(n=4), run_dir=tmp_path / "twin")
    twin.model.load_state_dict(trainer.model.state_dict())
    first = trainer.train_step(quantised)
    second = twin.train_step(quantised.images_as_float())
    assert not first.skipped and first.loss == second.loss
    for a, b in zip(trainer.model.parameters(), twin.model.parameters(), strict=True):
        assert torch.equal(a, b)
