"""The synthetic world's files through the REAL readers: KITTI loader, GT export, Cityscapes."""

import numpy as np
import pytest
import torch

from monopp.config import DataConfig
from monopp.data import build_dataset
from monopp.data.synthetic import VELO_TO_CAM_T, main, make_scene
from monopp.evaluation.kitti_gt import export_kitti_gt

SEED = 5


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("syn") / "kitti"
    args = ["--out", str(root), "--layout", "kitti", "--sequences", "3", "--frames", "4"]
    args += ["--width", "128", "--height", "64", "--seed", str(SEED), "--moving-objects", "1"]
    args += ["--lead-car-fraction", "0", "--standstill-fraction", "0", "--creep-fraction", "0"]
    assert main([*args, "--pitch", "1.0", "--camera-height", "1.5", "--quiet"]) == 0
    return root


def config(root, **kw):
    return DataConfig(
        dataset="synthetic",
        data_path=str(root),
        splits_dir=str(root / "splits"),
        split="synthetic",
        height=64,
        width=128,
        num_workers=0,
        **kw,
    )


def test_kitti_loader_reads_exactly_what_was_rendered(kitti_root):
    scene = make_scene(
        width=128,
        height=64,
        num_frames=4,
        seed=SEED,
        camera_height=1.5,
        pitch_deg=1.0,
        moving_objects=1,
    )
    # Sequence 0 is the training sequence; "val" mode reads it without augmentation.
    sample = build_dataset(
        config(kitti_root), split=kitti_root / "splits/synthetic/train_files.txt", mode="val"
    )[0]
    assert sample.name == "2011_01_01/2011_01_01_drive_0000_sync 1 l"
    # Images are the rendered frames (8-bit), K the rendered K, height and normal from camera.json.
    assert (
        np.abs(sample.target.permute(1, 2, 0).numpy() - scene.images[1]).max() <= 0.5 / 255 + 1e-6
    )
    assert np.allclose(sample.K.numpy(), scene.K, atol=1e-4)
    assert sample.camera_height == pytest.approx(1.5)
    assert np.allclose(sample.normal.numpy(), scene.normals[1], atol=1e-6)
    for offset, tensor in sample.poses_gt.items():
        assert np.allclose(tensor.numpy(), scene.relative_pose(1 + offset, 1), atol=1e-5)
    assert torch.equal(sample.dynamic_mask[0], torch.as_tensor(scene.dynamic_masks[1]))


def test_gt_export_of_synthetic_lidar_matches_the_dense_depth(kitti_root):
    split = kitti_root / "splits/synthetic/test_files.txt"
    lines = split.read_text().splitlines()
    test = build_dataset(config(kitti_root), split=split, mode="test")
    assert len(test) == len(lines) == 4
    maps = export_kitti_gt(kitti_root, split, split="eigen")
    for gt_lidar, item in zip(maps, (test[i] for i in range(len(test))), strict=True):
        dense = item.depth_gt[0].numpy().astype(np.float64)  # from proj_depth (metres x 256)
        # The protocol's "round(u) - 1" puts a point seen at pixel (r, c) at (r - 1, c - 1)
        # (points just below/right of the image land in the last row/column), and "eigen"
        # stores the LiDAR x, which is camera z minus T_velo_cam[2] (0.27 m).
        rows, cols = np.nonzero(gt_lidar[:-1, :-1])
        assert len(rows) > 200
        lidar_z = gt_lidar[rows, cols] + VELO_TO_CAM_T[2]
        truth = dense[rows + 1, cols + 1]
        # Lidar rays hit between pixel centres, so a pixel's dense depth differs from its
        # point by the depth gradient over half a pixel (large on the far road).
        rel = np.abs(lidar_z - truth) / np.maximum(truth, 1e-6)
        assert np.median(rel) < 0.01 and (rel < 0.05).mean() > 0.95
        unshifted = np.abs(lidar_z - dense[rows, cols]) / np.maximum(dense[rows, cols], 1e-6)
        assert np.median(unshifted) > 2 * np.median(rel)  # the -1 shift is really there


def test_cityscapes_layout_through_the_cityscapes_readers(tmp_path):
    root = tmp_path / "cs"
    args = ["--out", str(root), "--layout", "cityscapes", "--sequences", "3", "--frames", "4"]
    args += ["--width", "256", "--height", "96", "--seed", "1", "--quiet"]
    assert main(args) == 0
    cfg = config(root, camera_height=9.9, camera_pitch_deg=0.0)  # the json must win over these
    cfg = DataConfig(**{**cfg.__dict__, "width": 128, "height": 64})
    sample = build_dataset(cfg, mode="val")[0]
    assert sample.target.shape == (3, 64, 128) and set(sample.sources) == {-1, 1}
    assert sample.camera_height == pytest.approx(1.22, abs=1e-3)
    assert sample.normal[2].item() == pytest.approx(np.sin(np.radians(2.18)), abs=1e-3)
    test = build_dataset(cfg, mode="test")
    assert len(test) > 0 and test[0].depth_gt is not None and (test[0].depth_gt > 0).any()
