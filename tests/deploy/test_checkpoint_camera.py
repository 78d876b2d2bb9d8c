"""The camera a folder-trained checkpoint stores, and monopp.infer using it by default."""

import json

import numpy as np
import pytest
import torch
import yaml
from conftest import TINY_CONFIG
from infer_fixtures import (
    FOLDER_CAMERA,
    TRAIN_HEIGHT,
    TRAIN_WIDTH,
    constant_depth_checkpoint,
    folder_checkpoint,
    tiny_checkpoint,
    write_frames,
)

from monopp.config import load_config
from monopp.data.loader import build_dataset
from monopp.deploy.camera import training_camera
from monopp.geometry import Intrinsics
from monopp.infer import main
from monopp.utils.checkpoint import load_checkpoint, save_checkpoint
from monopp.utils.pointcloud import read_ply

PLANE_DEPTH = 6.0


def camera_K(width, height):
    """FOLDER_CAMERA's K scaled from its 256 x 128 frames to ``width`` x ``height``."""
    c = FOLDER_CAMERA
    K = torch.tensor(
        [[[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]]], dtype=torch.float64
    )
    return Intrinsics(K, c["image_height"], c["image_width"]).scaled(height, width).K[0].numpy()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("camera")
    ckpt = folder_checkpoint(root / "data", root / "folder.pt")
    return {
        "root": root,
        "data": root / "data",
        "ckpt": ckpt,
        "plane": constant_depth_checkpoint(ckpt, root / "plane.pt", PLANE_DEPTH),
        "kitti": tiny_checkpoint(root / "kitti.pt"),
        "same": write_frames(root / "same", 512, 256, 2, seed=7)[0][0].parent,
        "other": write_frames(root / "other", 192, 128, 1, seed=8)[0][0],
    }


def run(capsys, *argv):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exit_:
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err


def test_a_folder_training_set_stores_its_camera(files):
    camera = load_checkpoint(files["ckpt"])["camera"]
    assert np.allclose(camera["K"], camera_K(TRAIN_WIDTH, TRAIN_HEIGHT), rtol=1e-12)
    assert camera["size"] == [TRAIN_WIDTH, TRAIN_HEIGHT]
    assert camera["native_size"] == [256, 128]
    assert (camera["camera_height"], camera["pitch_deg"], camera["roll_deg"]) == (1.3, 2.0, -1.0)
    assert camera["source"] == f"camera file {files['data'] / 'camera.yaml'}"
    # A dataset without camera files (here the in-memory synthetic samples) stores none.
    assert load_checkpoint(files["kitti"])["camera"] is None


def test_infer_uses_the_checkpoint_camera_scaled_to_the_frame(files, capsys, tmp_path):
    out = tmp_path / "out"
    code, stdout, err = run(
        capsys, "--checkpoint", files["plane"], "--input", files["same"] / "frame0.png",
        "--output", out, "--ply", "--quiet",
    )  # fmt: skip
    assert code == 0, err
    assert "warning" not in err
    summary = json.loads((out / "summary.json").read_text())
    source = summary["intrinsics"]["source"]
    assert source.startswith(f"checkpoint camera (camera file {files['data'] / 'camera.yaml'};")
    assert "256x128 frames" in source and "128x64 training size" in source
    assert summary["intrinsics"]["fallback"] is False
    K = camera_K(512, 256)  # fx 460.8, fy 409.6, cx 255.5, cy 120.5
    assert np.allclose(summary["frames"][0]["K"], K, rtol=1e-12)
    # The camera pose is the camera file's too, not the config's 1.65 m / 0 / 0.
    assert summary["camera_height"]["configured"] == 1.3
    assert summary["camera_height_source"] == "checkpoint camera"
    assert (summary["pitch_deg"], summary["roll_deg"]) == (2.0, -1.0)
    assert f"intrinsics: {source}" in stdout.splitlines()
    assert "  K at 512x256: fx 460.80, fy 409.60, cx 255.50, cy 120.50 px" in stdout.splitlines()
    assert "camera height: configured 1.300 m (checkpoint camera)" in stdout
    # The point cloud is the constant-depth plane back-projected with exactly that K.
    points = read_ply(out / "frame0.ply")[0].astype(np.float64)
    v, u = np.divmod(np.arange(512 * 256), 512)
    assert np.allclose(points[:, 2], PLANE_DEPTH, rtol=1e-5)
    assert np.allclose(points[:, 0], PLANE_DEPTH * (u - K[0, 2]) / K[0, 0], atol=1e-4)
    assert np.allclose(points[:, 1], PLANE_DEPTH * (v - K[1, 2]) / K[1, 1], atol=1e-4)


