"""Evaluate a checkpoint: ``python -m monopp.evaluate --checkpoint CKPT --split SPLIT ...``.

Depth (PROTOCOL.md D, E.6; the logic is :mod:`monopp.evaluation.evaluator`)::

    python -m monopp.evaluate --checkpoint CKPT --split eigen|eigen_benchmark|cityscapes|synthetic
        --data-path DIR [--splits-dir DIR | --split-file FILE] [--gt FILE|DIR] [--post-process]
        [--scaling metric|median|both|camera-height] [--scale-method median|ransac]
        [--camera-height M] [--ext-disp FILE.npy] [--output DIR]

Model settings (encoder, size, depth range) come from the checkpoint. The community table is
printed (a row per scaling: ``metric`` = no scaling, MonoPP's claim; ``median`` = per-image
median scaling; ``camera_height`` = scale recovered from the road and the known camera height)
and ``metrics.json``, ``metrics.csv`` and ``per_image.csv`` are written to ``--output``
(default ``<run>/eval/<split>[_pp]`` for ``<run>/checkpoints/X.pt``). ``--ext-disp`` scores
saved disparities [N, H, W] (1 / depth; another method's predictions) with the same code; for
scale-less ones read the median or camera-height rows.

Pose (KITTI odometry 09 / 10, or a drive with ``poses.txt`` such as a synthetic test drive)::

    python -m monopp.evaluate --pose --checkpoint CKPT --data-path DIR --sequence 09

prints and writes ``pose_metrics.json`` (5-frame snippet ATE with and without per-snippet
scale alignment, whole-trajectory errors) and ``pred_poses.txt`` (the chained trajectory,
KITTI format). Usage errors and a missing or foreign checkpoint exit with status 2, missing or
broken data with 1, each with a one-line message.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from monopp.utils.checkpoint import WEIGHTS_CHOICES, WEIGHTS_HELP
from monopp.utils.cli import OneLineParser, int_at_least, positive_float

PROG = "monopp.evaluate"
SPLITS = ("eigen", "eigen_benchmark", "cityscapes", "synthetic")
SCALINGS = ("metric", "median", "both", "camera-height")


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``monopp.evaluate``.

    Returns:
        The parser.
    """
    parser = OneLineParser(
        prog=PROG,
        description="Evaluate a MonoPP checkpoint: depth metrics on a test split (metric and "
        "median-scaled rows), or odometry (--pose).",
        epilog="examples: python -m monopp.evaluate --checkpoint runs/kitti/checkpoints/best.pt "
        "--split eigen --data-path data/kitti --gt splits/eigen/gt_depths.npz  |  "
        "python -m monopp.evaluate --pose --checkpoint CKPT --data-path data/odometry "
        "--sequence 09",
    )
    add = parser.add_argument
    add("--checkpoint", metavar="CKPT", help="monopp checkpoint (optional with --ext-disp)")
    add("--weights", choices=WEIGHTS_CHOICES, default="auto", help=WEIGHTS_HELP)
    add("--split", choices=SPLITS, help="test split (depth evaluation)")
    add("--data-path", metavar="DIR", help="dataset root (KITTI raw, Cityscapes, synthetic)")
    add(
        "--splits-dir",
        metavar="DIR",
        help="folder of the split folders (default: DATA/splits for synthetic, else splits)",
    )
    add(
        "--split-file",
        metavar="FILE",
        help="the split's test list (default: SPLITS_DIR/SPLIT/test_files.txt)",
    )
    add(
        "--gt",
        metavar="PATH",
        help="KITTI: gt_depths.npz of python -m monopp.export_gt (default: beside the split "
        "file if there, else computed from DATA); cityscapes: the folder of {i:03d}_depth.npy",
    )
    add("--post-process", action="store_true", help="blend with the mirrored image (PP)")
    add(
        "--scaling",
        choices=SCALINGS,
        default="both",
        help="rows: metric (no scaling), median, both (default), camera-height (adds the "
        "camera-height-scaled row to both)",
    )
    add(
        "--scale-method",
        choices=("median", "ransac"),
        default="median",
        help="camera-height scale recovery: median of road heights (default) or RANSAC plane",
    )
    add(
        "--camera-height",
        type=positive_float,
        metavar="M",
        help="known camera height for camera-height scaling (default: per image from the "
        "dataset's camera files, else the checkpoint's / KITTI's 1.65 m)",
    )
    add(
        "--ext-disp",
        metavar="FILE.npy",
        help="score these disparities [N,H,W] (1/depth) instead of running the model; for "
        "scale-less ones read the median or camera-height rows",
    )
    add("--output", metavar="DIR", help="results folder (default: RUN/eval/SPLIT[_pp])")
    add("--image-ext", choices=("png", "jpg"), help="KITTI image extension (default: ckpt's)")
    add("--batch-size", type=int_at_least(1), default=16, metavar="N", help="images per batch")
    add("--num-workers", type=int_at_least(0), default=2, metavar="N", help="loader workers")
    add("--device", choices=("auto", "cpu", "cuda"), default="auto", help="where the net runs")
    add("--quiet", action="store_true", help="no progress bar")
    pose = parser.add_argument_group("pose evaluation")
    pose.add_argument("--pose", action="store_true", help="evaluate the pose net instead")
    pose.add_argument(
        "--sequence",
        metavar="SEQ",
        help="odometry sequence (09, 10: DATA/sequences/SEQ) or a drive folder with poses.txt",
    )
    pose.add_argument(
        "--snippet-length", type=int_at_least(1), default=5, metavar="L", help="frames per snippet"
    )
    return parser


