import subprocess
import sys
from pathlib import Path

from conftest import require_shared

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "benchmark_loader.py"


def test_benchmark_runs_on_the_shared_frames():
    shared_dir = require_shared(
        "data/kitti_raw_2011_09_26_image02_seq40/input",
        "data/kitti_2011_09_26_calib/test_data/kitti/2011_09_26_calib/2011_09_26",
    )
    result = subprocess.run(
        [
            sys.executable,
            str(SCRIPT),
            "--shared",
            str(shared_dir),
            "--workers",
            "0",
            "--batch-size",
            "2",
            "--batches",
            "2",
            "--height",
            "96",
            "--width",
            "320",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "loader: KITTI raw png, 320x96, 0 workers, batch 2, 2 batches timed" in result.stdout
    assert "samples/s" in result.stdout and "images/s (3 frames per sample)" in result.stdout


def test_benchmark_without_the_shared_folder(tmp_path):
    result = subprocess.run(
        [sys.executable, str(SCRIPT), "--shared", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and "shared KITTI samples are not under" in result.stderr
