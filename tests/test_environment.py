"""The installed stack works together: torch and torchvision match, the package imports."""

import importlib

import torch
import torchvision

import monopp


def test_torchvision_resnet_builds_and_runs():
    # A torch/torchvision mismatch shows up as an import error or a missing operator here.
    net = torchvision.models.resnet18(weights=None).eval()
    with torch.no_grad():
        out = net(torch.zeros(1, 3, 64, 64))
    assert out.shape == (1, 1000)
    assert torch.ops.torchvision.nms is not None


def test_package_version_and_entry_points():
    assert monopp.__version__.count(".") == 2
    for name in ("train", "evaluate", "infer"):
        module = importlib.import_module(f"monopp.{name}")
        assert callable(module.main)
