"""The README's real-video commands on 8 real KITTI odometry frames (skips without ../shared)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
# ../shared beside the checkout, or MONOPP_SHARED (as tests/conftest.py)
SHARED = Path(os.environ.get("MONOPP_SHARED", ROOT.parent / "shared"))
CLIP = SHARED / "data/kitti_odometry_clips/VisualOdometry/KITTI_sequence_2"
FRAMES = 8

pytestmark = pytest.mark.skipif(
    not (CLIP / "poses.txt").is_file() or len(list((CLIP / "image_l").glob("*.png"))) < FRAMES,
    reason="../shared/data/kitti_odometry_clips/.../KITTI_sequence_2 not present",
)

CAMERA = """fx: 718.856
fy: 718.856
cx: 607.1928
cy: 185.2157
image_width: 1241
image_height: 376
camera_height: 1.65
"""


def run(*args, timeout=600):
    done = subprocess.run(
        [sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    return done.stdout


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """DATA (frames + camera.yaml), SPLITS and ODO (odometry layout) for the first 8 frames."""
    root = tmp_path_factory.mktemp("clip")
    frames = sorted((CLIP / "image_l").glob("*.png"))[:FRAMES]
    (root / "data" / "frames").mkdir(parents=True)
    odo = root / "odo" / "sequences" / "02" / "image_2"
    odo.mkdir(parents=True)
    for f in frames:
        (root / "data" / "frames" / f.name).symlink_to(f)
        (odo / f.name).symlink_to(f)
    (root / "data" / "camera.yaml").write_text(CAMERA)
    (root / "odo" / "poses").mkdir()
    poses = (CLIP / "poses.txt").read_text().splitlines()[:FRAMES]
    (root / "odo" / "poses" / "02.txt").write_text("\n".join(poses) + "\n")
    return root


def test_grey_frames_load_as_three_equal_channels(clip):
    from monopp.config import load_config
    from monopp.data.loader import build_dataset

    split = clip / "one" / "clip"
    split.mkdir(parents=True)
    (split / "train_files.txt").write_text("frames 3\n")
    cfg = load_config(
        [str(ROOT / "configs/clip_cpu.yaml")],
        [f"data.data_path={clip / 'data'}", f"data.splits_dir={clip / 'one'}"],
    )
    sample = build_dataset(cfg.data, mode="train")[0]
    image = sample.target.numpy()
    assert image.shape == (3, 64, 192) and image.std() > 0.05
    assert np.array_equal(image[0], image[1]) and np.array_equal(image[1], image[2])


def test_the_folder_dataset_gives_the_two_view_prior_of_each_source(clip):
    from monopp.config import load_config
    from monopp.data.loader import build_dataset, two_view_settings

    split = clip / "prior" / "clip"
    split.mkdir(parents=True)
    (split / "train_files.txt").write_text("frames 3\n")
    args = [f"data.data_path={clip / 'data'}", f"data.splits_dir={clip / 'prior'}"]
    off = [f"schedule.{stage}.prior=0" for stage in ("warmup", "homography", "distill")]
    plain = load_config([str(ROOT / "configs/clip_cpu.yaml")], [*args, *off])
    assert two_view_settings(plain) is None  # no stage uses it: nothing is estimated
    assert build_dataset(plain.data, mode="train")[0].pose_prior is None
    cfg = load_config([str(ROOT / "configs/clip_cpu.yaml")], args)  # the committed config
    sample = build_dataset(cfg.data, mode="train", two_view=two_view_settings(cfg))[0]
    poses = np.loadtxt(CLIP / "poses.txt").reshape(-1, 3, 4)
    world = {k: np.vstack([poses[k], [0, 0, 0, 1]]) for k in (2, 3, 4)}
    for offset, T in sample.pose_prior.items():
        G = np.linalg.inv(world[3 + offset]) @ world[3]  # T_src_tgt
        T = T.double().numpy()
        cos = np.clip((np.trace(G[:3, :3].T @ T[:3, :3]) - 1) / 2, -1, 1)
        assert np.degrees(np.arccos(cos)) < 0.4, offset  # measured: 0.08 (-1), 0.09 (+1)
        # unit length, the direction within 10 deg (measured 0.2 / 5.2 deg)
        assert T[:3, 3] @ G[:3, 3] / np.linalg.norm(G[:3, 3]) > np.cos(np.radians(10)), offset


def test_split_train_check_and_pose_evaluation(clip):
    data, splits, run_dir = clip / "data", clip / "splits", clip / "run"
    run("-m", "monopp.data.folder", "--data-path", str(data),
        "--out", str(splits / "clip/train_files.txt"),
        "--val-out", str(splits / "clip/val_files.txt"), "--val-fraction", "0.2")  # fmt: skip
    assert len((splits / "clip/train_files.txt").read_text().splitlines()) == 5
    run("-m", "monopp.train", "--config", "configs/clip_cpu.yaml",
        f"data.data_path={data}", f"data.splits_dir={splits}", "--run-dir", str(run_dir),
        "schedule.warmup.epochs=1", "schedule.homography.epochs=1", "schedule.distill.epochs=1",
        "data.num_workers=0", "data.height=64", "data.width=128")  # fmt: skip
    logged = [json.loads(line) for line in (run_dir / "train_log.jsonl").read_text().splitlines()]
    assert all(entry["prior"] > 0 for entry in logged)  # the pose prior trains in every stage
    road = json.loads((run_dir / "road_normal.json").read_text())
    assert set(road) >= {"epoch", "pitch_deg", "roll_deg"} and road["epoch"] == 2
    # the camera file has no pitch / roll: the correction is added to a level camera
    assert road["base_deg"] == {"pitch": 0.0, "roll": 0.0}
    assert road["pitch_deg"] == pytest.approx(road["correction_deg"]["pitch"])
    selection = json.loads((run_dir / "selection.json").read_text())
    assert selection["uses_ground_truth"] is False
    out = run("scripts/clip_check.py", "--checkpoint", str(run_dir / "checkpoints/last.pt"),
              "--frames", str(data / "frames"), "--camera", str(data / "camera.yaml"),
              "--json", str(clip / "check.json"))  # fmt: skip
    assert "front road depth / plane depth" in out
    check = json.loads((clip / "check.json").read_text())
    assert len(check["speed"]) == FRAMES - 1 and all(np.isfinite(check["road_ratio"]))
    run("-m", "monopp.evaluate", "--pose", "--checkpoint", str(run_dir / "checkpoints/last.pt"),
        "--data-path", str(clip / "odo"), "--sequence", "02", "--quiet",
        "--output", str(clip / "pose"))  # fmt: skip
    metrics = json.loads((clip / "pose" / "pose_metrics.json").read_text())
    assert metrics["num_frames"] == FRAMES and np.isfinite(metrics["trajectory"]["scale"])
