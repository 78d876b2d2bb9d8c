import dataclasses
import json

import pytest
import torch
from kitti_layout import DRIVE, tiny_kitti, tiny_kitti_config

import monopp.data
from monopp.batch import Batch
from monopp.config import DataConfig
from monopp.data.cityscapes import CityscapesEvalDataset, CityscapesPreprocessedDataset
from monopp.data.folder import FolderDataset
from monopp.data.kitti import KittiRawDataset
from monopp.data.loader import build_dataset, build_loader, dataset_kind
from monopp.data.splits import SplitError


@pytest.fixture
def kitti_cfg(tmp_path):
    return tiny_kitti_config(tmp_path, camera_height=1.5, camera_pitch_deg=1.0, flip_prob=0.0)


def test_package_exposes_the_factory_lazily():
    assert monopp.data.build_dataset is build_dataset
    assert monopp.data.build_loader is build_loader
    with pytest.raises(AttributeError):
        monopp.data.nothing  # noqa: B018


def test_kitti_from_config(kitti_cfg, tmp_path):
    ds = build_dataset(kitti_cfg, mode="val")
    assert isinstance(ds, KittiRawDataset) and len(ds) == 6 and ds.mode == "val"
    assert ds.camera == (1.5, 1.0, 0.0) and ds.source_frames == (-1, 1)
    assert build_dataset(kitti_cfg, mode="test").source_frames == ()
    assert build_dataset(kitti_cfg, mode="test").load_depth and not ds.load_depth
    assert build_dataset(kitti_cfg, mode="train", load_depth=True).load_depth
    explicit = build_dataset(kitti_cfg, tmp_path / "splits" / "mine" / "val_files.txt")
    assert explicit.split_file.name == "val_files.txt"
    with pytest.raises(SplitError, match="eigen_zhou/train_files.txt"):
        build_dataset(dataclasses.replace(kitti_cfg, split="eigen_zhou"))
    with pytest.raises(ValueError, match="mode"):
        build_dataset(kitti_cfg, mode="eval")


def test_loader_with_two_persistent_workers(kitti_cfg):
    loader = build_loader(kitti_cfg, mode="train", batch_size=4, num_workers=2)
    assert loader.num_workers == 2 and loader.persistent_workers
    assert loader.drop_last and len(loader) == 1
    for _ in range(2):  # two epochs with the same workers
        (batch,) = list(loader)
        assert isinstance(batch, Batch) and batch.target.shape == (4, 3, 16, 32)
        assert torch.allclose(batch.camera_height, torch.full((4,), 1.5))
        assert batch.normal.shape == (4, 3) and batch.intrinsics.K.shape == (4, 3, 3)
    test = build_loader(kitti_cfg, mode="test", batch_size=4)
    batches = list(test)
    assert [b.batch_size for b in batches] == [4, 2] and batches[0].sources == {}
    assert batches[0].names[0] == f"{DRIVE} 1 l"  # no shuffling


def test_same_seed_same_order(kitti_cfg):
    def names(seed):
        return [n for b in build_loader(kitti_cfg, batch_size=2, seed=seed) for n in b.names]

    assert names(3) == names(3) and sorted(names(3)) == sorted(names(4))


def test_other_kinds(tmp_path):
    (tmp_path / "ulm").mkdir()
    (tmp_path / "s.txt").write_text("ulm ulm_000000_000001\n")
    cfg = DataConfig(dataset="cityscapes", data_path=str(tmp_path), splits_dir=str(tmp_path))
    assert isinstance(build_dataset(cfg, tmp_path / "s.txt"), CityscapesPreprocessedDataset)
    assert isinstance(build_dataset(cfg, tmp_path / "s.txt", "test"), CityscapesEvalDataset)
    folder = dataclasses.replace(cfg, dataset="folder")
    (tmp_path / "f.txt").write_text("seq 1\n")
    assert isinstance(build_dataset(folder, tmp_path / "f.txt"), FolderDataset)


def test_synthetic_output_goes_through_the_real_readers(tmp_path):
    cfg = DataConfig(dataset="synthetic", data_path=str(tmp_path))
    assert dataset_kind(cfg) == "cityscapes"
    tiny_kitti(tmp_path, frames=2)
    assert dataset_kind(cfg) == "kitti"  # a date folder with calib_cam_to_cam.txt
    (tmp_path / "synthetic_info.json").write_text(json.dumps({"layout": "cityscapes"}))
    assert dataset_kind(cfg) == "cityscapes"
