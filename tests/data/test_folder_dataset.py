import json

import numpy as np
import pytest
import torch
from PIL import Image

from monopp.data.folder import (
    FolderDataset,
    find_sequences,
    main,
    make_split,
    read_camera_file,
    select_frames,
)
from monopp.data.images import DataError


def smooth_frame(k, size=(64, 48)):
    """A smooth image whose brightness encodes the frame number k (survives MJPG)."""
    w, h = size
    x = np.linspace(0, 40, w)[None, :, None]
    y = np.linspace(0, 20, h)[:, None, None]
    return np.clip(20 + 15 * k + x + y + np.zeros((1, 1, 3)), 0, 255).astype(np.uint8)


def write_frames(folder, levels, size=(64, 48)):
    """Frames whose content is smooth_frame(level): equal levels = a static car."""
    folder.mkdir(parents=True, exist_ok=True)
    for i, level in enumerate(levels):
        Image.fromarray(smooth_frame(level, size)).save(folder / f"frame_{i:04d}.png")


def write_video(path, count, size=(64, 48)):
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, size)
    assert writer.isOpened()
    for k in range(count):
        writer.write(smooth_frame(k, size)[..., ::-1].copy())
    writer.release()


CAMERA = (
    "fx: 32.0\nfy: 30.0\ncx: 31.5\ncy: 23.5\nimage_width: 64\nimage_height: 48\n"
    "camera_height: 1.3\npitch_deg: 1.5\n"
)


def test_camera_file_formats(tmp_path):
    (tmp_path / "a.yaml").write_text(CAMERA)
    cam = read_camera_file(tmp_path / "a.yaml")
    assert np.allclose(cam["K"], [[32, 0, 31.5], [0, 30, 23.5], [0, 0, 1]])
    assert cam["size"] == (64, 48) and not cam["normalized"]
    assert (cam["camera_height"], cam["pitch_deg"], cam["roll_deg"]) == (1.3, 1.5, None)
    (tmp_path / "b.json").write_text(json.dumps([[0.58, 0, 0.5], [0, 1.92, 0.5], [0, 0, 1]]))
    cam = read_camera_file(tmp_path / "b.json")  # manydepth's intrinsics json: normalised
    assert cam["normalized"] and cam["K"][1, 1] == 1.92
    (tmp_path / "c.yaml").write_text("fx: 1\nfy: 2\n")
    with pytest.raises(DataError, match=r"c.yaml lacks cx, cy"):
        read_camera_file(tmp_path / "c.yaml")
    (tmp_path / "d.yaml").write_text("K: [[1, 0], [0, 1]]\n")
    with pytest.raises(DataError, match="K must be 3x3"):
        read_camera_file(tmp_path / "d.yaml")


def test_select_frames_edges_stride_and_static():
    thumbs = np.stack(
        [np.full((4, 8), v, np.float32) for v in [0.0, 0.1, 0.2, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]]
    )
    kept, counts = select_frames(thumbs, (-1, 1), stride=1, min_diff=0.01)
    # frames 0 and 9 have no neighbour; 2 and 3 are identical (static): both dropped
    assert kept == [1, 4, 5, 6, 7, 8]
    assert counts == {"frames": 10, "edge": 2, "stride": 0, "static": 2, "kept": 6}
    kept, counts = select_frames(thumbs, (-1, 1), stride=3, min_diff=0.01)
    assert kept == [1, 4, 7] and counts["stride"] == 5
    kept, _ = select_frames(thumbs, (-2, 1), stride=1, min_diff=0.01)
    assert kept == [3, 4, 5, 6, 7, 8]  # t-2 and t+1 exist; 2 equals its t+1 (static)
    kept, _ = select_frames(thumbs, (-1, 1), stride=1, min_diff=0.2)
    assert kept == []


def test_split_tool_on_folders_and_a_video(tmp_path, capsys):
    write_frames(tmp_path / "drive_a", [0, 1, 2, 2, 3, 4, 5])  # frame 3 repeats frame 2
    write_video(tmp_path / "dash.avi", 6)
    (tmp_path / "camera.yaml").write_text(CAMERA)
    assert find_sequences(tmp_path) == ["dash.avi", "drive_a"]
    train, val, stats = make_split(tmp_path, min_diff=0.02)
    assert stats["drive_a"]["static"] == 2 and stats["drive_a"]["edge"] == 2
    assert train == [
        "dash.avi 1",
        "dash.avi 2",
        "dash.avi 3",
        "dash.avi 4",
        "drive_a 1",
        "drive_a 4",
        "drive_a 5",
    ]
    out = tmp_path / "splits" / "mine"
    status = main(
        [
            "--data-path",
            str(tmp_path),
            "--out",
            str(out / "train_files.txt"),
            "--val-out",
            str(out / "val_files.txt"),
            "--val-fraction",
            "0.25",
            "--min-diff",
            "0.02",
        ]
    )
    assert status == 0
    assert (out / "train_files.txt").read_text() == (
        "dash.avi 1\ndash.avi 2\ndash.avi 3\ndrive_a 1\ndrive_a 4\n"
    )
    assert (out / "val_files.txt").read_text() == "dash.avi 4\ndrive_a 5\n"
    assert "drive_a: 7 frames, 3 kept (2 at the ends, 0 by stride, 2 near-static)" in (
        capsys.readouterr().out
    )


