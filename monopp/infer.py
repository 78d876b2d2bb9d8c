"""Predict metric depth maps (and point clouds) with a trained MonoPP checkpoint.

``python -m monopp.infer --checkpoint CKPT --input IMAGE|FOLDER|VIDEO --output DIR``

Frames of any size are resized to the model's training size and the depth is upsampled
back; see :mod:`monopp.deploy.outputs` for the files written. Intrinsics come from
``--intrinsics FILE`` (the camera-file format of :mod:`monopp.data.folder`), from ``--fx --fy
--cx --cy`` (pixels of the input frames), else from the checkpoint's own camera (a checkpoint
trained on the ``folder`` dataset stores its camera file's), else KITTI's normalised K scaled
to each frame (with a warning); the console names the one used. The camera height, pitch and
roll come from the flags, else the camera file, else the checkpoint's camera, else the
checkpoint's config (:mod:`monopp.deploy.camera`). The disparity PNGs are coloured on a fixed
metric scale (``--colour-range 3 80`` metres, the default) or per frame (``--colour-range
per-frame``). Usage errors, a missing checkpoint and unreadable inputs print one line and exit
with status 2, leaving nothing in the output folder.

The student runs along the fastest inference path that stays within 1 % of plain float32
(``--path auto``, the default; :func:`monopp.deploy.paths.select_path`): on a CPU with bf16
units, bfloat16 autocast with channels-last memory and folded BatchNorm, on CUDA float16; the
check runs once per call on a rendered probe frame. ``--path fp32`` forces plain float32.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

from monopp.data.images import DataError
from monopp.deploy.outputs import DEFAULT_COLOUR_RANGE
from monopp.deploy.paths import INFERENCE_PATHS
from monopp.utils.checkpoint import WEIGHTS_CHOICES, WEIGHTS_HELP, CheckpointError
from monopp.utils.cli import OneLineParser
from monopp.utils.pointcloud import DEFAULT_MAX_RANGE

PROG = "monopp.infer"


class _HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, showing ``--colour-range``'s two forms as they are typed."""

    def _format_args(self, action: argparse.Action, default_metavar: str) -> str:
        if action.dest == "colour_range":
            return "{MIN MAX | per-frame}"
        return super()._format_args(action, default_metavar)


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``monopp.infer``.

    Returns:
        The parser.
    """
    parser = OneLineParser(
        prog=PROG,
        formatter_class=_HelpFormatter,
        description="Predict metric depth maps (and point clouds) with a trained MonoPP "
        "checkpoint, for an image, a folder of images or a video.",
        epilog="example: python -m monopp.infer --checkpoint runs/kitti/best.pt --input "
        "drive.mp4 --every 5 --intrinsics camera.yaml --ply --output out/drive",
    )
    parser.add_argument("--checkpoint", required=True, metavar="CKPT", help="monopp checkpoint")
    parser.add_argument("--weights", choices=WEIGHTS_CHOICES, default="auto", help=WEIGHTS_HELP)
    parser.add_argument(
        "--input", required=True, metavar="PATH", help="an image, a folder of images or a video"
    )
    parser.add_argument("--output", required=True, metavar="DIR", help="output folder")
    cam = parser.add_argument_group("camera")
    cam.add_argument(
        "--intrinsics",
        metavar="FILE",
        help="camera file (yaml/json: fx fy cx cy [image_width image_height | normalized: "
        "true] [camera_height pitch_deg roll_deg]); default: the checkpoint's own camera "
        "(folder-trained checkpoints), else KITTI's normalised K",
    )
    for name in ("fx", "fy", "cx", "cy"):
        cam.add_argument(
            f"--{name}", type=float, help=f"{name} in pixels of the input frames (all four)"
        )
    cam.add_argument(
        "--camera-height",
        type=float,
        metavar="M",
        help="camera height above the road in metres (default: camera file, else the "
        "checkpoint's camera, else its data.camera_height)",
    )
    cam.add_argument(
        "--pitch", type=float, metavar="DEG", help="camera pitch in degrees, + = looking down"
    )
    cam.add_argument("--roll", type=float, metavar="DEG", help="camera roll in degrees")
    out = parser.add_argument_group("output")
    near, far = DEFAULT_COLOUR_RANGE
    out.add_argument(
        "--colour-range",
        nargs="+",
        default=[str(near), str(far)],
        help=f"colours of <name>_disp.png: a fixed metric scale, disparity 1/MAX to 1/MIN "
        f"(MIN, MAX in metres; clipped; default {near:g} {far:g}, the same in every frame), "
        "or per-frame (each frame's 5th-95th percentile: more detail, not comparable)",
    )
    out.add_argument("--ply", action="store_true", help="also write <name>.ply point clouds")
    out.add_argument("--ply-ascii", action="store_true", help="ascii PLY instead of binary")
    out.add_argument(
        "--max-range",
        type=float,
        default=DEFAULT_MAX_RANGE,
        metavar="M",
        help=f"PLY: skip points farther than this from the camera (default {DEFAULT_MAX_RANGE:g})",
    )
    out.add_argument(
        "--ply-stride", type=int, default=1, metavar="N", help="PLY: every N-th row and column"
    )
    run = parser.add_argument_group("run")
    run.add_argument(
        "--every", type=int, default=1, metavar="N", help="every N-th frame of a video/folder"
    )
    run.add_argument("--batch-size", type=int, default=4, metavar="N", help="frames per pass")
    run.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    run.add_argument(
        "--path",
        choices=("auto", *INFERENCE_PATHS),
        default="auto",
        help="how the student runs: auto = the fastest path within 1%% of plain float32 "
        "(default); fp32 = plain float32",
    )
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def _colour_range(parser: argparse.ArgumentParser, values: list[str]) -> tuple | None:
    """``--colour-range`` as (MIN, MAX) metres, or None for per-frame."""
    if values == ["per-frame"]:
        return None
    usage = "--colour-range takes MIN MAX (metres, 0 < MIN < MAX) or per-frame"
    if len(values) != 2:
        parser.error(f"{usage}, got {' '.join(values)}")
    try:
        near, far = (float(v) for v in values)
    except ValueError:
        parser.error(f"{usage}, got {' '.join(values)}")
    if not (math.isfinite(near) and math.isfinite(far) and 0 < near < far):
        parser.error(f"{usage}, got {' '.join(values)}")
    return near, far


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    values = [args.fx, args.fy, args.cx, args.cy]
    if any(v is not None for v in values) and any(v is None for v in values):
        parser.error("--fx, --fy, --cx and --cy go together: give all four")
    if args.intrinsics and args.fx is not None:
        parser.error("give --intrinsics or --fx/--fy/--cx/--cy, not both")
    if args.fx is not None and not (args.fx > 0 and args.fy > 0):
        parser.error("--fx and --fy must be > 0")
    if args.camera_height is not None and not args.camera_height > 0:
        parser.error(f"--camera-height must be > 0 metres, got {args.camera_height}")
    for name in ("pitch", "roll"):
        value = getattr(args, name)
        if value is not None and not -90 < value < 90:
            parser.error(f"--{name} must be in (-90, 90) degrees, got {value}")
    if not args.max_range > 0:
        parser.error(f"--max-range must be > 0, got {args.max_range}")
    for name in ("ply_stride", "every", "batch_size"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: CUDA is not available")
    args.colour_range = _colour_range(parser, args.colour_range)


def _warn(message: str) -> None:
    print(f"{PROG}: warning: {message}", file=sys.stderr)


def _error(error: Exception) -> None:
    text = " ".join(str(error).split())  # one line, whatever the exception held
    print(f"{PROG}: error: {text[:500]}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line.

    Args:
        argv: The arguments without the program name; None = ``sys.argv[1:]``.

    Returns:
        The exit status: 0 = done, 2 = usage error / unreadable checkpoint or input,
        1 = an I/O failure while writing.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    _check_args(parser, args)
    from monopp.deploy.camera import CameraSetup, choose_camera
    from monopp.deploy.frames import open_frames
    from monopp.deploy.model import load_depth_model
    from monopp.deploy.outputs import PlyOptions
    from monopp.deploy.paths import select_path
    from monopp.deploy.run import format_summary, run_inference

    device = args.device
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if args.path != "auto" and device not in INFERENCE_PATHS[args.path].devices:
        parser.error(f"--path {args.path} runs on {'/'.join(INFERENCE_PATHS[args.path].devices)}")
    try:
        file_values: dict = {}
        if args.intrinsics:
            camera, file_values = CameraSetup.from_file(args.intrinsics)
        elif args.fx is not None:
            camera = CameraSetup.from_values(args.fx, args.fy, args.cx, args.cy)
        else:
            camera = None
        with open_frames(args.input, args.every) as frames:
            model, cfg = load_depth_model(args.checkpoint, device, args.weights)
            runner, tried = select_path(model, args.path)
            choice = choose_camera(
                camera, file_values, model.training_camera, cfg.data,
                args.camera_height, args.pitch, args.roll,
            )  # fmt: skip
            if choice.warning:
                _warn(choice.warning)
            ply = None
            if args.ply:
                max_range = args.max_range if math.isfinite(args.max_range) else None
                ply = PlyOptions(not args.ply_ascii, max_range, args.ply_stride)
            summary = run_inference(
                runner,
                frames,
                choice.camera,
                args.output,
                choice.camera_height,
                choice.pitch_deg,
                choice.roll_deg,
                ply=ply,
                batch_size=args.batch_size,
                progress=not args.quiet,
                info={
                    "checkpoint": str(Path(args.checkpoint)),
                    "device": device,
                    "camera_height_source": choice.height_source,
                    "inference_path": runner.path.name,
                    "inference_path_rel_diff": tried,
                },
                colour_range=args.colour_range,
            )
    except (CheckpointError, DataError) as error:
        _error(error)
        return 2
    except OSError as error:
        _error(error)
        return 1
    for line in format_summary(summary):
        print(line)
    name = runner.path.name
    check = "" if name == "fp32" else (
        f"; median depth difference to float32 {100 * tried[name]:.2f}% on a probe frame"
    )  # fmt: skip
    print(f"inference path: {name} ({runner.path.description}{check})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
