"""Export the student of a checkpoint to ONNX and check it against PyTorch with onnxruntime.

``python -m monopp.export --checkpoint CKPT --output model.onnx [--height H --width W]``

The graph takes ``image`` [B,3,H,W] float32 RGB in [0, 1] and returns ``depth`` [B,1,H,W] in
metres; the batch axis is dynamic, H and W are fixed at export (default: the training size).
Resize frames to that size first (as ``monopp.infer`` does). The export uses torch's
TorchScript-based exporter (``dynamo=False``), which needs no extra package.

By default the exported file is then checked: onnxruntime (CPU) and PyTorch run random
images and rendered synthetic street scenes at batch 1 and 3, and the largest relative depth
difference must stay below ``--tolerance`` (1e-3). The file is written to a temporary name and
only moved to ``--output`` once the export (and the check) succeeded.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from monopp.utils.checkpoint import WEIGHTS_CHOICES, WEIGHTS_HELP, CheckpointError
from monopp.utils.cli import OneLineParser

__all__ = ["ParityError", "check_parity", "export_onnx", "main", "parity_inputs"]

PROG = "monopp.export"
DEFAULT_OPSET = 17
DEFAULT_TOLERANCE = 1e-3


class ParityError(RuntimeError):
    """onnxruntime and PyTorch disagree by more than the tolerance."""


def export_onnx(
    model: torch.nn.Module,
    path: str | Path,
    height: int,
    width: int,
    opset: int = DEFAULT_OPSET,
) -> Path:
    """Write ``model`` (image [B,3,H,W] -> depth [B,1,H,W]) as an ONNX file, dynamic batch.

    Args:
        model: The student (:class:`monopp.deploy.model.DepthModel`); exported in eval mode on
            the CPU (a copy is not made: the model is moved to the CPU).
        path: The ONNX file to write.
        height: Input height (a multiple of 32, at least 64).
        width: Input width (a multiple of 32, at least 64).
        opset: ONNX opset version.

    Returns:
        The path written.
    """
    path = Path(path)
    model = model.cpu().eval()
    example = torch.rand(1, 3, height, width)
    with warnings.catch_warnings(), torch.no_grad():
        # The tracer's notes on shape checks (constant at a fixed H x W) and the legacy
        # exporter's deprecation notice are expected here.
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            (example,),
            str(path),
            input_names=["image"],
            output_names=["depth"],
            dynamic_axes={"image": {0: "batch"}, "depth": {0: "batch"}},
            opset_version=opset,
            do_constant_folding=True,
            dynamo=False,
        )
    import onnx

    onnx.checker.check_model(str(path))
    return path


def parity_inputs(height: int, width: int, seed: int = 0) -> dict[str, Tensor]:
    """Test images [B,3,H,W] in [0, 1]: uniform noise and rendered street scenes, B = 1 and 3.

    Args:
        height: Image height.
        width: Image width.
        seed: Seed of the noise and the scene.

    Returns:
        {"random b1", "random b3", "scene b1", "scene b3"} -> image batches.
    """
    from monopp.data.synthetic import make_scene

    generator = torch.Generator().manual_seed(seed)
    noise = torch.rand(3, 3, height, width, generator=generator)
    scene = make_scene(width=width, height=height, num_frames=3, seed=seed, moving_objects=1)
    frames = torch.from_numpy(scene.images).permute(0, 3, 1, 2).float().contiguous()
    return {
        "random b1": noise[:1],
        "random b3": noise,
        "scene b1": frames[:1],
        "scene b3": frames,
    }


def check_parity(
    model: torch.nn.Module, path: str | Path, inputs: dict[str, Tensor]
) -> dict[str, dict[str, float]]:
    """Run the ONNX file with onnxruntime (CPU) and ``model`` with PyTorch on the same inputs.

    Args:
        model: The PyTorch model (moved to the CPU, eval mode).
        path: The ONNX file.
        inputs: Named image batches [B,3,H,W].

    Returns:
        Per input: {"max_rel": max |d_onnx - d_torch| / d_torch, "max_abs": metres,
        "mean_depth": metres}.

    Raises:
        ParityError: An output has the wrong shape.
    """
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.log_severity_level = 3
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    model = model.cpu().eval()
    results = {}
    for name, images in inputs.items():
        with torch.no_grad():
            reference = model(images).numpy().astype(np.float64)
        (onnx_depth,) = session.run(["depth"], {"image": images.numpy().astype(np.float32)})
        if onnx_depth.shape != reference.shape:
            raise ParityError(
                f"{name}: onnxruntime gave shape {onnx_depth.shape}, PyTorch {reference.shape}"
            )
        diff = np.abs(onnx_depth.astype(np.float64) - reference)
        results[name] = {
            "max_rel": float((diff / np.maximum(reference, 1e-12)).max()),
            "max_abs": float(diff.max()),
            "mean_depth": float(reference.mean()),
        }
    return results


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``monopp.export``.

    Returns:
        The parser.
    """
    parser = OneLineParser(
        prog=PROG,
        description="Export the student of a MonoPP checkpoint to ONNX (input 'image' "
        "[B,3,H,W] in [0, 1], output 'depth' [B,1,H,W] metres, dynamic batch) and check it "
        "against PyTorch with onnxruntime.",
        epilog="example: python -m monopp.export --checkpoint runs/kitti/best.pt "
        "--output monopp.onnx",
    )
    parser.add_argument("--checkpoint", required=True, metavar="CKPT", help="monopp checkpoint")
    parser.add_argument("--weights", choices=WEIGHTS_CHOICES, default="auto", help=WEIGHTS_HELP)
    parser.add_argument("--output", required=True, metavar="FILE", help="ONNX file to write")
    parser.add_argument(
        "--height", type=int, help="input height, a multiple of 32, >= 64 (default: training size)"
    )
    parser.add_argument(
        "--width", type=int, help="input width, a multiple of 32, >= 64 (default: training size)"
    )
    parser.add_argument(
        "--opset", type=int, default=DEFAULT_OPSET, help=f"ONNX opset (default {DEFAULT_OPSET})"
    )
    parser.add_argument(
        "--check",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="check onnxruntime against PyTorch after exporting (default: on)",
    )
    parser.add_argument(
        "--tolerance",
        type=float,
        default=DEFAULT_TOLERANCE,
        help=f"largest allowed relative depth difference (default {DEFAULT_TOLERANCE:g})",
    )
    return parser


