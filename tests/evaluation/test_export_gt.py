import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import require_shared
from PIL import Image

from monopp.evaluation.kitti_gt import load_gt_npz
from monopp.export_gt import main

CALIB = Path("data/kitti_2011_09_26_calib/test_data/kitti/2011_09_26_calib/2011_09_26")
LIDAR = Path("data/kitti_frame_with_lidar/data")
DRIVE = "2011_09_26/2011_09_26_drive_0001_sync"


@pytest.fixture
def kitti_with_lidar(tmp_path):
    """The real lidar frame laid out as KITTI raw frame 1 of a 2011_09_26 drive."""
    shared_dir = require_shared(
        LIDAR / "velodyne" / "0000000001.bin",
        LIDAR / "image_2" / "0000000001.png",
        CALIB / "calib_cam_to_cam.txt",
        CALIB / "calib_velo_to_cam.txt",
    )
    root = tmp_path / "kitti"
    velo = root / DRIVE / "velodyne_points" / "data"
    image = root / DRIVE / "image_02" / "data"
    velo.mkdir(parents=True)
    image.mkdir(parents=True)
    (velo / "0000000001.bin").symlink_to(shared_dir / LIDAR / "velodyne" / "0000000001.bin")
    (image / "0000000001.png").symlink_to(shared_dir / LIDAR / "image_2" / "0000000001.png")
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt"):
        (root / "2011_09_26" / name).symlink_to(shared_dir / CALIB / name)
    split = tmp_path / "splits" / "eigen" / "test_files.txt"
    split.parent.mkdir(parents=True)
    split.write_text(f"{DRIVE} 0000000001 l\n")
    return root, split


def test_eigen_export_of_the_real_frame(kitti_with_lidar, capsys):
    root, split = kitti_with_lidar
    out = split.parent / "gt_depths.npz"
    assert main(["--data-path", str(root), "--split", "eigen", "--split-file", str(split)]) == 0
    assert "wrote 1 depth maps (19283 valid pixels)" in capsys.readouterr().out
    (gt,) = load_gt_npz(out)
    assert gt.shape == (375, 1242) and gt.dtype == np.float32
    valid = gt > 0
    assert valid.sum() == 19283
    assert gt[valid].min() > 5.0 and gt.max() < 80.0
    rows, cols = np.nonzero(valid)
    assert 0 <= rows.min() and rows.max() < 375 and 0 <= cols.min() and cols.max() < 1242
    # points land where the image has structure: more of them below the horizon than above
    assert (rows > 187).sum() > 2 * (rows < 187).sum()
    with np.load(out, allow_pickle=True) as f:
        assert list(f.keys()) == ["data"] and f["data"].dtype == object


def test_eigen_benchmark_reads_the_annotated_maps(tmp_path, capsys):
    root = tmp_path / "kitti"
    folder = root / DRIVE / "proj_depth" / "groundtruth" / "image_02"
    folder.mkdir(parents=True)
    value = np.zeros((5, 7), np.uint16)
    value[2, 3] = 256 * 12 + 128  # 12.5 m
    Image.fromarray(value).save(folder / "0000000069.png")
    split = tmp_path / "test_files.txt"
    split.write_text(f"{DRIVE} 69 l\n")
    out = tmp_path / "out.npz"
    assert (
        main(
            [
                "--data-path",
                str(root),
                "--split",
                "eigen_benchmark",
                "--split-file",
                str(split),
                "--output",
                str(out),
            ]
        )
        == 0
    )
    (gt,) = load_gt_npz(out)
    assert gt.shape == (5, 7) and gt[2, 3] == 12.5 and np.count_nonzero(gt) == 1


def test_cityscapes_gt_from_disparity(tmp_path):
    root = tmp_path / "cs"
    city, stem = "bonn", "bonn_000001_000019"
    disp = root / "disparity" / "test" / city
    disp.mkdir(parents=True)
    Image.fromarray(np.array([[0, 257, 513]], np.uint16)).save(disp / f"{stem}_disparity.png")
    cam = root / "camera_trainvaltest" / "camera" / "test" / city
    cam.mkdir(parents=True)
    (cam / f"{stem}_camera.json").write_text(
        json.dumps(
            {
                "extrinsic": {"baseline": 0.2, "pitch": 0.0, "z": 1.2},
                "intrinsic": {"fx": 2000.0, "fy": 2000.0, "u0": 1000.0, "v0": 500.0},
            }
        )
    )
    split = tmp_path / "splits" / "cityscapes" / "test_files.txt"
    split.parent.mkdir(parents=True)
    split.write_text(f"{city} {stem}\n")
    assert (
        main(
            [
                "--data-path",
                str(root),
                "--split",
                "cityscapes",
                "--splits-dir",
                str(tmp_path / "splits"),
            ]
        )
        == 0
    )
    depth = np.load(split.parent / "gt_depths" / "000_depth.npy")
    assert np.allclose(depth, [[0.0, 400.0, 200.0]])  # fx * B / d with d = 1 and 2


def test_usage_and_data_errors_are_one_line(tmp_path, kitti_with_lidar, capsys):
    root, split = kitti_with_lidar
    assert main(["--data-path", str(tmp_path / "none"), "--split", "eigen"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--data-path {tmp_path / 'none'} is not a folder" in err
    assert (
        main(
            [
                "--data-path",
                str(root),
                "--split",
                "eigen",
                "--splits-dir",
                str(tmp_path / "nosplits"),
            ]
        )
        == 2
    )
    assert "nosplits/eigen/test_files.txt not found" in capsys.readouterr().err
    split.write_text(f"{DRIVE} 0000000001 l\n{DRIVE} 0000000002 l\n")
    assert main(["--data-path", str(root), "--split", "eigen", "--split-file", str(split)]) == 1
    err = capsys.readouterr().err
    assert "missing velodyne file" in err and "0000000002.bin" in err
    assert f"{split}:2" in err and "Traceback" not in err
    split.write_text(f"{DRIVE} x l\n")
    assert main(["--data-path", str(root), "--split", "eigen", "--split-file", str(split)]) == 2
    assert f"{split}:1: frame 'x'" in capsys.readouterr().err


def test_bad_choice_exits_2_without_traceback(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "monopp.export_gt",
            "--data-path",
            str(tmp_path),
            "--split",
            "kitti",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert "invalid choice: 'kitti'" in result.stderr and "Traceback" not in result.stderr