def _device(name: str):
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise _Usage("--device cuda: CUDA is not available")
    return torch.device(name)


def _default_output(args) -> Path:
    suffix = "_pp" if getattr(args, "post_process", False) else ""
    if args.ext_disp and not args.checkpoint:
        base = Path(args.ext_disp).resolve().parent
        return base / "eval" / f"{Path(args.ext_disp).stem}_{args.split}{suffix}"
    ckpt = Path(args.checkpoint).resolve()
    run = ckpt.parent.parent if ckpt.parent.name == "checkpoints" else ckpt.parent
    name = f"pose_{Path(args.sequence).name}" if args.pose else f"{args.split}{suffix}"
    return run / "eval" / name


def _evaluate_depth(args, device) -> int:
    from monopp.config import FlatMaskConfig
    from monopp.deploy.model import load_depth_model
    from monopp.evaluation import evaluator as ev

    data_path = Path(args.data_path)
    splits_dir = Path(
        args.splits_dir or (data_path / "splits" if args.split == "synthetic" else "splits")
    )
    split_file = Path(args.split_file or splits_dir / args.split / "test_files.txt")
    if not split_file.is_file():
        raise _Usage(
            f"split file {split_file} not found (give --splits-dir or --split-file; the "
            f"official lists come from scripts/download_splits.py)"
        )
    model = cfg = None
    if args.checkpoint:
        model, cfg = load_depth_model(args.checkpoint, device, args.weights)
    ext_disp = None
    if args.ext_disp:
        import numpy as np

        if not Path(args.ext_disp).is_file():
            raise _Data(f"--ext-disp file {args.ext_disp} not found")
        try:
            shape = np.load(args.ext_disp, mmap_mode="r").shape
        except (OSError, ValueError) as error:
            raise _Data(f"--ext-disp {args.ext_disp} is not a readable .npy: {error}") from None
        if len(shape) not in (3, 4):
            raise _Data(f"--ext-disp {args.ext_disp} has shape {shape}, expected [N, H, W]")
        height, width = int(shape[-2]), int(shape[-1])
    else:
        height, width = cfg.data.height, cfg.data.width
    data_cfg = cfg.data if cfg is not None else None
    dataset, ground_truth, gt_source = ev.build_eval_dataset(
        args.split, data_path, split_file, height, width, data_cfg, args.gt, args.image_ext
    )
    if args.ext_disp:
        ext_disp = ev.load_ext_disp(args.ext_disp, len(dataset), args.split, splits_dir)
    rows = ev.rows_for_scaling(args.scaling)
    scale = None
    if "camera_height" in rows:
        flat = cfg.loss.flat if cfg is not None else FlatMaskConfig()
        scale = ev.ScaleSettings(
            method=args.scale_method,
            max_angle_deg=flat.max_angle_deg,
            max_gamma=flat.max_gamma,
            normal_offset=flat.normal_offset,
            trapezoid=tuple(flat.trapezoid),
            camera_height=args.camera_height,
        )
    what = args.ext_disp if args.ext_disp else args.checkpoint
    if not args.quiet:
        print(f"evaluating {what} on {args.split} ({len(dataset)} images, GT: {gt_source})")
        if model is not None:
            print(_describe_checkpoint(model.checkpoint_info))
    labels = ev.synthetic_labels(dataset, data_path) if args.split == "synthetic" else None
    predictions = ev.predictions_from_model(
        model,
        dataset,
        ground_truth,
        post_process=args.post_process,
        batch_size=args.batch_size,
        num_workers=args.num_workers,
        device=device,
        scale=scale,
        ext_disp=ext_disp,
        labels=labels,
    )
    results, skipped = ev.score_predictions(
        predictions, args.split, rows, total=len(dataset), progress=not args.quiet
    )
    if not results:
        raise _Data(f"no image of {split_file} has a scored GT pixel")
    summary = ev.summarize(
        results,
        rows,
        args.split,
        str(args.checkpoint) if args.checkpoint else None,
        post_process=args.post_process,
        ext_disp=str(args.ext_disp) if args.ext_disp else None,
        scale=scale,
        skipped=skipped,
    )
    if model is not None:
        summary["checkpoint_info"] = model.checkpoint_info
    output = Path(args.output) if args.output else _default_output(args)
    paths = ev.write_results(output, summary, results, rows)
    print(ev.format_table(summary))
    print(f"wrote {paths['json']}, {paths['csv'].name}, {paths['per_image'].name}")
    return 0


