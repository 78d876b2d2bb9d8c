import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image, JpegImagePlugin

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "kitti_png_to_jpg.py"
DRIVE = "2011_09_26/2011_09_26_drive_0001_sync"


def run(*args):
    return subprocess.run(
        [sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=300
    )


def kitti_pngs(root, frames=3):
    rng = np.random.default_rng(0)
    for camera in ("image_02", "image_03"):
        folder = root / DRIVE / camera / "data"
        folder.mkdir(parents=True)
        for k in range(frames):
            x = np.linspace(0, 255, 48)[None, :, None] * np.ones((24, 1, 3))
            image = np.clip(x + rng.normal(0, 4, x.shape), 0, 255).astype(np.uint8)
            Image.fromarray(image).save(folder / f"{k:010d}.png")


def test_converts_at_q92_420_resumably(tmp_path):
    kitti_pngs(tmp_path)
    result = run("--data-path", tmp_path, "--workers", 2)
    assert result.returncode == 0, result.stderr
    assert "6 PNGs: 6 converted, 0 already done, 0 failed (quality 92, 4:2:0)" in result.stdout
    png = tmp_path / DRIVE / "image_02" / "data" / "0000000001.png"
    jpg = png.with_suffix(".jpg")
    with Image.open(jpg) as img:
        assert img.format == "JPEG" and img.size == (48, 24)
        assert JpegImagePlugin.get_sampling(img) == 2  # 4:2:0
        # the quantisation tables are those of quality 92
        reference = tmp_path / "ref.jpg"
        Image.open(png).convert("RGB").save(reference, quality=92, subsampling=2)
        with Image.open(reference) as ref:
            assert img.quantization == ref.quantization
        pixels = np.asarray(img).astype(float)
    assert np.abs(pixels - np.asarray(Image.open(png))).mean() < 3
    info = json.loads((tmp_path / "jpg_conversion.json").read_text())
    assert info["quality"] == 92 and info["subsampling"] == "4:2:0" and info["written"] == 6
    # resumable: a second run keeps what is there
    jpg.unlink()
    again = run("--data-path", tmp_path, "--workers", 1)
    assert "6 PNGs: 1 converted, 5 already done" in again.stdout
    assert not list(tmp_path.rglob(".*.jpg"))  # no temporary files left


def test_delete_png_and_errors(tmp_path):
    kitti_pngs(tmp_path, frames=2)
    broken = tmp_path / DRIVE / "image_03" / "data" / "0000000001.png"
    broken.write_bytes(b"broken")
    result = run("--data-path", tmp_path, "--workers", 1, "--delete-png")
    assert result.returncode == 1 and "0000000001.png" in result.stderr
    assert sorted(p.name for p in (tmp_path / DRIVE / "image_02" / "data").iterdir()) == [
        "0000000000.jpg",
        "0000000001.jpg",
    ]
    assert broken.is_file() and not broken.with_suffix(".jpg").exists()
    usage = run("--data-path", tmp_path / "none")
    assert usage.returncode == 2 and "is not a folder" in usage.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run("--data-path", empty).returncode == 2
