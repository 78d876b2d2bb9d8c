import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "prepare_cityscapes.py"


def frame(k):
    """A 64 x 32 raw frame; the brightness encodes k, the bottom quarter is the 'ego car'."""
    image = np.full((32, 64, 3), 10 + 8 * k, np.uint8)
    image[24:] = 255
    return image


def camera(fx, z, pitch, yaw):
    """A camera json of a 64 x 32 'full resolution' frame (PROTOCOL F.2 extrinsics)."""
    extrinsic = {"baseline": 0.21, "pitch": pitch, "roll": 0.0, "yaw": yaw, "x": 1.7, "z": z}
    return {"intrinsic": {"fx": fx, "fy": 66.0, "u0": 34.0, "v0": 15.0}, "extrinsic": extrinsic}


VARIANT_A = dict(z=1.22, pitch=0.038, yaw=-0.0195)  # PROTOCOL F.2, aachen
VARIANT_B = dict(z=1.18, pitch=0.05, yaw=0.007)  # bochum


def raw_cityscapes(root, frames=range(15, 24)):
    """aachen (variant A; sequence 000001 without json) and bochum (variant B), frames 15..23."""
    sequences = [("aachen", "000000"), ("aachen", "000001"), ("bochum", "000000")]
    for city, seq in sequences:
        folder = root / "leftImg8bit_sequence" / "train" / city
        folder.mkdir(parents=True, exist_ok=True)
        for k in frames:
            Image.fromarray(frame(k)).save(folder / f"{city}_{seq}_{k:06d}_leftImg8bit.png")
    jsons = {
        "aachen_000000_000019": camera(64.0, **VARIANT_A),  # the first one is used
        "aachen_000000_000030": camera(1.0, z=9.0, pitch=0.3, yaw=0.0),
        "bochum_000000_000019": camera(64.0, **VARIANT_B),
    }
    for name, data in jsons.items():
        cam = root / "camera" / "train" / name.split("_")[0]
        cam.mkdir(parents=True, exist_ok=True)
        (cam / f"{name}_camera.json").write_text(json.dumps(data))
    # sequence aachen 000001 has no camera json: skipped with a warning


TARGETS = [f"{city}_000000_{k:06d}" for city in ("aachen", "bochum") for k in range(17, 22)]


def run(*args):
    return subprocess.run(
        [sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=300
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
    assert info["written"] == 10 and info["frame_size"] == [32, 12]
    split = (tmp_path / "train_files.txt").read_text().splitlines()
    assert split == [f"{stem.split('_')[0]} {stem}" for stem in TARGETS]


def test_camera_json_beside_each_triplet(prepared):
    tmp_path, out, result = prepared
    assert result.returncode == 0, result.stderr
    raw = tmp_path / "raw" / "camera" / "train"
    for stem in TARGETS:
        city = stem.split("_")[0]
        written = out / city / f"{stem}_camera.json"
        # the sequence's first json, byte for byte (the one its _cam.txt came from)
        source = raw / city / f"{city}_000000_000019_camera.json"
        assert written.read_bytes() == source.read_bytes(), stem
    assert not list((out / "aachen").glob("aachen_000001_*"))
    info = json.loads((out / "prepare_info.json").read_text())
    assert info["camera_added"] == 0 and info["sequences_without_camera"] == 1


def test_the_loader_reads_each_variant_from_the_prepared_files(prepared):
    from monopp.data.cityscapes import CityscapesPreprocessedDataset

    tmp_path, out, _ = prepared
    ds = CityscapesPreprocessedDataset(
        out, tmp_path / "train_files.txt", 12, 32, flip_prob=0, color_jitter_prob=0
    )
    for index, stem in enumerate(TARGETS):
        s = ds[index]
        assert s.name == f"{stem.split('_')[0]} {stem}"
        height, pitch = (1.22, 0.038) if stem.startswith("aachen") else (1.18, 0.05)
        assert s.camera_height == pytest.approx(height, abs=1e-6)
        normal = torch.tensor([0.0, math.cos(pitch), math.sin(pitch)])  # PROTOCOL F.3, roll 0
        assert torch.allclose(s.normal, normal, atol=1e-6), stem


def test_rerun_adds_missing_camera_jsons_and_refuses_incomplete_ones(prepared):
    tmp_path, out, _ = prepared
    for stem in TARGETS[:3]:  # outputs of a version that wrote no camera json
        (out / stem.split("_")[0] / f"{stem}_camera.json").unlink()
    image = out / "aachen" / f"{TARGETS[0]}.jpg"
    before = image.stat().st_mtime_ns
    again = run("--raw", tmp_path / "raw", "--out", out, "--width", 32, "--height", 16)
    assert again.returncode == 0, again.stderr
    assert "0 written, 7 kept, 3 given their camera json" in again.stdout
    assert image.stat().st_mtime_ns == before  # the triplet was not rewritten
    source = tmp_path / "raw/camera/train/aachen/aachen_000000_000019_camera.json"
    assert (out / "aachen" / f"{TARGETS[0]}_camera.json").read_bytes() == source.read_bytes()
    # a camera json without roll fails every frame of its sequence, naming the json
    bochum = tmp_path / "raw/camera/train/bochum/bochum_000000_000019_camera.json"
    data = json.loads(bochum.read_text())
    del data["extrinsic"]["roll"]
    bochum.write_text(json.dumps(data))
    broken = run("--raw", tmp_path / "raw", "--out", tmp_path / "o2", "--width", 32,
                 "--height", 16, "--workers", 1)
    assert broken.returncode == 1
    assert f"camera json {bochum} has no numeric extrinsic roll" in broken.stderr
    assert not list((tmp_path / "o2" / "bochum").glob("*"))
    assert len(list((tmp_path / "o2" / "aachen").glob("*_camera.json"))) == 5


def test_rerun_keeps_outputs_and_the_loader_reads_them(prepared):
    from monopp.data.cityscapes import CityscapesPreprocessedDataset

    tmp_path, out, _ = prepared
    again = run(
        "--raw", tmp_path / "raw", "--out", out, "--width", 32, "--height", 16, "--workers", 1
    )
    assert again.returncode == 0 and "0 written, 10 kept" in again.stdout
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