def _describe_checkpoint(info: dict) -> str:
    """One line: the training state of a checkpoint and whether it is the run's selected best.

    A checkpoint carries the run's best-so-far record (``selection``); it is that model when
    it was written at the end of the selected epoch (``epoch`` counts finished epochs).
    """
    where = f"checkpoint after step {info.get('step')}"
    if info.get("weights") == "ema":
        where += " (its weight average, optim.ema_decay)"
    selection = info.get("selection")
    if not selection:
        return f"{where}; no validated epoch had been selected as best when it was written"
    gt = "uses ground truth" if selection["uses_ground_truth"] else "no ground truth"
    how = f"{selection['criterion']} ({gt}), value {selection['value']:.4f}"
    if info.get("epoch_step") == 0 and info.get("epoch") == selection["epoch"] + 1:
        return f"{where}: the best validated epoch ({selection['epoch']}) by {how}"
    return f"{where}: not the selected best (epoch {selection['epoch']} by {how})"


def _evaluate_pose(args, device) -> int:
    import json

    import numpy as np

    from monopp.evaluation import pose as pe

    net, cfg = pe.load_pose_model(args.checkpoint, device, args.weights)
    ext = args.image_ext or cfg.data.image_ext
    frames, gt_poses = pe.read_pose_sequence(args.data_path, args.sequence, ext)
    if len(frames) < args.snippet_length:
        raise _Data(
            f"sequence {args.sequence!r} has {len(frames)} frames, fewer than "
            f"--snippet-length {args.snippet_length}"
        )
    pred = pe.predict_relative_poses(
        net,
        frames,
        cfg.data.height,
        cfg.data.width,
        batch_size=args.batch_size,
        device=device,
        progress=not args.quiet,
    )
    result = pe.evaluate_trajectory(gt_poses, pred, args.snippet_length)
    result = {"sequence": args.sequence, "checkpoint": str(args.checkpoint), **result}
    output = Path(args.output) if args.output else _default_output(args)
    output.mkdir(parents=True, exist_ok=True)
    (output / "pose_metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    trajectory = pe.trajectory_from_relative(pred)[:, :3, :].reshape(len(pred) + 1, 12)
    np.savetxt(output / "pred_poses.txt", trajectory, fmt="%.9e")
    traj = result["trajectory"]
    a, u = result["ate_aligned"], result["ate_unaligned"]
    print(f"sequence {args.sequence}: {result['num_frames']} frames, {result['num_snippets']} "
          f"snippets of {args.snippet_length}")  # fmt: skip
    print(f"ATE (per-snippet scale)  {a['mean']:.4f} +- {a['std']:.4f}")
    print(f"ATE (no alignment)       {u['mean']:.4f} +- {u['std']:.4f}")
    print(
        f"trajectory: RMSE {traj['ate_rmse']:.3f} m (scaled x{traj['scale']:.3f}: "
        f"{traj['ate_rmse_scaled']:.3f} m), end-point {traj['final_error']:.3f} m over "
        f"{traj['path_length']:.1f} m"
    )
    if traj["segments"] is not None:
        seg = traj["segments"]
        print(
            f"KITTI segments: t_err {seg['translation_pct']:.2f} %, r_err "
            f"{seg['rotation_deg_per_100m']:.3f} deg/100 m"
        )
    print(f"wrote {output / 'pose_metrics.json'}, pred_poses.txt")
    return 0


class _Usage(Exception):
    """A usage problem found after parsing (exit status 2)."""


class _Data(Exception):
    """Missing or broken data (exit status 1)."""


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line.

    Args:
        argv: The arguments without the program name; None = ``sys.argv[1:]``.

    Returns:
        The exit status: 0 done, 1 missing or broken data / checkpoint, 2 usage error.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.pose:
        for name in ("checkpoint", "data_path", "sequence"):
            if not getattr(args, name):
                parser.error(f"--pose needs --{name.replace('_', '-')}")
    else:
        if not args.split:
            parser.error("--split is required (or --pose)")
        if not args.data_path:
            parser.error("--data-path is required")
        if not args.checkpoint and not args.ext_disp:
            parser.error("--checkpoint is required (optional only with --ext-disp)")
        if args.ext_disp and args.post_process:
            parser.error("--post-process needs the model; it cannot apply to --ext-disp")
    if not Path(args.data_path).is_dir():
        parser.error(f"--data-path {args.data_path} is not a folder")

    from monopp.data.images import DataError
    from monopp.data.splits import SplitError
    from monopp.utils.checkpoint import CheckpointError

    def fail(message: str, status: int) -> int:
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return status

    try:
        device = _device(args.device)
        return _evaluate_pose(args, device) if args.pose else _evaluate_depth(args, device)
    except (_Usage, SplitError, CheckpointError) as error:
        return fail(str(error), 2)
    except (_Data, DataError) as error:
        return fail(str(error), 1)


if __name__ == "__main__":
    sys.exit(main())
