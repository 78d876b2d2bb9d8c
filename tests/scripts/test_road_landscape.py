"""scripts/road_landscape.py on 10 real KITTI odometry frames with their GT poses."""

import numpy as np
import pytest
from conftest import require_shared
from script_modules import script_module

CLIP = "data/kitti_odometry_clips/VisualOdometry/KITTI_sequence_2"
FRAMES = 10
CAMERA = """fx: 718.856
fy: 718.856
cx: 607.1928
cy: 185.2157
image_width: 1241
image_height: 376
camera_height: 1.65
"""


def parse(line: str) -> dict[float, float]:
    values = line.split(": ", 1)[1]
    return {float(k): float(v) for k, v in (item.split(": ") for item in values.split(", "))}


def test_the_length_rows_at_given_normals(tmp_path, capsys):
    shared = require_shared(CLIP + "/poses.txt", CLIP + "/image_l/000009.png")
    data = tmp_path / "data"
    (data / "frames").mkdir(parents=True)
    for k in range(FRAMES):
        name = f"{k:06d}.png"
        (data / "frames" / name).symlink_to(shared / CLIP / "image_l" / name)
    (data / "camera.yaml").write_text(CAMERA)
    poses = np.loadtxt(shared / CLIP / "poses.txt")[:FRAMES]
    np.savetxt(tmp_path / "poses.txt", poses)
    split = tmp_path / "splits" / "clip"
    split.mkdir(parents=True)
    # targets 1..8 (sources -1 and +1 inside the 10 frames)
    (split / "train_files.txt").write_text("".join(f"frames {k}\n" for k in range(1, 9)))
    (split / "val_files.txt").write_text("frames 4\n")
    with script_module("road_landscape") as module:
        argv = ["--data-path", str(data), "--splits-dir", str(tmp_path / "splits")]
        argv += ["--poses", str(tmp_path / "poses.txt"), "--every", "2"]
        argv += ["--normal", "1.15,0", "--normal", "3,0", "--trapezoid", "0.6,0.4,0.6,1,0.2,0.8"]
        assert module.main(argv) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    rows = {
        line.split(":")[0]: parse(line)
        for line in lines
        if ": " in line[:80] and not line.startswith("  minimum")
    }
    level = rows["length (GT rotation, pitch +1.15 roll +0 deg)"]
    tilted = rows["length (GT rotation, pitch +3 roll +0 deg)"]
    # the road loss at the GT pose is far below a pose 40% short, at either normal
    assert level[1.0] < 0.7 * level[0.6] and tilted[1.0] < tilted[0.6]
    # a normal tilted further down moves the minimum to a shorter pose (the pitch/length trade)
    assert min(tilted, key=tilted.get) < min(level, key=level.get)
    # the fitted minima: one per (normal, trapezoid), the tilted normal's shorter on both
    minima = [line for line in lines if line.startswith("  minimum")]
    assert len(minima) == 4
    a = [float(line.split("a* = ")[1].split()[0]) for line in minima]
    assert a[2] < a[0] and a[3] < a[1]
    assert all(0.8 <= v <= 1.3 for v in a)
    assert "trapezoid 0.6,0.4,0.6,1,0.2,0.8" in minima[1]


def test_the_fitted_minimum_of_a_parabola_is_exact():
    with script_module("road_landscape") as module:
        xs = np.arange(0.8, 1.3001, 0.025)
        assert module.fitted_minimum(xs, 3 * (xs - 1.0437) ** 2 + 0.04) == pytest.approx(1.0437)
        # a minimum at the grid's edge stays inside the fitted window's reach
        assert module.fitted_minimum(xs, (xs - 0.7) ** 2) == pytest.approx(0.7)


def test_a_bad_normal_is_named():
    with script_module("road_landscape") as module, pytest.raises(SystemExit):
        module.main(["--data-path", "x", "--splits-dir", "y", "--poses", "z", "--normal", "1"])
    with script_module("road_landscape") as module, pytest.raises(SystemExit):
        module.main(["--data-path", "x", "--splits-dir", "y", "--poses", "z", "--trapezoid", "1,2"])
