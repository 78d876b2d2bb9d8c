"""The command line of ``python -m monopp.data.synthetic``: arguments, their checks and ``main``.

``build_parser`` defines the flags (with layout-dependent defaults filled in by ``_resolve``);
``main(argv)`` parses and checks them and writes the dataset
(``monopp.data.synthetic.generate.write_dataset``).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from monopp.data.synthetic.generate import write_dataset
from monopp.data.synthetic.rig import CITYSCAPES_INTRINSICS, KITTI_INTRINSICS
from monopp.utils.cli import OneLineParser

_LAYOUT_DEFAULTS = {
    "kitti": {"width": 640, "height": 192, "camera_height": 1.65, "pitch": 0.0,
              "intrinsics": KITTI_INTRINSICS},
    "cityscapes": {"width": 1024, "height": 384, "camera_height": 1.22, "pitch": 2.18,
                   "intrinsics": CITYSCAPES_INTRINSICS},
}


def _int_range(lo: int, hi: int | None = None):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < lo or (hi is not None and value > hi):
            bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
            raise argparse.ArgumentTypeError(f"must be an integer {bound}, got {text!r}")
        return value

    return parse


def _float_range(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and (
            value < hi if hi_open else value <= hi)
        if not ok:
            left, right = "(" if lo_open else "[", ")" if hi_open else "]"
            raise argparse.ArgumentTypeError(
                f"must be a number in {left}{lo:g}, {hi:g}{right}, got {text!r}")
        return value

    return parse


def _float_list(count: int, what: str):
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            values = ()
        if len(values) != count or not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return values

    return parse


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m monopp.data.synthetic``."""
    parser = OneLineParser(
        prog="python -m monopp.data.synthetic",
        description="Write a synthetic driving dataset with exact ground truth (depth, poses, "
        "dynamic masks, lidar) in the KITTI raw or the preprocessed Cityscapes layout. Layout-"
        "dependent defaults: kitti 640x192, 1.65 m, pitch 0, K (0.58, 1.92, 0.5, 0.5); "
        "cityscapes 1024x384, 1.22 m, pitch 2.18 deg, K (1.10475, 2.94961, 0.53563, 0.66815).",
    )
    add = parser.add_argument
    add("--out", required=True, metavar="DIR", help="output directory (must be absent or empty)")
    add("--layout", choices=("kitti", "cityscapes"), default="kitti", help="dataset layout")
    add("--sequences", type=_int_range(1, 10000), default=4, metavar="N",
        help="number of sequences")
    add("--frames", type=_int_range(3, 100000), default=50, metavar="F",
        help="frames per sequence (>= 3)")
    add("--width", type=_int_range(8, 8192), default=None, metavar="W",
        help="image width in pixels")
    add("--height", type=_int_range(8, 8192), default=None, metavar="H",
        help="image height in pixels")
    add("--camera-height", type=_float_range(0.3, 10.0, lo_open=True), default=None,
        metavar="M", help="camera height above the road (m)")
    add("--pitch", type=_float_range(-30.0, 30.0, True, True), default=None,
        metavar="DEG", help="camera pitch in degrees, positive = looking down")
    add("--roll", type=_float_range(-30.0, 30.0, True, True), default=0.0,
        metavar="DEG", help="camera roll in degrees")
    add("--intrinsics", type=_float_list(4, "4 comma-separated numbers fx,fy,cx,cy"),
        default=None, metavar="FX,FY,CX,CY",
        help="normalised fx,fy,cx,cy (row 0 x width, row 1 x height)")
    add("--seed", type=_int_range(0), default=0, metavar="S", help="random seed")
    add("--moving-objects", type=_int_range(0, 100), default=4, metavar="K",
        help="moving cars per sequence (other lanes)")
    add("--lead-car-fraction", type=_float_range(0.0, 1.0), default=0.5,
        help="fraction of sequences with a car ahead at exactly the ego speed")
    add("--standstill-fraction", type=_float_range(0.0, 1.0), default=0.05,
        help="fraction of frame steps standing still (|T| = 0)")
    add("--creep-fraction", type=_float_range(0.0, 1.0), default=0.05,
        help="fraction of frame steps creeping (0.02-0.1 m per frame)")
    add("--speed-range", type=_float_list(2, "MIN,MAX metres per frame"), default=(0.6, 1.4),
        metavar="MIN,MAX", help="cruise speed range, metres per frame")
    add("--oscillation", type=_float_range(0.0, 5.0), default=0.0,
        help="pitch oscillation amplitude in degrees (roll: half)")
    add("--brightness-jitter", type=_float_range(0.0, 1.0, hi_open=True), default=0.0,
        help="per-frame global brightness gain in 1 +- this")
    add("--supersample", type=_int_range(1, 4), default=1, help="s x s colour rays per pixel")
    add("--max-depth", type=_float_range(5.0, 250.0), default=100.0,
        help="render distance (z-depth, m); farther surfaces are sky")
    add("--val-sequences", type=_int_range(0), default=None,
        help="held-out validation sequences (default: 10%%, at least 1 if >= 2 sequences)")
    add("--test-sequences", type=_int_range(0), default=None,
        help="held-out test sequences (default: 10%%, at least 1 if >= 3 sequences)")
    add("--jpeg-quality", type=_int_range(1, 100), default=95,
        help="JPEG quality of the cityscapes triplets")
    add("--workers", type=_int_range(1, 256), default=1, help="processes (one sequence each)")
    add("--overwrite", action="store_true",
        help="replace an existing output directory written by this generator")
    add("--quiet", action="store_true", help="no progress bar")
    return parser


def _resolve(args, parser) -> None:
    defaults = _LAYOUT_DEFAULTS[args.layout]
    for name in ("width", "height", "camera_height", "pitch", "intrinsics"):
        if getattr(args, name) is None:
            setattr(args, name, defaults[name])
    n = args.sequences
    if args.val_sequences is None:
        args.val_sequences = max(1, round(0.1 * n)) if n >= 2 else 0
    if args.test_sequences is None:
        args.test_sequences = max(1, round(0.1 * n)) if n >= 3 else 0
    if args.val_sequences + args.test_sequences > n:
        parser.error(f"argument --val-sequences: {args.val_sequences} val + "
                     f"{args.test_sequences} test sequences exceed --sequences {n}")
    lo, hi = args.speed_range
    if not 0.0 <= lo <= hi <= 5.0:
        parser.error(f"argument --speed-range: must satisfy 0 <= MIN <= MAX <= 5, got "
                     f"{lo:g},{hi:g}")
    if args.standstill_fraction + args.creep_fraction > 1.0:
        parser.error("argument --standstill-fraction: standstill + creep fractions exceed 1")
    fx, fy, _, _ = args.intrinsics
    if fx <= 0 or fy <= 0:
        parser.error("argument --intrinsics: fx and fy must be > 0")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        parser.error(f"argument --out: {str(out)!r} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not args.overwrite:
            parser.error(f"argument --out: {str(out)!r} exists and is not empty "
                         "(pass --overwrite to replace it)")
        if not (out / "synthetic_info.json").is_file():
            parser.error(f"argument --out: refusing to replace {str(out)!r}: it was not "
                         "written by this generator (no synthetic_info.json)")


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit status.

    Args:
        argv: Arguments (default: ``sys.argv[1:]``).

    Returns:
        0 on success (argument errors exit with status 2).
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    _resolve(args, parser)
    write_dataset(args)
    return 0
