"""scripts/profile_step.py: the categories of a profiled training step add up and name its ops."""

import json

import pytest
import torch

from tests.script_modules import script_module


@pytest.fixture(scope="module")
def profiled():
    with script_module("profile_step") as mod:
        yield mod, mod.run(64, 96, batch=1, layers=(18, 18, 18), warmup=0)


def test_categories_sum_to_the_op_time_and_with_untracked_to_the_wall_time(profiled):
    _, result = profiled
    for name in ("baseline", "stage1"):
        step = result["steps"][name]
        cats = step["categories"]
        ops = sum(v for k, v in cats.items() if k != "untracked")
        assert ops == pytest.approx(step["op_ms"], rel=1e-9)
        assert ops <= step["wall_ms"] * 1.01  # self times of one thread fit in the wall time
        assert sum(cats.values()) == pytest.approx(step["wall_ms"], rel=0.01)
        assert all(v >= 0 for v in cats.values())


def test_the_step_s_kinds_of_work_are_found(profiled):
    mod, result = profiled
    for name in ("baseline", "stage1"):
        cats = result["steps"][name]["categories"]
        for cat in ("convolution fwd", "convolution bwd", "optimizer", "ssim", "grid_sample fwd"):
            assert cats.get(cat, 0) > 0, (name, cat)
        assert set(cats) <= set(mod.ORDER)
    # the convolutions dominate a ResNet step; the teacher's masks exist in stage 1 only
    base, stage1 = result["steps"]["baseline"], result["steps"]["stage1"]
    assert base["categories"]["convolution bwd"] > base["categories"].get("masks", 0)
    assert stage1["categories"]["masks"] > base["categories"].get("masks", 0)
    # stage 1 runs the teacher's networks and geometry on top of the baseline's work: counted
    # in ops, not in wall time (a step's wall time on a shared machine can swing 3x)
    assert stage1["ops"] > 1.5 * base["ops"]


def test_labelled_regions_are_undone_and_the_op_kinds(profiled):
    mod, _ = profiled
    import monopp.losses.photometric as photometric

    original = photometric.ssim_error
    with mod.labelled_regions():
        assert photometric.ssim_error is not original
    assert photometric.ssim_error is original
    assert mod._op_kind("aten::convolution_backward") == "convolution"
    assert mod._op_kind("aten::grid_sampler_2d_backward") == "grid_sample"
    assert mod._op_kind("aten::upsample_bilinear2d") == "interpolate"
    assert mod._op_kind("aten::mul") == "elementwise"
    assert mod._op_kind("Optimizer.step#Adam.step") is None


def test_markdown_and_json(profiled, tmp_path, capsys):
    mod, result = profiled
    table = mod.markdown(result)
    assert "| convolution bwd |" in table and "**step (wall)**" in table
    assert "stage1 - baseline" in table
    # the CLI end to end at the smallest size, one step of the baseline
    out = tmp_path / "p.json"
    argv = ["--height", "64", "--width", "64", "--layers", "18", "18", "18", "--kinds",
            "baseline", "--warmup", "0", "--json", str(out)]  # fmt: skip
    assert mod.main(argv) == 0
    assert "| category |" in capsys.readouterr().out
    saved = json.loads(out.read_text())
    assert saved["steps"]["baseline"]["wall_ms"] > 0 and saved["threads"] == torch.get_num_threads()
    with pytest.raises(SystemExit) as exit_:
        mod.main(["--help"])
    assert exit_.value.code == 0
