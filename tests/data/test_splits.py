from collections import Counter

import pytest
from conftest import require_shared

from monopp.data.splits import (
    SplitError,
    parse_cityscapes_split,
    parse_kitti_split,
    read_split_lines,
    split_path,
    write_split,
)


def write(tmp_path, text, name="files.txt"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_kitti_lines_frames_are_ints_and_sides_map_to_cameras(tmp_path):
    path = write(
        tmp_path,
        "2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n"
        "2011_09_29/2011_09_29_drive_0026_sync 1 r\n"
        "2011_09_26/2011_09_26_drive_0002_sync 7 3\n"
        "seq_a 12\n"
        "image\n",
    )
    items = parse_kitti_split(path)
    assert [(i.folder, i.frame, i.side) for i in items] == [
        ("2011_09_26/2011_09_26_drive_0002_sync", 69, "l"),
        ("2011_09_29/2011_09_29_drive_0026_sync", 1, "r"),
        ("2011_09_26/2011_09_26_drive_0002_sync", 7, "3"),
        ("seq_a", 12, None),
        ("image", 0, None),
    ]
    assert [i.camera for i in items] == [2, 3, 3, 2, 2]
    assert items[1].date == "2011_09_29"
    assert items[3].line.number == 4 and items[3].line.where == f"{path}:4"


@pytest.mark.parametrize(
    ("text", "line", "words"),
    [
        ("a 1 l\n\nb 2 l\n", 2, ["empty line"]),
        ("a 1 l\nb x1 l\n", 2, ["'x1'", "not a non-negative integer"]),
        ("a 1 l\nb 2 l\nc -3 l\n", 3, ["'-3'"]),
        ("a 1 q\n", 1, ["side 'q'"]),
        ("a 1 l extra\n", 1, ["'folder frame side'", "got 4 fields"]),
        ("a 1 l\n   \n", 2, ["empty line"]),
    ],
)
def test_malformed_kitti_lines_name_file_and_line(tmp_path, text, line, words):
    path = write(tmp_path, text)
    with pytest.raises(SplitError) as info:
        parse_kitti_split(path)
    message = str(info.value)
    assert f"{path}:{line}:" in message
    for word in words:
        assert word in message


def test_sequence_lines_reject_a_side(tmp_path):
    path = write(tmp_path, "drive 3\ndrive 4 l\n")
    with pytest.raises(SplitError, match=r":2: expected 'sequence frame', got 3 fields"):
        parse_kitti_split(path, sides=False)


def test_missing_empty_and_final_newline(tmp_path):
    with pytest.raises(SplitError, match="split file not found"):
        read_split_lines(tmp_path / "nope.txt")
    with pytest.raises(SplitError, match="has no lines"):
        read_split_lines(write(tmp_path, ""))
    # FUMET's copy lacks the final newline: same lines
    assert len(read_split_lines(write(tmp_path, "a 1 l\nb 2 l"))) == 2
    assert len(read_split_lines(write(tmp_path, "a 1 l\r\nb 2 l\r\n"))) == 2


def test_cityscapes_lines(tmp_path):
    path = write(tmp_path, "ulm ulm_000002_000025\nleverkusen leverkusen_000039_000019\n")
    items = parse_cityscapes_split(path)
    assert [(i.city, i.stem) for i in items] == [
        ("ulm", "ulm_000002_000025"),
        ("leverkusen", "leverkusen_000039_000019"),
    ]
    with pytest.raises(SplitError, match=r":2: stem 'bonn_000001_000019' does not start"):
        parse_cityscapes_split(write(tmp_path, "ulm ulm_000002_000025\nulm bonn_000001_000019\n"))
    with pytest.raises(SplitError, match=r":1: expected 'city stem', got 1 fields"):
        parse_cityscapes_split(write(tmp_path, "ulm\n"))


def test_split_path_names_and_files(tmp_path):
    train = tmp_path / "mine" / "train_files.txt"
    assert write_split(train, ["a 1 l", "a 2 l"]) == 2
    assert train.read_text() == "a 1 l\na 2 l\n"
    assert split_path(tmp_path, "mine", "train") == train
    assert split_path(tmp_path / "elsewhere", train, "test") == train  # an explicit file
    with pytest.raises(SplitError, match=r"val_files.txt.*holds \['train_files.txt'\]"):
        split_path(tmp_path, "mine", "val")
    with pytest.raises(SplitError, match="download_splits.py"):
        split_path(tmp_path, "eigen", "test")
    with pytest.raises(ValueError, match="mode"):
        split_path(tmp_path, "mine", "training")


OFFICIAL = {
    "eigen/test_files.txt": 697,
    "eigen_benchmark/test_files.txt": 652,
    "eigen_zhou/train_files.txt": 39810,
    "eigen_zhou/val_files.txt": 4424,
    "cityscapes/test_files.txt": 1525,
    "cityscapes_preprocessed/train_files.txt": 69731,
    "cityscapes_preprocessed/val_files.txt": 7621,
}


@pytest.mark.parametrize(("name", "count"), OFFICIAL.items())
def test_shared_split_copies_parse_with_their_line_counts(name, count):
    path = require_shared(f"splits/{name}") / "splits" / name
    if name.startswith("cityscapes"):
        items = parse_cityscapes_split(path)
    else:
        items = parse_kitti_split(path)
    assert len(items) == count


def test_shared_split_facts():
    needed = ["eigen/test_files.txt", "eigen_benchmark/test_files.txt",
              "eigen_zhou/train_files.txt", "cityscapes/test_files.txt"]  # fmt: skip
    shared_dir = require_shared(*(f"splits/{name}" for name in needed))
    eigen = parse_kitti_split(shared_dir / "splits" / "eigen" / "test_files.txt")
    assert {i.side for i in eigen} == {"l"} and sum(i.frame == 0 for i in eigen) == 22
    assert len({i.folder for i in eigen}) == 28
    assert eigen[0].frame == 69  # "0000000069"
    per_date = Counter(i.date for i in eigen)
    assert per_date == {
        "2011_09_26": 522,
        "2011_09_28": 25,
        "2011_09_29": 25,
        "2011_09_30": 75,
        "2011_10_03": 50,
    }
    bench = parse_kitti_split(shared_dir / "splits" / "eigen_benchmark" / "test_files.txt")
    assert min(i.frame for i in bench) == 5
    assert {(i.folder, i.frame) for i in bench} < {(i.folder, i.frame) for i in eigen}
    zhou = parse_kitti_split(shared_dir / "splits" / "eigen_zhou" / "train_files.txt")
    assert Counter(i.side for i in zhou) == {"l": 19956, "r": 19854}
    assert min(i.frame for i in zhou) == 1
    city = parse_cityscapes_split(shared_dir / "splits" / "cityscapes" / "test_files.txt")
    assert Counter(i.city for i in city) == {
        "berlin": 544,
        "bielefeld": 181,
        "bonn": 46,
        "leverkusen": 58,
        "mainz": 298,
        "munich": 398,
    }
