"""The console summary of monopp.infer: each frame's depth range and road-implied height."""

import json

import numpy as np
import pytest
import torch
from infer_fixtures import (
    TRAIN_HEIGHT,
    TRAIN_WIDTH,
    spread_depth_checkpoint,
    tiny_checkpoint,
    write_frames,
)
from PIL import Image

from monopp.data.synthetic import make_scene
from monopp.deploy.camera import CameraSetup
from monopp.deploy.frames import open_frames
from monopp.deploy.run import depth_percentiles, format_summary, run_inference
from monopp.infer import main


def expected(depth):
    return np.percentile(depth[np.isfinite(depth) & (depth > 0)].astype(np.float64), [5, 50, 95])


def text(p):
    return " / ".join(f"{v:.2f}" for v in p) + " m"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("summary")
    ckpt = spread_depth_checkpoint(tiny_checkpoint(root / "tiny.pt"), root / "spread.pt", 4.0)
    folder = root / "in"
    write_frames(folder, 256, 128, 2, seed=4)
    write_frames(root / "small", 160, 80, 1, seed=5)[0][0].rename(folder / "small.png")
    return {"root": root, "ckpt": ckpt, "folder": folder}


def test_the_summary_percentiles_are_those_of_the_written_depth(run_dir, capsys, tmp_path):
    out = tmp_path / "out"
    code = main([
        "--checkpoint", str(run_dir["ckpt"]), "--input", str(run_dir["folder"]),
        "--output", str(out), "--quiet", "--batch-size", "2",
    ])  # fmt: skip
    stdout, err = capsys.readouterr()
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    lines = stdout.splitlines()
    assert (
        "per frame: camera height from the predicted road (ratio to configured); "
        "depth 5th / 50th / 95th percentile"
    ) in lines
    for record in summary["frames"]:
        depth = np.load(out / f"{record['name']}_depth.npy")
        want = expected(depth)
        got = record["depth_percentiles"]
        assert [got["p5"], got["p50"], got["p95"]] == want.tolist()
        assert want[0] < want[1] < want[2]  # a spread, not one depth
        h = record["camera_height"]
        height = "no road" if h is None else f"{h:.3f} m (ratio {record['height_ratio']:.3f})"
        assert f"  {record['name']}: {height}; depth {text(want)}" in lines, stdout
    # The K of each frame size is named.
    assert "  K at 160x80: " in stdout and "  K at 256x128: " in stdout


def test_many_frames_give_the_range_of_the_percentiles(run_dir, capsys, tmp_path):
    K = make_scene(width=256, height=128, num_frames=1, seed=4).K
    camera = CameraSetup.from_values(K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    from monopp.deploy.model import load_depth_model

    model, _ = load_depth_model(run_dir["ckpt"])
    with open_frames(run_dir["folder"]) as frames:
        summary = run_inference(model, frames, camera, tmp_path / "out", 1.65, progress=False)
    lines = format_summary(summary, max_frames=2)
    assert not any(line.startswith("per frame:") for line in lines)
    values = np.array([
        expected(np.load(tmp_path / "out" / f"{r['name']}_depth.npy")) for r in summary["frames"]
    ])  # fmt: skip
    lo, hi = values.min(axis=0), values.max(axis=0)
    ranges = ", ".join(
        f"p{q} {a:.2f}-{b:.2f} m" for q, a, b in zip((5, 50, 95), lo, hi, strict=True)
    )
    want = (
        f"depth percentiles, lowest-highest over the 3 frames: {ranges} "
        "(each frame's in summary.json)"
    )
    assert want in lines


class OracleModel(torch.nn.Module):
    """Stands in for a trained student: the true depth of the scene at the training size."""

    def __init__(self, depth):
        super().__init__()
        self.height, self.width = depth.shape
        self.depth = torch.nn.Parameter(torch.as_tensor(depth, dtype=torch.float32)[None, None])

    def forward(self, image):
        return self.depth.expand(image.shape[0], 1, -1, -1)


def test_a_frame_line_holds_its_road_height_and_depth_range(tmp_path):
    kw = dict(num_frames=1, seed=6, camera_height=1.5)
    big = make_scene(width=256, height=128, **kw)
    small = make_scene(width=TRAIN_WIDTH, height=TRAIN_HEIGHT, **kw)
    Image.fromarray((big.images[0] * 255).round().astype(np.uint8)).save(tmp_path / "street.png")
    K = big.K
    camera = CameraSetup.from_values(K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    with open_frames(tmp_path / "street.png") as frames:
        summary = run_inference(
            OracleModel(small.depths[0]), frames, camera, tmp_path / "out", 1.65, progress=False
        )
    (record,) = summary["frames"]
    assert abs(record["camera_height"] - 1.5) < 0.03
    depth = np.load(tmp_path / "out" / "street_depth.npy")
    line = (
        f"  street: {record['camera_height']:.3f} m (ratio {record['height_ratio']:.3f}); "
        f"depth {text(expected(depth))}"
    )
    assert line in format_summary(summary)


def test_depth_percentiles_skip_invalid_pixels():
    depth = np.array([0.0, -1.0, np.nan, np.inf, 1.0, 2.0, 3.0, 4.0, 5.0], dtype=np.float32)
    got = depth_percentiles(depth)
    assert got == pytest.approx({"p5": 1.2, "p50": 3.0, "p95": 4.8})
    assert depth_percentiles(np.zeros((2, 2))) is None
