import json
import math

import numpy as np
import pytest
import torch
from conftest import require_shared
from kitti_layout import (
    CALIB,
    CX,
    CY,
    DRIVE,
    FX,
    SEQ40,
    real_kitti,
    tiny_kitti,
    write_calib,
    write_extras,
    write_split,
)
from PIL import Image

from monopp.batch import collate
from monopp.data.images import DataError
from monopp.data.kitti import KittiRawDataset, read_calib_file, read_poses, relative_pose
from monopp.data.transforms import Augmentation
from monopp.geometry import axis_angle_to_matrix, make_pose, road_normal


@pytest.fixture
def seq40(tmp_path):
    frames = [SEQ40 / f"{k:010d}.png" for k in range(40)]
    calib = [CALIB / name for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt")]
    real_kitti(tmp_path, require_shared(*frames, *calib))  # a partial ../shared skips
    return tmp_path


def dataset(root, lines, **kwargs):
    split = write_split(root / "splits" / "train_files.txt", lines)
    return KittiRawDataset(root, split, **kwargs)


def test_real_frames_fixed_k_and_contract(seq40):
    ds = dataset(seq40, [f"{DRIVE} 10 l", f"{DRIVE} 11 l"], flip_prob=0, color_jitter_prob=0)
    s = ds[0]
    assert s.target.shape == (3, 192, 640) and s.target.dtype == torch.float32
    assert set(s.sources) == {-1, 1} and s.sources[-1].shape == (3, 192, 640)
    assert 0 <= s.target.min() and s.target.max() <= 1 and s.target.std() > 0.1
    assert s.target_aug is s.target  # no jitter
    # the fixed normalised K at 640x192 with the pixel-centre convention (cx = 0.5 W - 0.5)
    assert torch.allclose(s.K, torch.tensor([[371.2, 0, 319.5], [0, 368.64, 95.5], [0, 0, 1]]))
    assert s.camera_height == 1.65 and torch.equal(s.normal, torch.tensor([0.0, 1.0, 0.0]))
    assert s.name == f"{DRIVE} 10 l" and s.depth_gt is None and s.poses_gt is None
    # the source -1 of frame 11 is the target of frame 10
    assert torch.equal(ds[1].sources[-1], s.target)
    native = np.asarray(Image.open(seq40 / DRIVE / "image_02" / "data" / "0000000010.png"))
    resized = np.asarray(Image.fromarray(native).resize((640, 192), Image.Resampling.LANCZOS))
    assert torch.equal(s.target, torch.from_numpy(resized.copy()).permute(2, 0, 1) / 255.0)


def test_calib_k_is_p_rect_02_scaled(seq40):
    ds = dataset(seq40, [f"{DRIVE} 5 l"], intrinsics="calib", flip_prob=0, color_jitter_prob=0)
    sx, sy = 640 / 1242, 192 / 375
    expected = torch.tensor(
        [[FX * sx, 0, (CX + 0.5) * sx - 0.5], [0, FX * sy, (CY + 0.5) * sy - 0.5], [0, 0, 1]]
    )
    assert torch.allclose(ds[0].K, expected, atol=1e-4)
    assert ds[0].K[0, 0].item() == pytest.approx(371.8069, abs=1e-3)


def test_flip_consistency_on_real_frames(seq40):
    kw = dict(intrinsics="calib", color_jitter_prob=0, camera_pitch_deg=1.0, camera_roll_deg=2.0)
    plain = dataset(seq40, [f"{DRIVE} 5 l"], flip_prob=0.0, **kw)[0]
    flipped = dataset(seq40, [f"{DRIVE} 5 l"], flip_prob=1.0, **kw)[0]
    assert flipped.flipped
    assert (flipped.target - plain.target.flip(-1)).abs().max() <= 1 / 255 + 1e-6
    assert (flipped.sources[1] - plain.sources[1].flip(-1)).abs().max() <= 1 / 255 + 1e-6
    assert flipped.K[0, 2] == pytest.approx(639 - plain.K[0, 2].item(), abs=1e-4)
    assert plain.K[0, 2].item() == pytest.approx(313.862, abs=1e-3)  # off-centre: the flip moves it
    expected = road_normal(math.radians(1.0), math.radians(2.0), dtype=torch.float32)[0]
    assert torch.allclose(plain.normal, expected)
    assert torch.allclose(flipped.normal, expected * torch.tensor([-1.0, 1.0, 1.0]))


def test_one_augmentation_draw_per_sample(seq40, monkeypatch):
    ds = dataset(seq40, [f"{DRIVE} {k} l" for k in (3, 4)])
    calls = []
    original = Augmentation.draw.__func__
    monkeypatch.setattr(
        Augmentation, "draw", classmethod(lambda cls, **kw: calls.append(kw) or original(cls, **kw))
    )
    ds[0]
    ds[1]
    assert len(calls) == 2
    assert calls[0] == dict(
        flip_prob=0.5, color_jitter_prob=0.5, brightness=0.2, contrast=0.2, saturation=0.2, hue=0.1
    )
    val = KittiRawDataset(seq40, ds.split_file, mode="val")
    calls.clear()
    s = val[0]
    assert not s.flipped and s.target_aug is s.target and not calls


def test_eval_mode_reads_the_target_only(seq40):
    ds = dataset(seq40, [f"{DRIVE} 0 l", f"{DRIVE} 39 l"], mode="test")
    s = ds[0]
    assert s.sources == {} and s.sources_aug == {} and not s.flipped
    batch = collate([ds[0], ds[1]])
    assert batch.target.shape == (2, 3, 192, 640) and batch.sources == {}


def test_missing_neighbour_and_target_name_file_and_line(seq40):
    ds = dataset(seq40, [f"{DRIVE} 5 l", f"{DRIVE} 39 l", f"{DRIVE} 0 l", f"{DRIVE} 50 l"])
    with pytest.raises(DataError) as info:
        ds[1]
    assert "0000000040.png" in str(info.value) and "train_files.txt:2" in str(info.value)
    with pytest.raises(DataError, match=r"frame -1 \(offset -1\) does not exist.*:3"):
        ds[2]
    with pytest.raises(DataError, match=r"missing image .*0000000050\.png.*train_files\.txt:4"):
        ds[3]
    jpg = dataset(seq40, [f"{DRIVE} 5 l"], image_ext="jpg")
    with pytest.raises(
        DataError,
        match=r"0000000005\.jpg.*0000000005\.png exists: set "
        r"data\.image_ext=png",
    ):
        jpg[0]


def test_truncated_and_garbage_images_fail_loudly(tmp_path):
    tiny_kitti(tmp_path, frames=4)
    data = tmp_path / DRIVE / "image_02" / "data"
    good = (data / "0000000001.png").read_bytes()
    (data / "0000000001.png").write_bytes(good[: len(good) // 2])
    (data / "0000000002.png").write_bytes(b"not a png at all")
    ds = dataset(tmp_path, [f"{DRIVE} 1 l", f"{DRIVE} 2 l"], mode="test", height=24, width=40)
    with pytest.raises(DataError, match=r"unreadable image .*0000000001\.png.*:1"):
        ds[0]
    with pytest.raises(DataError, match=r"unreadable image .*0000000002\.png.*:2"):
        ds[1]


def world_poses(n):
    """Camera-to-world poses of a car driving forward 1 m per frame while yawing."""
    poses = []
    for k in range(n):
        R = axis_angle_to_matrix(torch.tensor([[0.0, 0.02 * k, 0.0]], dtype=torch.float64))
        poses.append(
            make_pose(R, torch.tensor([[0.1 * k, 0.0, 1.0 * k]], dtype=torch.float64))[0].numpy()
        )
    return np.stack(poses)


def test_synthetic_style_extras_camera_json_poses_mask_depth(tmp_path):
    tiny_kitti(tmp_path, frames=5)
    poses = world_poses(5)
    K = [[25.0, 0.0, 19.5], [0.0, 25.0, 11.5], [0.0, 0.0, 1.0]]
    write_extras(
        tmp_path,
        poses,
        camera={
            "height": 1.4,
            "pitch_deg": 3.0,
            "roll_deg": -1.0,
            "width": 40,
            "height_px": 24,
            "K": K,
        },
    )
    lines = [f"{DRIVE} 2 l"]
    s = dataset(
        tmp_path, lines, height=24, width=40, flip_prob=0, color_jitter_prob=0, load_depth=True
    )[0]
    assert s.camera_height == pytest.approx(1.4)
    expected = road_normal(math.radians(3.0), math.radians(-1.0), dtype=torch.float32)[0]
    assert torch.allclose(s.normal, expected)
    # with a camera.json the calibration K is used (P_rect_02 of the calib file: fx 30)
    assert torch.allclose(s.K, torch.tensor([[30.0, 0, 19.5], [0, 30.0, 11.5], [0, 0, 1]]))
    for offset in (-1, 1):
        T = np.linalg.inv(poses[2 + offset]) @ poses[2]
        assert np.allclose(s.poses_gt[offset].numpy(), T, atol=1e-6)
    # forward motion: the previous camera sits behind, so X_src = X_tgt + (~0, 0, +1)
    assert s.poses_gt[-1][2, 3] == pytest.approx(1.0, abs=0.01)
    assert s.dynamic_mask.shape == (1, 24, 40) and s.dynamic_mask.dtype == torch.bool
    assert s.dynamic_mask[0, :, :10].all() and not s.dynamic_mask[0, :, 10:].any()
    row = s.depth_gt[0, 5]
    assert s.depth_gt.shape == (1, 24, 40) and (s.depth_gt[0, 0] == 0).all()
    assert torch.allclose(row, torch.arange(40.0) + 3.0)  # value / 256, frame 2 -> +3 m
    # flipping mirrors all of it
    f = dataset(
        tmp_path, lines, height=24, width=40, flip_prob=1, color_jitter_prob=0, load_depth=True
    )[0]
    assert torch.equal(f.dynamic_mask, s.dynamic_mask.flip(-1))
    assert torch.equal(f.depth_gt, s.depth_gt.flip(-1))
    assert f.poses_gt[-1][0, 3] == pytest.approx(-s.poses_gt[-1][0, 3].item(), abs=1e-6)
    assert f.normal[0] == pytest.approx(-s.normal[0].item())
    # a poses.txt that ends too early is an error, not a silently missing pose
    write_extras(tmp_path, poses[:3])
    with pytest.raises(DataError, match=r"poses.txt has 3 lines, frame 3 needs line 4"):
        dataset(tmp_path, lines, height=24, width=40)[0]
    write_extras(tmp_path, poses)
    # test mode reads the depth by default, train mode only when asked
    assert dataset(tmp_path, lines, height=24, width=40, mode="test")[0].depth_gt is not None
    assert dataset(tmp_path, lines, height=24, width=40)[0].depth_gt is None


def test_camera_json_in_the_date_folder_without_calib(tmp_path):
    tiny_kitti(tmp_path, frames=3)
    (tmp_path / "2011_09_26" / "calib_cam_to_cam.txt").unlink()
    K = [[20.0, 0.0, 9.5], [0.0, 20.0, 5.5], [0.0, 0.0, 1.0]]
    (tmp_path / "2011_09_26" / "camera.json").write_text(
        json.dumps({"height": 2.0, "pitch_deg": 0.0, "width": 20, "height_px": 12, "K": K})
    )
    s = dataset(tmp_path, [f"{DRIVE} 1 l"], height=24, width=40, flip_prob=0)[0]
    assert s.camera_height == 2.0
    # K given for 20x12, scaled x2 to the 40x24 frames, then to the training size
    assert torch.allclose(s.K, torch.tensor([[40.0, 0, 19.5], [0, 40.0, 11.5], [0, 0, 1]]))


def test_right_camera_uses_image_03_and_p_rect_03(tmp_path):
    images = tiny_kitti(tmp_path, frames=3)
    (tmp_path / DRIVE / "image_02").rename(tmp_path / DRIVE / "image_03")
    # distinct left and right cameras (as in KITTI), each calibrated at 80 x 48, twice the frames
    left = np.array([[60.0, 0, 39.5], [0, 62.0, 23.5], [0, 0, 1]])
    right = np.array([[70.0, 0, 41.5], [0, 72.0, 21.5], [0, 0, 1]])
    write_calib(tmp_path / DRIVE.split("/")[0], left, (80, 48), K_right=right)
    s = dataset(tmp_path, [f"{DRIVE} 1 r"], height=24, width=40, intrinsics="calib", flip_prob=0)[0]
    assert s.target.shape == (3, 24, 40)
    assert torch.equal(s.target, torch.from_numpy(images[1]).permute(2, 0, 1).float() / 255)
    # P_rect_03 scaled from 80 x 48 to 40 x 24 (pixel centres at integers: c' = (c + 0.5) s - 0.5)
    expected = torch.tensor([[35.0, 0, 20.5], [0, 36.0, 10.5], [0, 0, 1]])
    assert torch.allclose(s.K, expected, atol=1e-5), s.K
    with pytest.raises(DataError, match="image_02"):
        dataset(tmp_path, [f"{DRIVE} 1 l"], height=24, width=40)[0]


def test_calib_and_poses_readers(tmp_path):
    shared_dir = require_shared(CALIB / "calib_cam_to_cam.txt")
    calib = read_calib_file(shared_dir / CALIB / "calib_cam_to_cam.txt")
    assert calib["calib_time"] == "09-Jan-2012 13:57:47"
    assert calib["P_rect_02"].shape == (12,) and calib["P_rect_02"][0] == FX
    assert np.array_equal(calib["S_rect_02"], [1242.0, 375.0])
    poses = world_poses(3)
    (tmp_path / "poses.txt").write_text(
        "".join(" ".join(str(float(v)) for v in T[:3].ravel()) + "\n" for T in poses)
    )
    assert np.allclose(read_poses(tmp_path / "poses.txt"), poses)
    assert np.allclose(relative_pose(poses[1], poses[1]), np.eye(4))
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    with pytest.raises(DataError, match=r"bad.txt:1: expected 12 numbers, got 3"):
        read_poses(tmp_path / "bad.txt")


def test_dataloader_with_workers_collates_batches(tmp_path):
    from torch.utils.data import DataLoader

    tiny_kitti(tmp_path, frames=6)
    ds = dataset(tmp_path, [f"{DRIVE} {k} l" for k in range(1, 5)], height=16, width=32)
    loader = DataLoader(
        ds, batch_size=2, num_workers=2, collate_fn=collate, persistent_workers=True
    )
    batches = list(loader)
    assert len(batches) == 2
    b = batches[0]
    assert b.target.shape == (2, 3, 16, 32) and b.offsets == (-1, 1)
    assert b.intrinsics.K.shape == (2, 3, 3)
    assert torch.allclose(b.camera_height, torch.tensor([1.65, 1.65]))
    assert b.names == [f"{DRIVE} 1 l", f"{DRIVE} 2 l"]
