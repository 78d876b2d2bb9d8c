import pytest
from kitti_layout import DRIVE, tiny_kitti, write_split

from monopp.data.check import main


@pytest.fixture
def kitti(tmp_path):
    tiny_kitti(tmp_path / "kitti", frames=6)
    write_split(
        tmp_path / "splits" / "mine" / "train_files.txt", [f"{DRIVE} {k} l" for k in range(1, 5)]
    )
    config = tmp_path / "data.yaml"
    config.write_text(
        f"data:\n  data_path: {tmp_path / 'kitti'}\n"
        f"  splits_dir: {tmp_path / 'splits'}\n  split: mine\n"
    )
    return tmp_path, config


def test_a_good_split_passes_with_a_summary(kitti, capsys):
    root, config = kitti
    assert main(["--config", str(config)]) == 0
    out = capsys.readouterr().out
    assert "4 lines, 4 ok, 0 with problems" in out
    assert "image sizes: 40x24 x6" in out and "extensions: .png x6" in out  # distinct files


def test_missing_frames_and_neighbours_are_named_with_the_line(kitti, capsys):
    root, config = kitti
    write_split(
        root / "splits" / "mine" / "train_files.txt",
        [f"{DRIVE} 1 l", f"{DRIVE} 5 l", f"{DRIVE} 9 l"],
    )
    assert main(["--config", str(config)]) == 1
    out = capsys.readouterr().out
    assert "3 lines, 1 ok, 2 with problems" in out
    assert "missing neighbour: 3" in out and "missing target: 1" in out  # files 6, 8, 10; 9
    assert f"0000000006.png (needed by {root / 'splits/mine/train_files.txt'}:2" in out
    assert "0000000009.png" in out and "train_files.txt:3" in out
    # the test mode needs no neighbours
    write_split(root / "splits" / "mine" / "test_files.txt", [f"{DRIVE} 5 l"])
    assert main(["--config", str(config), "--mode", "test"]) == 0


def test_wrong_extension_and_truncated_images(kitti, capsys):
    root, config = kitti
    assert main(["--config", str(config), "data.image_ext=jpg"]) == 1
    assert "(.png exists: wrong data.image_ext?)" in capsys.readouterr().out
    frame = root / "kitti" / DRIVE / "image_02" / "data" / "0000000002.png"
    frame.write_bytes(frame.read_bytes()[:200])
    assert main(["--config", str(config)]) == 0  # the header alone still reads
    capsys.readouterr()
    assert main(["--config", str(config), "--decode"]) == 1
    out = capsys.readouterr().out
    assert "unreadable image: 1" in out and "0000000002.png" in out


def test_usage_errors_exit_2_with_one_line(kitti, capsys):
    root, config = kitti
    assert main(["--config", str(config), "data.heigth=3"]) == 2
    assert "data.heigth: unknown key (did you mean 'data.height'?)" in capsys.readouterr().err
    assert main(["--config", str(config), "--split", "nothere"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nothere/train_files.txt" in err
    assert main(["--config", str(config), f"data.data_path={root / 'none'}"]) == 2
    assert f"data.data_path {root / 'none'} is not a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["--mode", "training"])
    assert info.value.code == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_a_malformed_split_line_is_reported(kitti, capsys):
    root, config = kitti
    write_split(root / "splits" / "mine" / "train_files.txt", [f"{DRIVE} 1 l", f"{DRIVE} one l"])
    assert main(["--config", str(config)]) == 1
    assert "train_files.txt:2: frame 'one'" in capsys.readouterr().err
