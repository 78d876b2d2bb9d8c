"""python -m monopp.export: ONNX file, parity with PyTorch, dynamic batch, error paths."""

import re

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from infer_fixtures import TRAIN_HEIGHT, TRAIN_WIDTH, tiny_checkpoint

from monopp.deploy.model import load_depth_model
from monopp.export import main
from monopp.utils.checkpoint import load_checkpoint, save_checkpoint


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    path = tiny_checkpoint(root / "tiny.pt")
    # Spread the untrained depth over a realistic range (~2-40 m) so the relative parity is
    # measured on depths that matter, not on values pinned near min_depth.
    state = load_checkpoint(path)
    state["model"]["depth_decoder.heads.0.bias"].fill_(-4.0)
    state["model"]["depth_decoder.heads.0.weight"].mul_(20.0)
    return save_checkpoint(state, path)


def run(capsys, *argv):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exit_:
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err


def test_export_parity_and_dynamic_batch(checkpoint, capsys, tmp_path):
    path = tmp_path / "model.onnx"
    code, out, err = run(capsys, "--checkpoint", checkpoint, "--output", path)
    assert code == 0, err
    numbers = {
        name: float(value)
        for name, value in re.findall(r"(random b\d|scene b\d): max relative ([0-9.e+-]+)", out)
    }
    assert set(numbers) == {"random b1", "random b3", "scene b1", "scene b3"}
    assert max(numbers.values()) < 1e-3
    assert f"wrote {path}" in out
    assert [p.name for p in tmp_path.iterdir()] == ["model.onnx"]  # no temporary left

    graph = onnx.load(str(path)).graph
    (inp,), (outp,) = graph.input, graph.output
    assert inp.name == "image" and outp.name == "depth"
    dims = [d.dim_param or d.dim_value for d in inp.type.tensor_type.shape.dim]
    assert dims == ["batch", 3, TRAIN_HEIGHT, TRAIN_WIDTH]

    model, _ = load_depth_model(checkpoint)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    images = torch.rand(2, 3, TRAIN_HEIGHT, TRAIN_WIDTH, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        reference = model(images).numpy()
    assert 1.0 < reference.mean() < 60.0
    for batch in (1, 2):
        (depth,) = session.run(["depth"], {"image": images[:batch].numpy()})
        assert depth.shape == (batch, 1, TRAIN_HEIGHT, TRAIN_WIDTH) and depth.dtype == np.float32
        assert (np.abs(depth - reference[:batch]) / reference[:batch]).max() < 1e-3


def test_other_size_without_check(checkpoint, capsys, tmp_path):
    path = tmp_path / "m.onnx"
    code, out, err = run(
        capsys, "--checkpoint", checkpoint, "--output", path, "--height", 96, "--width", 160,
        "--no-check",
    )  # fmt: skip
    assert code == 0, err
    assert "parity" not in out
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    images = np.random.default_rng(0).random((3, 3, 96, 160), dtype=np.float32)
    (depth,) = session.run(None, {"image": images})
    assert depth.shape == (3, 1, 96, 160)


def test_errors(capsys, tmp_path):
    missing = tmp_path / "none.pt"
    code, out, err = run(capsys, "--checkpoint", missing, "--output", tmp_path / "m.onnx")
    assert code == 2 and err.count("\n") == 1 and str(missing) in err and "Traceback" not in err
    code, _, err = run(capsys, "--checkpoint", missing, "--output", "m.onnx", "--height", 100)
    assert code == 2 and "multiple of 32" in err and err.count("\n") == 1
    code, _, err = run(capsys, "--checkpoint", missing, "--output", tmp_path / "no" / "m.onnx")
    assert code == 2 and str(tmp_path / "no") in err
    assert list(tmp_path.iterdir()) == []