def test_a_frame_of_another_aspect_ratio_is_refused(files, capsys, tmp_path):
    out = tmp_path / "out"
    code, stdout, err = run(
        capsys, "--checkpoint", files["ckpt"], "--input", files["other"], "--output", out,
        "--quiet",
    )  # fmt: skip
    assert code == 2 and stdout == ""
    (line,) = err.strip().splitlines()
    assert line.startswith("monopp.infer: error: ")
    assert str(files["other"]) in line and "192x128" in line and "256x128" in line
    assert "--intrinsics FILE" in line
    assert not out.exists()
    # Given intrinsics, the same frame runs.
    code, _, err = run(
        capsys, "--checkpoint", files["ckpt"], "--input", files["other"], "--output", out,
        "--quiet", "--fx", 150, "--fy", 150, "--cx", 95.5, "--cy", 63.5,
    )  # fmt: skip
    assert code == 0, err


def test_flags_and_camera_files_come_before_the_checkpoint_camera(files, capsys, tmp_path):
    frame = files["same"] / "frame1.png"
    out = tmp_path / "flags"
    code, stdout, err = run(
        capsys, "--checkpoint", files["ckpt"], "--input", frame, "--output", out, "--quiet",
        "--fx", 300, "--fy", 310, "--cx", 255.5, "--cy", 127.5, "--camera-height", 1.45,
    )  # fmt: skip
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["intrinsics"]["source"] == "--fx/--fy/--cx/--cy"
    assert summary["frames"][0]["K"][1][1] == 310
    assert summary["camera_height"]["configured"] == 1.45
    assert "intrinsics: --fx/--fy/--cx/--cy" in stdout
    camera = tmp_path / "other.yaml"
    camera.write_text(yaml.safe_dump(dict(fx=0.7, fy=1.5, cx=0.5, cy=0.5, normalized=True)))
    out = tmp_path / "file"
    code, stdout, err = run(
        capsys, "--checkpoint", files["ckpt"], "--input", frame, "--output", out, "--quiet",
        "--intrinsics", camera,
    )  # fmt: skip
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["intrinsics"]["source"] == f"camera file {camera}"
    assert summary["frames"][0]["K"][0][0] == pytest.approx(0.7 * 512)
    # The camera file has no height: the checkpoint camera's applies.
    assert summary["camera_height"]["configured"] == 1.3
    assert f"intrinsics: camera file {camera}" in stdout


def test_a_kitti_checkpoint_keeps_the_kitti_default(files, capsys, tmp_path):
    out = tmp_path / "out"
    code, stdout, err = run(
        capsys, "--checkpoint", files["kitti"], "--input", files["other"], "--output", out,
        "--quiet",
    )  # fmt: skip
    assert code == 0, err
    (line,) = err.strip().splitlines()
    assert "warning: no intrinsics given" in line and "KITTI's normalised K" in line
    assert "intrinsics: KITTI normalised K (fallback)" in stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["intrinsics"]["fallback"] is True
    K = Intrinsics.from_normalized(0.58, 1.92, 0.5, 0.5, 128, 192).K[0].double().numpy()
    assert np.allclose(summary["frames"][0]["K"], K)
    assert summary["camera_height_source"] == "checkpoint data.camera_height"


def test_a_folder_checkpoint_without_a_camera_names_the_file_to_pass(files, capsys, tmp_path):
    state = load_checkpoint(files["ckpt"])
    del state["camera"]  # as saved before checkpoints carried their camera
    old = save_checkpoint(state, tmp_path / "old.pt")
    code, _, err = run(
        capsys, "--checkpoint", old, "--input", files["other"], "--output", tmp_path / "out",
        "--quiet",
    )  # fmt: skip
    assert code == 0, err
    (line,) = err.strip().splitlines()
    assert "warning: no intrinsics given" in line and "trained on 'folder'" in line
    assert f"--intrinsics {files['data'] / 'camera.yaml'}" in line


def test_a_training_set_of_several_cameras_stores_none(tmp_path):
    for name, fx in (("a", 200.0), ("b", 260.0)):
        write_frames(tmp_path / name, 128, 64, 3, seed=1)
        (tmp_path / name / "camera.yaml").write_text(
            yaml.safe_dump(dict(fx=fx, fy=fx, cx=63.5, cy=31.5))
        )
    split = tmp_path / "split.txt"
    split.write_text("a 1\nb 1\n")
    cfg = load_config([TINY_CONFIG], ["data.dataset=folder", f"data.data_path={tmp_path}"])
    assert training_camera(build_dataset(cfg.data, split, mode="train")) is None
    split.write_text("a 1\na 1\n")  # one camera (K in pixels of the 128 x 64 frames)
    camera = training_camera(build_dataset(cfg.data, split, mode="train"))
    assert camera["native_size"] == [128, 64] and camera["K"][0][0] == 200.0
    assert camera["camera_height"] == cfg.data.camera_height  # the file has none
