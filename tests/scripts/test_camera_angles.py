"""scripts/camera_angles.py on real KITTI odometry frames (with their GT poses) and bad input."""

import json

import numpy as np
import pytest
from conftest import require_shared
from script_modules import script_module

CLIP = "data/kitti_odometry_clips/VisualOdometry/KITTI_sequence_2"
CAMERA = "fx: 718.856\nfy: 718.856\ncx: 607.1928\ncy: 185.2157\ncamera_height: 1.65\n"


def _frames(tmp_path, shared, count):
    frames = tmp_path / "frames"
    frames.mkdir()
    for k in range(count):
        name = f"{k:06d}.png"
        (frames / name).symlink_to(shared / CLIP / "image_l" / name)
    (tmp_path / "camera.yaml").write_text(CAMERA)
    return frames


def test_real_frames_with_gt_poses(tmp_path, capsys):
    shared = require_shared(CLIP + "/poses.txt", CLIP + "/image_l/000005.png")
    frames = _frames(tmp_path, shared, 6)
    poses = tmp_path / "poses.txt"
    np.savetxt(poses, np.loadtxt(shared / CLIP / "poses.txt")[:6])
    out = tmp_path / "angles.json"
    with script_module("camera_angles") as module:
        code = module.main(
            [
                "--frames",
                str(frames),
                "--camera",
                str(tmp_path / "camera.yaml"),
                "--poses",
                str(poses),
                "--out",
                str(out),
            ]
        )
    assert code == 0
    result = json.loads(out.read_text())
    assert len(result["pairs"]) == 5
    summary = result["summary"]
    # measured on these five pairs: direction of travel 0.9-1.4 deg, the features' plane
    # 2.2-3.2 deg under the two-view pose, camera height 1.74-1.83 m under the GT pose
    # (KITTI's is 1.65 m: on this ramp the features' plane is not the lane's)
    assert summary["direction_pitch_deg"]["pairs"] == 5
    assert -0.5 < summary["direction_pitch_deg"]["median"] < 2.0
    assert 1.5 < summary["gt_plane_height_m"]["median"] < 1.95
    verdict = result["verdict"]
    assert verdict["difference_deg"] == pytest.approx(
        summary["plane_pitch_deg"]["median"] - summary["direction_pitch_deg"]["median"]
    )
    printed = capsys.readouterr().out
    assert "road plane (GT pose): camera height (m)" in printed
    assert ("agree within" in printed) == verdict["agree"]


def test_bad_input_is_named(tmp_path, capsys):
    frames = tmp_path / "frames"
    frames.mkdir()
    (tmp_path / "camera.yaml").write_text("fx: 700\nfy: 700\ncx: 600\n")
    with script_module("camera_angles") as module:
        with pytest.raises(SystemExit) as err:
            module.main(["--frames", str(frames), "--camera", str(tmp_path / "camera.yaml")])
        assert err.value.code == 2
        assert "has 0 images" in capsys.readouterr().err
        for k in range(3):
            (frames / f"{k:06d}.png").write_bytes(b"")
        with pytest.raises(SystemExit, match="lacks cy"):
            module.main(["--frames", str(frames), "--camera", str(tmp_path / "camera.yaml")])
        (tmp_path / "camera.yaml").write_text(CAMERA)
        (tmp_path / "poses.txt").write_text("1 0 0 0\n")
        with pytest.raises(SystemExit, match="expected at least 3 rows"):
            module.main(
                [
                    "--frames",
                    str(frames),
                    "--camera",
                    str(tmp_path / "camera.yaml"),
                    "--poses",
                    str(tmp_path / "poses.txt"),
                ]
            )
        with pytest.raises(SystemExit):
            module.main(
                [
                    "--frames",
                    str(frames),
                    "--camera",
                    str(tmp_path / "camera.yaml"),
                    "--trapezoid",
                    "0.5,0.4",
                ]
            )
        assert "expected six numbers" in capsys.readouterr().err
