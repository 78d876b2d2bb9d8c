"""python -m monopp.evaluate end to end on a tiny synthetic dataset and an untrained checkpoint."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from infer_fixtures import tiny_world
from PIL import Image

from monopp.config import load_config
from monopp.data import synthetic
from monopp.data.images import load_depth_png
from monopp.data.loader import build_dataset
from monopp.deploy.model import load_depth_model
from monopp.evaluate import main
from monopp.evaluation.metrics import METRIC_NAMES
from monopp.trainer import Trainer

REPO = Path(__file__).resolve().parents[1]
DRIVE = "2011_01_01/2011_01_01_drive_0002_sync"  # the test drive (3 sequences: 1 train, 1 val)
COMMON = ["--num-workers", "0", "--quiet"]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """(dataset root, checkpoint): 3 sequences x 6 frames at 128x64, an untrained checkpoint."""
    root = tmp_path_factory.mktemp("evaluate")
    data = tiny_world(root)
    cfg = load_config(
        [REPO / "configs" / "synthetic_tiny.yaml"],
        [
            f"data.data_path={data}",
            f"data.splits_dir={data / 'splits'}",
            "data.synthetic.sequences=3",
            "data.synthetic.frames=6",
            "model.num_scales=1",
            "train.device=cpu",
        ],
    )
    checkpoint = Trainer(cfg, build_dataset(cfg.data, mode="train")).save(root / "ckpt.pt")
    return data, checkpoint


def _test_lines(data):
    return (data / "splits" / "synthetic" / "test_files.txt").read_text().splitlines()


def _gt(data, line):
    folder, frame, _ = line.split()
    return load_depth_png(data / folder / "proj_depth" / "groundtruth" / "image_02"
                          / f"{int(frame):010d}.png")  # fmt: skip


def test_evaluate_a_checkpoint_on_the_synthetic_split(world, tmp_path, capsys):
    data, checkpoint = world
    out = tmp_path / "eval"
    args = ["--checkpoint", str(checkpoint), "--split", "synthetic", "--data-path", str(data)]
    assert main([*args, "--output", str(out), *COMMON]) == 0
    printed = capsys.readouterr().out
    assert "abs_rel" in printed and "metric" in printed and "median scaling ratios" in printed

    summary = json.loads((out / "metrics.json").read_text())
    assert {"metric", "median", "split", "num_images", "checkpoint", "bins"} <= set(summary)
    assert summary["split"] == "synthetic" and summary["num_images"] == 6
    assert summary["checkpoint"] == str(checkpoint)
    assert set(METRIC_NAMES) <= set(summary["metric"])
    assert set(METRIC_NAMES) | {"ratio_median", "ratio_std"} <= set(summary["median"])
    assert set(summary["bins"]["metric"]) == {"0-10", "10-20", "20-40", "40-80"}
    # The world's label maps give per-class scores; their pixels add up to all scored pixels.
    classes = summary["classes"]["median"]
    assert {"road", "building"} <= set(classes)
    assert sum(e["pixel_share"] for e in classes.values()) == pytest.approx(1.0)
    lines = list(csv.DictReader((out / "metrics.csv").open()))
    median = [r for r in lines if r["row"] == "median"]
    scored = sum(int(r["num_pixels"]) for r in median if r["bin"] == "all")
    assert sum(int(r["num_pixels"]) for r in median if r["bin"].startswith("class:")) == scored
    assert "per class, median" in printed

    # The ratio, computed independently: the student on each frame, median(gt) / median(pred).
    model, _ = load_depth_model(checkpoint)
    ratios, abs_rel = [], []
    for line in _test_lines(data):
        folder, frame, _ = line.split()
        image = Image.open(data / folder / "image_02" / "data" / f"{int(frame):010d}.png")
        x = torch.from_numpy(np.asarray(image.convert("RGB"), np.float32) / 255).permute(2, 0, 1)
        with torch.no_grad():
            pred = model(x[None])[0, 0].double().numpy()
        gt = _gt(data, line).astype(np.float64)
        m = (gt > 1e-3) & (gt < 80)
        ratios.append(np.median(gt[m]) / np.median(pred[m]))
        abs_rel.append(np.mean(np.abs(gt[m] - np.clip(pred[m], 1e-3, 80)) / gt[m]))
    assert summary["median"]["ratio_median"] == pytest.approx(np.median(ratios), rel=1e-4)
    assert summary["metric"]["abs_rel"] == pytest.approx(np.mean(abs_rel), rel=1e-4)

    per_image = list(csv.DictReader((out / "per_image.csv").open()))
    assert [r["name"] for r in per_image] == _test_lines(data)
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert {r["row"] for r in rows} == {"metric", "median"}
    overall_and_bins = [r for r in rows if not r["bin"].startswith("class:")]
    assert len(overall_and_bins) == 10 and len(rows) == 10 + 2 * len(classes)


def test_exact_gt_disparity_scores_zero_error(world, tmp_path, capsys):
    data, _ = world
    gts = [_gt(data, line) for line in _test_lines(data)]
    disp = np.stack([np.where(g > 0, 1.0 / np.maximum(g, 1e-6), 0.0) for g in gts])
    np.save(tmp_path / "exact.npy", disp.astype(np.float32))
    np.save(tmp_path / "third.npy", 3.0 * disp.astype(np.float32))  # depth / 3, no scale
    base = ["--split", "synthetic", "--data-path", str(data), *COMMON]
    out = tmp_path / "exact"
    assert main([*base, "--ext-disp", str(tmp_path / "exact.npy"), "--output", str(out)]) == 0
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["checkpoint"] is None and summary["num_images"] == 6
    assert summary["metric"]["abs_rel"] < 1e-5 and summary["metric"]["a1"] == 1.0
    assert summary["median"]["ratio_median"] == pytest.approx(1.0, abs=1e-5)

    for method in ("median", "ransac"):
        out = tmp_path / method
        argv = [*base, "--ext-disp", str(tmp_path / "third.npy"), "--output", str(out),
                "--scaling", "camera-height", "--scale-method", method]  # fmt: skip
        assert main(argv) == 0
        summary = json.loads((out / "metrics.json").read_text())
        assert summary["metric"]["abs_rel"] == pytest.approx(2 / 3, rel=1e-4)
        cam = summary["camera_height"]
        assert cam["abs_rel"] < 0.01 and cam["scale_median"] == pytest.approx(3.0, rel=0.01)
        assert cam["method"] == method and cam["failures"] == 0
        per_image = list(csv.DictReader((out / "per_image.csv").open()))
        assert all(float(r["camera_height_scale"]) == pytest.approx(3, rel=0.01) for r in per_image)
    assert "camera_height" in capsys.readouterr().out


def test_eigen_gt_from_lidar_equals_the_exported_npz(world, tmp_path, capsys):
    from monopp.evaluation.kitti_gt import export_kitti_gt, save_gt_npz

    data, checkpoint = world
    split = tmp_path / "splits" / "eigen" / "test_files.txt"
    split.parent.mkdir(parents=True)
    split.write_text("".join(line + "\n" for line in _test_lines(data)[:3]))
    args = ["--checkpoint", str(checkpoint), "--split", "eigen", "--data-path", str(data),
            "--splits-dir", str(tmp_path / "splits"), "--image-ext", "png", *COMMON]  # fmt: skip
    assert main([*args, "--output", str(tmp_path / "lidar")]) == 0
    npz = save_gt_npz(tmp_path / "gt.npz", export_kitti_gt(data, split, "eigen"))
    assert main([*args, "--gt", str(npz), "--output", str(tmp_path / "npz")]) == 0
    lidar = json.loads((tmp_path / "lidar" / "metrics.json").read_text())
    exported = json.loads((tmp_path / "npz" / "metrics.json").read_text())
    assert lidar["num_images"] == 3
    assert lidar["metric"] == exported["metric"] and lidar["median"] == exported["median"]
    # The Garg crop at 64 x 128: rows 26:63, cols 4:123 hold every scored pixel.
    per_image = list(csv.DictReader((tmp_path / "lidar" / "per_image.csv").open()))
    gt = export_kitti_gt(data, split, "eigen")[0]
    inside = gt[26:63, 4:123]
    assert int(per_image[0]["num_pixels"]) == int(((inside > 1e-3) & (inside < 80)).sum())


def test_cityscapes_crop_on_the_synthetic_cityscapes_layout(tmp_path, capsys):
    data = tmp_path / "cs"
    args = ["--out", str(data), "--layout", "cityscapes", "--sequences", "3", "--frames", "3",
            "--width", "128", "--height", "48", "--moving-objects", "0", "--quiet"]  # fmt: skip
    assert synthetic.main(args) == 0
    split = data / "splits" / "synthetic" / "test_files.txt"
    gts = [np.load(p)[:48] for p in sorted((split.parent / "gt_depths").glob("*_depth.npy"))]
    disp = np.stack([np.where(g > 0, 1.0 / np.maximum(g, 1e-6), 0.0) for g in gts])
    np.save(tmp_path / "gt.npy", disp.astype(np.float32))
    out = tmp_path / "eval"
    argv = ["--split", "cityscapes", "--data-path", str(data), "--split-file", str(split),
            "--ext-disp", str(tmp_path / "gt.npy"), "--output", str(out), *COMMON]  # fmt: skip
    assert main(argv) == 0
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["num_images"] == 3 and summary["metric"]["abs_rel"] < 1e-5
    crop = np.zeros((48, 128), bool)
    crop[16:48, 12:116] = True  # rows H/3:H, cols 3W/32:29W/32
    valid = (gts[0] > 1e-3) & (gts[0] < 80) & crop
    per_image = list(csv.DictReader((out / "per_image.csv").open()))
    assert int(per_image[0]["num_pixels"]) == int(valid.sum())


def test_pose_evaluation_plumbing(world, tmp_path, capsys):
    data, checkpoint = world
    out = tmp_path / "pose"
    argv = ["--pose", "--checkpoint", str(checkpoint), "--data-path", str(data),
            "--sequence", DRIVE, "--output", str(out), *COMMON]  # fmt: skip
    assert main(argv) == 0
    result = json.loads((out / "pose_metrics.json").read_text())
    assert result["num_frames"] == 6 and result["num_snippets"] == 2
    assert {"ate_aligned", "ate_unaligned", "trajectory", "sequence"} <= set(result)
    assert result["ate_unaligned"]["mean"] >= result["ate_aligned"]["mean"] - 1e-9
    assert np.loadtxt(out / "pred_poses.txt").shape == (6, 12)
    assert "ATE (no alignment)" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "status", "needle"),
    [
        (["--data-path", "."], 2, "--split is required"),
        (["--split", "synthetic", "--data-path", "."], 2, "--checkpoint is required"),
        (["--pose", "--checkpoint", "x.pt", "--data-path", "."], 2, "--sequence"),
        (["--checkpoint", "x.pt", "--split", "eigen", "--data-path", "/nonexistent"], 2,
         "not a folder"),
        (["--checkpoint", "x.pt", "--split", "eigen", "--data-path", ".", "--split-file",
          "missing.txt"], 2, "missing.txt"),
    ],
)  # fmt: skip
def test_usage_errors_are_one_line(argv, status, needle, capsys):
    with pytest.raises(SystemExit) as exit_info:
        raise SystemExit(main(argv))
    assert exit_info.value.code == status
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_missing_checkpoint_exits_2(world, capsys):
    data, _ = world
    argv = ["--checkpoint", "nothing.pt", "--split", "synthetic", "--data-path", str(data)]
    assert main(argv) == 2  # bad input, as in monopp.infer and monopp.export
    assert "nothing.pt" in capsys.readouterr().err
