"""The disparity PNG's colour scale: fixed metric (the default) or per frame."""

import json

import numpy as np
import pytest
import torch
from infer_fixtures import spread_depth_checkpoint, tiny_checkpoint, write_frames
from PIL import Image

from monopp.data.synthetic import make_scene
from monopp.deploy.outputs import DEFAULT_COLOUR_RANGE, disparity_rgb
from monopp.infer import main
from monopp.utils.visualize import colorize


def as_rgb8(chw):
    return np.clip(np.rint(chw.permute(1, 2, 0).numpy() * 255.0), 0, 255).astype(np.uint8)


def test_a_fixed_scale_tells_depths_apart_that_per_frame_colours_hide():
    depth = make_scene(width=160, height=80, num_frames=1, seed=3).depths[0].astype(np.float32)
    near = depth / 2  # the same scene at half the depth
    assert np.array_equal(disparity_rgb(depth, None), disparity_rgb(near, None))
    fixed, fixed_near = disparity_rgb(depth), disparity_rgb(near)
    assert np.abs(fixed.astype(int) - fixed_near.astype(int)).mean() > 10
    # Nearer is brighter at every pixel inside the scale.
    inside = (near > DEFAULT_COLOUR_RANGE[0]) & (depth < DEFAULT_COLOUR_RANGE[1])
    assert (fixed_near.sum(-1)[inside] > fixed.sum(-1)[inside]).mean() > 0.99


def test_the_fixed_scale_is_linear_in_disparity_and_clipped():
    near, far = 2.0, 50.0
    depth = np.array([[1.0, 2.0, 4.0, 10.0, 50.0, 90.0, 0.0, np.inf]], dtype=np.float32)
    rgb = disparity_rgb(depth, (near, far))
    disp = torch.tensor([[1 / d if 0 < d < np.inf else np.nan for d in depth[0]]])
    assert np.array_equal(rgb, as_rgb8(colorize(disp, 1 / far, 1 / near)))
    brightest, darkest = as_rgb8(colorize(torch.tensor([[1.0, 0.0]]), 0, 1))[0]
    assert (rgb[0, 0] == brightest).all() and (rgb[0, 1] == brightest).all()  # <= 2 m
    assert (rgb[0, 4] == darkest).all() and (rgb[0, 5] == darkest).all()  # >= 50 m
    assert (rgb[0, 6] == darkest).all() and (rgb[0, 7] == darkest).all()  # invalid: black
    with pytest.raises(ValueError, match="0 < MIN < MAX"):
        disparity_rgb(depth, (50.0, 2.0))


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    root = tmp_path_factory.mktemp("colours")
    tiny = tiny_checkpoint(root / "tiny.pt")
    (frame,), _ = write_frames(root / "in", 256, 128, 1, seed=2)
    return {
        "frame": frame,
        "x1": spread_depth_checkpoint(tiny, root / "x1.pt", scale=4.0),  # ~10 m
        "x2": spread_depth_checkpoint(tiny, root / "x2.pt", scale=8.0),  # the same x 2
    }


def infer(capsys, out, *argv):
    try:
        code = main([str(a) for a in (*argv, "--output", out, "--quiet")])
    except SystemExit as exit_:
        code = exit_.code
    stdout, err = capsys.readouterr()
    return code, stdout, err


@pytest.mark.parametrize("colour", ["default", "per-frame"])
def test_infer_colours_two_depths_a_factor_apart(checkpoints, capsys, tmp_path, colour):
    """The same frame through two students whose depths differ by exactly 2x."""
    extra = [] if colour == "default" else ["--colour-range", "per-frame"]
    pngs, depths = {}, {}
    for name in ("x1", "x2"):
        out = tmp_path / name
        code, stdout, err = infer(
            capsys, out, "--checkpoint", checkpoints[name], "--input", checkpoints["frame"],
            "--fx", 200, "--fy", 200, "--cx", 127.5, "--cy", 63.5, *extra,
        )  # fmt: skip
        assert code == 0, err
        pngs[name] = np.asarray(Image.open(out / "frame0_disp.png")).astype(int)
        depths[name] = np.load(out / "frame0_depth.npy")
        summary = json.loads((out / "summary.json").read_text())
        if colour == "default":
            assert summary["colour_range"] == list(DEFAULT_COLOUR_RANGE)
            assert "disparity colours: fixed metric scale 3-80 m" in stdout
        else:
            assert summary["colour_range"] == "per-frame"
            assert "disparity colours: per frame" in stdout
    assert np.allclose(depths["x2"], 2 * depths["x1"], rtol=1e-6)
    assert np.median(depths["x1"]) > 3 and np.percentile(depths["x2"], 95) < 80  # in the scale
    difference = np.abs(pngs["x1"] - pngs["x2"]).mean()
    if colour == "default":
        assert difference > 10
    else:  # the same picture (not a flat one): the factor is invisible
        assert np.abs(pngs["x1"] - pngs["x2"]).max() <= 1
        assert np.ptp(pngs["x1"]) > 200


def test_colour_range_usage_errors(checkpoints, capsys, tmp_path):
    base = ["--checkpoint", checkpoints["x1"], "--input", checkpoints["frame"]]
    for bad in (["5"], ["80", "3"], ["0", "80"], ["a", "b"], ["1", "2", "3"], ["per-image"]):
        code, stdout, err = infer(capsys, tmp_path / "out", *base, "--colour-range", *bad)
        assert code == 2 and stdout == ""
        assert "--colour-range takes MIN MAX" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
    code, stdout, err = infer(capsys, tmp_path / "ok", *base, "--colour-range", "1", "40")
    assert code == 0, err
    assert json.loads((tmp_path / "ok" / "summary.json").read_text())["colour_range"] == [1, 40]
    assert "fixed metric scale 1-40 m (1/depth from 1/40 to 1/1 per metre" in stdout
