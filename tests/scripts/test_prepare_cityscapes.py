import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "prepare_cityscapes.py"


def frame(k):
    """A 64 x 32 raw frame; the brightness encodes k, the bottom quarter is the 'ego car'."""
    image = np.full((32, 64, 3), 10 + 8 * k, np.uint8)
    image[24:] = 255
    return image


def raw_cityscapes(root, frames=range(15, 24)):
    for k in frames:
        for seq in ("000000", "000001"):
            folder = root / "leftImg8bit_sequence" / "train" / "aachen"
            folder.mkdir(parents=True, exist_ok=True)
            Image.fromarray(frame(k)).save(folder / f"aachen_{seq}_{k:06d}_leftImg8bit.png")
    cam = root / "camera" / "train" / "aachen"
    cam.mkdir(parents=True)
    for name in ("aachen_000000_000019", "aachen_000000_000030"):  # the first one is used
        fx = 64.0 if name.endswith("19") else 1.0
        (cam / f"{name}_camera.json").write_text(
            json.dumps(
                {
                    "intrinsic": {"fx": fx, "fy": 66.0, "u0": 34.0, "v0": 15.0},
                    "extrinsic": {"z": 1.22, "pitch": 0.038, "baseline": 0.21},
                }
            )
        )
    # sequence 000001 has no camera json: skipped with a warning


def run(*args):
    return subprocess.run(
        [sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True
    )


@pytest.fixture
def prepared(tmp_path):
    raw_cityscapes(tmp_path / "raw")
    out = tmp_path / "out"
    result = run(
        "--raw",
        tmp_path / "raw",
        "--out",
        out,
        "--width",
        32,
        "--height",
        16,
        "--workers",
        2,
        "--quality",
        90,
        "--split-out",
        tmp_path / "train_files.txt",
    )
    return tmp_path, out, result


def test_triplets_crop_intrinsics_and_info(prepared):
    tmp_path, out, result = prepared
    assert result.returncode == 0, result.stderr
    assert "no camera json aachen_000001_*_camera.json" in result.stderr
    stems = sorted(p.stem for p in (out / "aachen").glob("*.jpg"))
    # frames 15..23 with gap 2: targets 17..21 of sequence 000000
    assert stems == [f"aachen_000000_{k:06d}" for k in range(17, 22)]
    image = np.asarray(Image.open(out / "aachen" / "aachen_000000_000019.jpg")).astype(float)
    assert image.shape == (12, 96, 3)  # 3 x 32 wide, the top 0.75 of 16 rows
    for third, k in enumerate((17, 19, 21)):
        part = image[:, 32 * third : 32 * (third + 1)]
        assert abs(part.mean() - (10 + 8 * k)) < 3  # t-2 | t | t+2, no ego-car rows
    cam = [
        float(v) for v in (out / "aachen" / "aachen_000000_000019_cam.txt").read_text().split(",")
    ]
    assert cam == pytest.approx([32.0, 0, 17.0, 0, 33.0, 7.5, 0, 0, 1])  # x 1/2, x 1/2
    info = json.loads((out / "prepare_info.json").read_text())
    assert info["jpeg_quality"] == 90 and info["jpeg_subsampling"] == "4:2:0"
    assert info["written"] == 5 and info["frame_size"] == [32, 12]
    split = (tmp_path / "train_files.txt").read_text().splitlines()
    assert split == [f"aachen aachen_000000_{k:06d}" for k in range(17, 22)]


def test_rerun_keeps_outputs_and_the_loader_reads_them(prepared):
    from monopp.data.cityscapes import CityscapesPreprocessedDataset

    tmp_path, out, _ = prepared
    again = run(
        "--raw", tmp_path / "raw", "--out", out, "--width", 32, "--height", 16, "--workers", 1
    )
    assert again.returncode == 0 and "0 written, 5 kept" in again.stdout
    ds = CityscapesPreprocessedDataset(
        out, tmp_path / "train_files.txt", 12, 32, flip_prob=0, color_jitter_prob=0
    )
    s = ds[1]  # target frame 18
    levels = [img.mean().item() * 255 for img in (s.sources[-1], s.target, s.sources[1])]
    assert levels == pytest.approx([10 + 8 * 16, 10 + 8 * 18, 10 + 8 * 20], abs=3)


def test_usage_errors(tmp_path):
    result = run("--raw", tmp_path / "none", "--out", tmp_path / "o")
    assert result.returncode == 2 and f"--raw {tmp_path / 'none'} is not a folder" in result.stderr
    result = run("--raw", tmp_path, "--out", tmp_path / "o")
    assert result.returncode == 2 and "no leftImg8bit_sequence/train folder" in result.stderr
    assert "Traceback" not in result.stderr
