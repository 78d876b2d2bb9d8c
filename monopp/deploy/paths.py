"""Inference paths: the ways the deployed student runs, and how the fastest valid one is chosen.

How the student runs is an *inference path* (:data:`INFERENCE_PATHS`): plain float32, or
channels-last memory with BatchNorm folded into the convolutions, optionally under bfloat16
(CPUs with bf16 matrix units, CUDA) or float16 (CUDA) autocast. :func:`prepare_path` wraps a
:class:`~monopp.deploy.model.DepthModel` in a :class:`DepthRunner` that always returns float32
metres, and :func:`select_path` picks the first path of :func:`auto_paths` whose depth stays
within a tolerance of plain float32 on a probe scene (what ``python -m monopp.infer`` runs by
default; ``monopp.benchmark`` measures every path against the Monodepth2-style baseline).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from monopp.deploy.model import DepthModel
from monopp.networks import disp_to_depth
from monopp.networks.precision import Float32

__all__ = [
    "DEFAULT_TOLERANCE",
    "INFERENCE_PATHS",
    "DepthRunner",
    "InferencePath",
    "auto_paths",
    "cpu_has_bf16",
    "fold_batchnorm",
    "median_relative_difference",
    "prepare_path",
    "probe_images",
    "select_path",
]

DEFAULT_TOLERANCE = 0.01
"""Largest median relative depth difference to plain float32 a path may have (1 %)."""


@dataclass(frozen=True)
class InferencePath:
    """One way of running the student.

    Attributes:
        name: the name ``monopp.infer --path`` and the benchmark use.
        description: one line for tables and messages.
        channels_last: run in channels-last (NHWC) memory format.
        fold_batchnorm: fold every eval-mode BatchNorm into the convolution before it.
        autocast: autocast dtype (None = float32 throughout).
        devices: device types the path runs on.
    """

    name: str
    description: str
    channels_last: bool = False
    fold_batchnorm: bool = False
    autocast: torch.dtype | None = None
    devices: tuple[str, ...] = ("cpu", "cuda")


INFERENCE_PATHS: dict[str, InferencePath] = {
    p.name: p
    for p in (
        InferencePath("fp32", "float32, NCHW, eager (plain; scale 0 only)"),
        InferencePath("fp32_cl", "float32, channels_last, BatchNorm folded", True, True),
        InferencePath(
            "bf16_cl", "bfloat16 autocast, channels_last, BatchNorm folded", True, True,
            torch.bfloat16,
        ),
        InferencePath(
            "fp16_cl", "float16 autocast, channels_last, BatchNorm folded", True, True,
            torch.float16, ("cuda",),
        ),
    )
}  # fmt: skip
"""The eager inference paths, by name."""


def cpu_has_bf16() -> bool:
    """Whether this CPU computes bfloat16 natively (AVX512-BF16 or AMX) for oneDNN."""
    try:
        native = torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
        return bool(native and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # older torch: no probe, assume not
        return False


def auto_paths(device: str | torch.device) -> list[str]:
    """The eager paths to try for ``device``, fastest first, ending with plain ``fp32``.

    On a CPU bfloat16 autocast is only faster where the CPU has bf16 units (without them
    oneDNN emulates it, slower than float32); on CUDA float16 autocast comes first.
    """
    kind = torch.device(device).type
    if kind == "cuda":
        return ["fp16_cl", "bf16_cl", "fp32_cl", "fp32"]
    return (["bf16_cl"] if cpu_has_bf16() else []) + ["fp32_cl", "fp32"]


def fold_batchnorm(module: nn.Module) -> nn.Module:
    """A copy of ``module`` (eval mode) with every BatchNorm folded into its convolution.

    Folds a ``Conv2d`` followed by a ``BatchNorm2d`` inside an ``nn.Sequential`` and the
    ``convK`` / ``bnK`` attribute pairs of torchvision's ResNet blocks; the BatchNorm becomes
    an ``nn.Identity``. Exact up to float rounding, in eval mode only.
    """
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    module = copy.deepcopy(module).eval()
    for parent in module.modules():
        if isinstance(parent, nn.Sequential):
            names = list(parent._modules)
            for a, b in zip(names, names[1:], strict=False):
                conv, bn = parent._modules[a], parent._modules[b]
                if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                    parent._modules[a] = fuse_conv_bn_eval(conv, bn)
                    parent._modules[b] = nn.Identity()
        for k in range(1, 4):
            conv, bn = getattr(parent, f"conv{k}", None), getattr(parent, f"bn{k}", None)
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                setattr(parent, f"conv{k}", fuse_conv_bn_eval(conv, bn))
                setattr(parent, f"bn{k}", nn.Identity())
    return module


class DepthRunner(nn.Module):
    """A :class:`DepthModel` run along one :class:`InferencePath`; float32 metres out.

    Under autocast the encoder and decoder (weights cast once) run in the path's precision,
    the disparity heads and the conversion to depth in float32. Build with
    :func:`prepare_path`.

    Attributes:
        path: the inference path.
        model: the (possibly BatchNorm-folded, channels-last) student.
        height, width, min_depth, max_depth: those of the student.
    """

    def __init__(self, model: DepthModel, path: InferencePath):
        super().__init__()
        self.path = path
        self.height, self.width = model.height, model.width
        self.min_depth, self.max_depth = model.min_depth, model.max_depth
        net = fold_batchnorm(model) if path.fold_batchnorm else model.eval()
        if path.autocast is not None:
            # The weights are cast once here (autocast alone would cast them at every call,
            # which took 40 % of a bf16 forward). The disparity heads stay float32: a bf16
            # logit near -5 (10 m) is rounded by up to 0.02, 2 % of depth.
            fp32_heads = copy.deepcopy(net.depth_decoder.heads)
            net = (copy.deepcopy(net) if net is model else net).to(path.autocast)
            for key, head in fp32_heads.items():
                net.depth_decoder.heads[key] = Float32(head)
        if path.channels_last:
            net = net.to(memory_format=torch.channels_last)
        self.model = net

    def forward(self, image: Tensor) -> Tensor:
        """[B,3,H,W] RGB in [0, 1] -> depth [B,1,H,W] in metres (float32)."""
        if self.path.channels_last:
            image = image.contiguous(memory_format=torch.channels_last)
        dtype = self.path.autocast
        with torch.autocast(
            image.device.type, dtype=dtype, enabled=dtype is not None, cache_enabled=False
        ):
            disp = self.model.disparity(image)
        return disp_to_depth(disp.float().contiguous(), self.min_depth, self.max_depth)


def prepare_path(model: DepthModel, name: str) -> DepthRunner:
    """``model`` wrapped to run along the inference path ``name``.

    Args:
        model: The student on its device (left unchanged: folding works on a copy).
        name: A key of :data:`INFERENCE_PATHS`.

    Raises:
        ValueError: Unknown path, or one that does not run on the model's device.
    """
    if name not in INFERENCE_PATHS:
        raise ValueError(f"unknown inference path {name!r}; known: {', '.join(INFERENCE_PATHS)}")
    path = INFERENCE_PATHS[name]
    kind = next(model.parameters()).device.type
    if kind not in path.devices:
        raise ValueError(f"inference path {name!r} runs on {'/'.join(path.devices)}, not {kind}")
    return DepthRunner(model, path).eval()


def median_relative_difference(depth: Tensor, reference: Tensor) -> float:
    """median |depth - reference| / reference over every pixel (reference > 0)."""
    depth, reference = depth.detach().double().cpu(), reference.detach().double().cpu()
    if depth.shape != reference.shape:
        raise ValueError(f"shapes differ: {tuple(depth.shape)} vs {tuple(reference.shape)}")
    rel = (depth - reference).abs() / reference.clamp(min=1e-12)
    return float(rel.median())


def probe_images(height: int, width: int, seed: int = 0, count: int = 2) -> Tensor:
    """``count`` rendered street frames [count,3,H,W] in [0, 1]: the parity check's input."""
    from monopp.data.synthetic import make_scene

    scene = make_scene(width=width, height=height, num_frames=count, seed=seed, moving_objects=1)
    return torch.from_numpy(scene.images).permute(0, 3, 1, 2).float().contiguous()


