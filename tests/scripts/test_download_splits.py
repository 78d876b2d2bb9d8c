import hashlib
import importlib.util
import sys
from pathlib import Path

import pytest
from conftest import require_shared

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "download_splits.py"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("download_splits_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the file runs
    spec.loader.exec_module(module)
    yield module
    del sys.modules[spec.name]


def test_the_table_matches_protocol_section_1(script):
    lines = {f.path: f.lines for f in script.FILES}
    assert lines == {
        "eigen/test_files.txt": 697,
        "eigen_benchmark/test_files.txt": 652,
        "eigen_zhou/train_files.txt": 39810,
        "eigen_zhou/val_files.txt": 4424,
        "cityscapes/test_files.txt": 1525,
        "cityscapes_preprocessed/train_files.txt": 69731,
        "cityscapes_preprocessed/val_files.txt": 7621,
    }
    assert len(script.EXTRA_FILES) == 12
    assert all(len(f.md5) == 32 for f in script.FILES + script.EXTRA_FILES)
    url = script.URL.format(
        repo=script.SOURCES[0][0], commit=script.SOURCES[0][1], path="eigen/test_files.txt"
    )
    assert url == (
        "https://raw.githubusercontent.com/nianticlabs/manydepth/"
        "a36212bda725438c0b96ce0793a92f9c148914bf/splits/eigen/test_files.txt"
    )


def test_verify_names_every_mismatch(script):
    spec = script.SplitFile("x.txt", 2, 8, hashlib.md5(b"a 1\nb 2\n").hexdigest())
    assert script.verify(b"a 1\nb 2\n", spec) == []
    problems = script.verify(b"a 1\nb 22\nc\n", spec)
    assert problems[0].startswith(f"md5 mismatch: expected {spec.md5}, got ")
    assert "line count mismatch: expected 2, got 3" in problems[1]
    assert "size mismatch: expected 8 bytes, got 11" in problems[2]


def test_from_shared_copies_verified_files(script, tmp_path, capsys):
    shared_dir = require_shared(*(f"splits/{spec.path}" for spec in script.FILES))
    out = tmp_path / "splits"
    assert script.main(["--out", str(out), "--from-dir", str(shared_dir / "splits")]) == 0
    for spec in script.FILES:
        data = (out / spec.path).read_bytes()
        assert hashlib.md5(data).hexdigest() == spec.md5 and data.count(b"\n") == spec.lines
    assert "7 files verified" in capsys.readouterr().out
    # a second run finds them in place
    assert script.main(["--out", str(out), "--from-dir", str(shared_dir / "splits")]) == 0
    assert capsys.readouterr().out.count("(already there)") == 7


def test_a_corrupted_copy_fails_and_is_not_written(script, tmp_path, capsys):
    shared_dir = require_shared(*(f"splits/{spec.path}" for spec in script.FILES))
    source = tmp_path / "copy"
    for spec in script.FILES:
        (source / spec.path).parent.mkdir(parents=True, exist_ok=True)
        (source / spec.path).write_bytes((shared_dir / "splits" / spec.path).read_bytes())
    bad = source / "eigen" / "test_files.txt"
    bad.write_bytes(bad.read_bytes().replace(b"0000000069", b"0000000070", 1))
    out = tmp_path / "out"
    assert script.main(["--out", str(out), "--from-dir", str(source)]) == 1
    err = capsys.readouterr().err
    assert f"FAILED  {bad}: md5 mismatch: expected 53d6e3dd982d33e1f80580b96b6ca40b" in err
    assert "1 of 7 files failed" in err
    assert not (out / "eigen" / "test_files.txt").exists()
    assert (out / "eigen_zhou" / "val_files.txt").is_file()  # the good ones were written
    (source / "cityscapes" / "test_files.txt").unlink()
    assert script.main(["--out", str(tmp_path / "out2"), "--from-dir", str(source)]) == 1
    assert "cityscapes/test_files.txt: not found in" in capsys.readouterr().err


def test_usage_errors(script, tmp_path, capsys):
    assert script.main(["--from-dir", str(tmp_path / "none"), "--out", str(tmp_path)]) == 2
    assert f"--from-dir {tmp_path / 'none'} is not a folder" in capsys.readouterr().err
    (tmp_path / "file").write_text("")
    assert script.main(["--out", str(tmp_path / "file")]) == 2