def test_split_tool_usage_errors(tmp_path, capsys):
    assert main(["--data-path", str(tmp_path / "nope"), "--out", "x.txt"]) == 2
    assert f"--data-path {tmp_path / 'nope'} is not a folder" in capsys.readouterr().err
    assert main(["--data-path", str(tmp_path), "--out", "x.txt", "--stride", "0"]) == 2
    assert main(["--data-path", str(tmp_path), "--out", "x.txt"]) == 2
    assert "no folders of frames or videos" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["--out", "x.txt"])
    assert info.value.code == 2


def test_folder_dataset_frames_k_and_camera(tmp_path):
    write_frames(tmp_path / "drive_a", [0, 1, 2, 3])
    (tmp_path / "camera.yaml").write_text(CAMERA)
    (tmp_path / "s.txt").write_text("drive_a 1\ndrive_a 3\n")
    ds = FolderDataset(
        tmp_path, tmp_path / "s.txt", height=24, width=32, flip_prob=0, color_jitter_prob=0
    )
    s = ds[0]
    levels = {o: img.mean().item() * 255 for o, img in [(0, s.target), *s.sources.items()]}
    assert levels[-1] < levels[0] < levels[1]
    assert levels[0] == pytest.approx(smooth_frame(1).mean(), abs=1.0)
    assert torch.allclose(s.K, torch.tensor([[16.0, 0, 15.5], [0, 15.0, 11.5], [0, 0, 1]]))
    assert s.camera_height == 1.3 and s.normal[2].item() == pytest.approx(np.sin(np.radians(1.5)))
    with pytest.raises(DataError, match=r"frame 4 does not exist: .*drive_a has 4 frames.*s.txt:2"):
        ds[1]
    # a sequence's own camera file wins; normalised values use from_normalized
    (tmp_path / "drive_a" / "camera.json").write_text(
        json.dumps({"fx": 0.58, "fy": 1.92, "cx": 0.5, "cy": 0.5, "normalized": True})
    )
    s = FolderDataset(
        tmp_path, tmp_path / "s.txt", height=24, width=32, flip_prob=0, camera_height=1.7
    )[0]
    assert torch.allclose(
        s.K, torch.tensor([[0.58 * 32, 0, 15.5], [0, 1.92 * 24, 11.5], [0, 0, 1]])
    )
    assert s.camera_height == 1.7  # not in that file: the configured value


def test_folder_dataset_reads_videos(tmp_path):
    write_video(tmp_path / "dash.avi", 6)
    (tmp_path / "dash.yaml").write_text(CAMERA)
    (tmp_path / "s.txt").write_text("dash.avi 4\ndash.avi 2\ndash.avi 5\n")
    ds = FolderDataset(
        tmp_path, tmp_path / "s.txt", height=48, width=64, flip_prob=0, color_jitter_prob=0
    )
    for index, frame in ((0, 4), (1, 2)):
        s = ds[index]
        for offset, img in [(0, s.target), *s.sources.items()]:
            expected = smooth_frame(frame + offset).astype(np.float32) / 255
            assert abs(img.permute(1, 2, 0).numpy().mean() - expected.mean()) < 3 / 255
    with pytest.raises(DataError, match=r"dash.avi has no frame 6.*s.txt:3"):
        ds[2]


def test_missing_camera_file_is_an_error(tmp_path):
    write_frames(tmp_path / "d", [0, 1, 2])
    (tmp_path / "s.txt").write_text("d 1\n")
    with pytest.raises(DataError, match=r"no camera file for sequence .*write camera.yaml"):
        FolderDataset(tmp_path, tmp_path / "s.txt", 24, 32)[0]


def test_split_tool_names_a_truncated_frame_in_one_line_and_writes_nothing(tmp_path, capsys):
    write_frames(tmp_path / "drive", [0, 1, 2, 3, 4])
    bad = tmp_path / "drive" / "frame_0002.png"
    bad.write_bytes(bad.read_bytes()[:200])  # cut inside the pixel data
    out = tmp_path / "splits" / "train_files.txt"
    status = main(["--data-path", str(tmp_path), "--out", str(out)])
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert status == 1 and len(err) == 1  # (besides the progress bar)
    assert "unreadable frame" in err[0] and str(bad) in err[0] and "Traceback" not in err[0]
    assert not out.exists()