def select_path(
    model: DepthModel,
    requested: str = "auto",
    probe: Tensor | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
) -> tuple[DepthRunner, dict[str, float]]:
    """The inference path to run ``model`` with: ``requested``, or the fastest valid one.

    ``"auto"`` tries :func:`auto_paths` in order and keeps the first whose median relative
    depth difference to plain float32 on ``probe`` is at most ``tolerance``; plain ``fp32``
    always qualifies. A named path is used as asked (its difference is still reported).

    Args:
        model: The student (eval mode) on its device.
        requested: ``"auto"`` or a key of :data:`INFERENCE_PATHS`.
        probe: Images [B,3,H,W] at the model's size (default: one rendered frame).
        tolerance: The largest median relative difference ``"auto"`` accepts.

    Returns:
        The runner and, per path tried, its median relative difference to float32.
    """
    device = next(model.parameters()).device
    names = auto_paths(device) if requested == "auto" else [requested]
    if names == ["fp32"]:
        return prepare_path(model, "fp32"), {"fp32": 0.0}
    if probe is None:
        probe = probe_images(model.height, model.width, count=1)
    probe = probe.to(device)
    with torch.inference_mode():
        reference = model(probe).float()
    tried: dict[str, float] = {}
    for name in names:
        runner = prepare_path(model, name)
        if name == "fp32":
            tried[name] = 0.0
            return runner, tried
        with torch.inference_mode():
            tried[name] = median_relative_difference(runner(probe), reference)
        if requested != "auto" or tried[name] <= tolerance:
            return runner, tried
    raise AssertionError("unreachable: auto_paths ends with fp32")  # pragma: no cover