def _error(message: object) -> None:
    text = " ".join(str(message).split())
    print(f"{PROG}: error: {text[:500]}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line.

    Args:
        argv: The arguments without the program name; None = ``sys.argv[1:]``.

    Returns:
        The exit status: 0 = done, 1 = the parity check failed (nothing written),
        2 = usage error or unreadable checkpoint.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    for name in ("height", "width"):
        value = getattr(args, name)
        if value is not None and (value < 64 or value % 32):
            parser.error(f"--{name} must be a multiple of 32, at least 64, got {value}")
    if not 7 <= args.opset <= 25:
        parser.error(f"--opset must be in [7, 25], got {args.opset}")
    if not args.tolerance > 0:
        parser.error(f"--tolerance must be > 0, got {args.tolerance}")
    output = Path(args.output)
    if output.is_dir():
        parser.error(f"--output {output} is a folder; give the ONNX file name")
    if not output.parent.is_dir():
        _error(f"output folder {output.parent} does not exist")
        return 2

    from monopp.deploy.model import load_depth_model

    try:
        model, _ = load_depth_model(args.checkpoint, "cpu", args.weights)
    except CheckpointError as error:
        _error(error)
        return 2
    height = args.height or model.height
    width = args.width or model.width
    fd, tmp_name = tempfile.mkstemp(prefix=f".{output.name}.", suffix=".tmp", dir=output.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        export_onnx(model, tmp, height, width, args.opset)
        print(
            f"exported the student ({height}x{width}, opset {args.opset}, dynamic batch) "
            f"of {args.checkpoint}"
        )
        if args.check:
            results = check_parity(model, tmp, parity_inputs(height, width))
            worst = max(r["max_rel"] for r in results.values())
            print(f"parity onnxruntime vs PyTorch (tolerance {args.tolerance:g} relative):")
            for name, r in results.items():
                print(
                    f"  {name}: max relative {r['max_rel']:.2e}, max absolute "
                    f"{r['max_abs']:.2e} m (mean depth {r['mean_depth']:.2f} m)"
                )
            if not worst < args.tolerance:
                raise ParityError(
                    f"largest relative difference {worst:.2e} >= {args.tolerance:g}; "
                    f"{output} not written"
                )
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp made it private; give it the usual mode
        os.replace(tmp, output)
    except ParityError as error:
        _error(error)
        return 1
    except Exception as error:  # noqa: BLE001 - an exporter failure, reported in one line
        _error(f"export failed: {type(error).__name__}: {error}")
        return 1
    finally:
        tmp.unlink(missing_ok=True)
    size = output.stat().st_size / 2**20
    print(f"wrote {output} ({size:.1f} MiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
