"""scripts/depth_profile.py: pred / GT by class and GT distance, hand-computed and end to end."""

import json

import numpy as np
import pytest
from infer_fixtures import tiny_checkpoint, tiny_world
from script_modules import script_module

from monopp.evaluate import main as evaluate_main


def test_profile_pools_the_pixels_of_a_class_and_bin():
    names = ("sky", "road", "building")
    # image 1: road at 5 m drawn at 5 and 10 m, building at 12 m drawn at 18 m;
    # image 2: road at 8 m drawn at 4 m, building at 30 m drawn at 30 m.
    gts = [np.array([5.0, 5.0, 12.0]), np.array([8.0, 30.0])]
    preds = [np.array([5.0, 10.0, 18.0]), np.array([4.0, 30.0])]
    labels = [np.array([1, 1, 2]), np.array([1, 2])]
    with script_module("depth_profile") as module:
        table = module.profile(gts, preds, labels, names, (0.0, 10.0, 80.0))
        text = module.format_profile(table)
    assert set(table) == {"road", "building"}  # no pixel of sky: no line
    near, far = table["road"]
    assert near["pixels"] == 3 and far["pixels"] == 0 and far["depth_scale"] is None
    assert near["depth_scale"] == pytest.approx(1.0)  # the median of 1, 2, 0.5
    assert near["abs_rel"] == pytest.approx((0 + 1 + 0.5) / 3)
    b_near, b_far = table["building"]
    assert b_near["pixels"] == 0
    assert b_far["depth_scale"] == pytest.approx(1.25)  # the median of 1.5 and 1
    assert b_far["abs_rel"] == pytest.approx(0.25)
    assert "road        [0-10 m n=3 x1.00 0.50]" in text and "10-80" not in text.split("\n")[0]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """(world root, untrained checkpoint): 3 sequences x 6 frames at the tiny config's 128x64."""
    root = tmp_path_factory.mktemp("profile")
    return tiny_world(root), tiny_checkpoint(root / "ckpt.pt")


def test_the_profile_covers_the_evaluations_pixels_of_every_class(world, tmp_path, capsys):
    data, checkpoint = world
    out = tmp_path / "profile.json"
    with script_module("depth_profile") as module:
        args = ["--checkpoint", str(checkpoint), "--data-path", str(data), "--edges", "0,10,80"]
        code = module.main([*args, "--output", str(out)])
    assert code == 0
    assert "pred:GT (metric) and AbsRel by class and GT distance" in capsys.readouterr().out
    table = json.loads(out.read_text())
    args = ["--checkpoint", str(checkpoint), "--split", "synthetic", "--data-path", str(data)]
    assert evaluate_main([*args, "--output", str(tmp_path / "eval"), "--scaling", "metric",
                          "--num-workers", "0", "--quiet"]) == 0  # fmt: skip
    classes = json.loads((tmp_path / "eval" / "metrics.json").read_text())["classes"]["metric"]
    assert set(table) == set(classes)
    for name, rows in table.items():  # the bins 0-10 and 10-80 hold every scored pixel (< 80 m)
        assert sum(r["pixels"] for r in rows) == classes[name]["num_pixels"], name


def test_bad_edges_and_a_folder_without_labels_are_named(world, tmp_path, capsys):
    data, checkpoint = world
    with script_module("depth_profile") as module:
        with pytest.raises(SystemExit):
            module.main(["--checkpoint", str(checkpoint), "--edges", "10,5"])
        assert "--edges: expected at least two increasing distances" in capsys.readouterr().err
        empty = tmp_path / "nothing"
        empty.mkdir()
        assert module.main(["--checkpoint", str(checkpoint), "--data-path", str(empty)]) == 1
        assert "split file not found" in capsys.readouterr().err
