"""The report of ``make demo``: metrics, the metric-scale claim, test frames, real KITTI frames.

    python scripts/demo_report.py --run runs/demo [--control runs/demo_control] [--frames 3]
        [--kitti ../shared/data] [--started-at UNIX_SECONDS]

Reads ``RUN/metrics.json`` (``python -m monopp.evaluate ... --scaling both --output RUN``) and
the control's, and writes ``RUN/report.md`` with ``RUN/report/*.png``:

* the claim of the demo and whether it is met, for the trained model (named by what it
  trained without, e.g. "MonoPP without L_consist") and for the control: the
  median ratio GT/pred within 1 +- 0.1 and the metric AbsRel at most 1.3 x the median-scaled
  AbsRel (:func:`monopp.evaluation.report.check_metric_claim`); every number comes from the
  JSON files;
* the metric and median-scaled rows of both evaluations;
* per chosen synthetic test frame (evenly spread over the test split, among the frames that
  have both source frames): the input, the predicted disparity (1 / depth) beside the GT's
  in the same colours, M_flat and M_static of the training forward pass of the trained model
  (``MonoPP.forward`` in the last stage, the distillation stage, without gradients), and the
  point cloud of the predicted depth (written as a PLY, read back) rendered from above and
  behind the camera beside the GT's;
* with ``--kitti DIR`` holding the shared KITTI frames (``kitti_raw_*_seq40/input`` and the
  2011_09_26 calibration, or a folder of images): ``python -m monopp.infer`` on a few of them
  into ``RUN/kitti_infer``, and their depth maps (one fixed colour scale for every frame,
  :data:`KITTI_COLOUR_RANGE`) and per-frame camera-height estimates (a
  model trained only on the synthetic world is not expected to do well there);
* the pose net of each run with a checkpoint on every drive of the validation and test
  splits, against the world's GT poses (:func:`pose_on_drives`, the numbers of ``python -m
  monopp.evaluate --pose --sequence DRIVE``, also written to ``RUN/report/pose.json``): the
  depth's scale comes through the pose, and the selection value uses the pose net on the
  validation drive;
* the wall time of the whole demo (``--started-at``) and the training time of each run.

Exit status: 0 = written, 2 = a run's metrics.json or checkpoint is missing or unreadable.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image

from monopp.evaluation.report import (
    ABLATION_COLUMNS,
    ABS_REL_FACTOR,
    RATIO_TOLERANCE,
    MetricClaim,
    ablation_flags,
    check_metric_claim,
    class_rows,
    format_value,
    markdown_table,
    metrics_rows,
    read_metrics,
)

PROG = "demo_report"
KITTI_CAMERA_HEIGHT = 1.65
"""Mounting height of KITTI's cameras above the road (metres)."""
KITTI_COLOUR_RANGE = (3.0, 80.0)
"""Depths (metres) of the brightest and darkest colour of the KITTI frames' disparity maps:
one fixed scale for every frame (``monopp.infer --colour-range``), so that the frames can be
compared and a depth map collapsed to one depth looks flat, not like a scene."""
KITTI_SEQUENCE = "kitti_raw_2011_09_26_image02_seq40/input"
KITTI_CALIB = "kitti_2011_09_26_calib"
VIEW_SIZE = (240, 360)  # height, width of the point-cloud renderings
VIEW_FOCAL = 220.0
VIEW_EYE = (8.0, 10.0)  # metres above the road plane's normal direction, metres behind
VIEW_TARGET = 15.0  # the road point this far ahead is the centre of the view
CLOUD_RANGE = 50.0  # metres; farther points are left out of the clouds
MIN_WIDTH = 384  # small frames are enlarged (nearest neighbour) to at least this width


class ReportError(Exception):
    """A missing or unreadable input (exit status 2)."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Write RUN/report.md (metrics, the metric-scale claim, test frames, "
        "real KITTI frames) for a trained and evaluated MonoPP run.",
    )
    parser.add_argument("--run", required=True, metavar="DIR", help="run folder with metrics.json")
    parser.add_argument("--control", metavar="DIR", help="the control run's folder (metrics.json)")
    parser.add_argument("--checkpoint", metavar="CKPT", help="default RUN/checkpoints/last.pt")
    parser.add_argument("--frames", type=int, default=3, metavar="N", help="test frames shown")
    parser.add_argument("--kitti", metavar="DIR", help="folder with the shared KITTI frames")
    parser.add_argument(
        "--kitti-frames", type=int, default=4, metavar="N", help="KITTI frames to run (spread)"
    )
    parser.add_argument(
        "--started-at", type=float, metavar="UNIX_S", help="when the demo started (date +%%s)"
    )
    parser.add_argument("--ratio-tolerance", type=float, default=RATIO_TOLERANCE)
    parser.add_argument("--abs-rel-factor", type=float, default=ABS_REL_FACTOR)
    return parser


# ----------------------------------------------------------------------------------------------
# Images


def _to_uint8(rgb: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(np.asarray(rgb, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)


def _chw_to_image(tensor: torch.Tensor) -> np.ndarray:
    return _to_uint8(tensor.detach().float().cpu().permute(1, 2, 0).numpy())


def _save(path: Path, rgb: np.ndarray, min_width: int = MIN_WIDTH) -> str:
    factor = max(1, math.ceil(min_width / rgb.shape[1]))
    image = Image.fromarray(rgb)
    if factor > 1:
        image = image.resize((rgb.shape[1] * factor, rgb.shape[0] * factor), Image.NEAREST)
    image.save(path)
    return path.name


def _mask_overlay(image: np.ndarray, mask: torch.Tensor) -> np.ndarray:
    """The image where the mask holds, dimmed to a quarter elsewhere."""
    keep = mask.detach().cpu().bool().numpy()[..., None]
    return np.where(keep, image, (image.astype(np.float64) * 0.25).astype(np.uint8))


def _inverse_depth(depth: torch.Tensor) -> torch.Tensor:
    depth = depth.detach().float().cpu()
    return torch.where(depth > 0, 1.0 / depth.clamp(min=1e-6), torch.full_like(depth, math.nan))


# ----------------------------------------------------------------------------------------------
# Synthetic test frames through the trained model


def load_monopp(path: Path):
    """The whole MonoPP model of a checkpoint (student, pose net, frozen teacher), eval mode."""
    from monopp.method import load_monopp as load
    from monopp.utils.checkpoint import CheckpointError

    try:
        return load(path)
    except CheckpointError as error:
        raise ReportError(str(error)) from None


def _per_image(run: Path) -> dict[str, dict[str, str]]:
    path = run / "per_image.csv"
    if not path.is_file():
        return {}
    with path.open(newline="") as f:
        return {row["name"]: row for row in csv.DictReader(f)}


def _view_pose(normal: np.ndarray, height: float) -> np.ndarray:
    """From above and behind the camera, looking at the road ahead (camera frame)."""
    from monopp.utils.pointcloud import look_at

    down = normal / np.linalg.norm(normal)
    forward = np.array([0.0, 0.0, 1.0]) - down[2] * down
    forward /= np.linalg.norm(forward)
    up_m, back_m = VIEW_EYE
    eye = -up_m * down - back_m * forward
    target = height * down + VIEW_TARGET * forward
    return look_at(eye, target, down)


def _render_cloud(points, colors, pose) -> np.ndarray:
    from monopp.utils.pointcloud import render_points

    h, w = VIEW_SIZE
    K = np.array([[VIEW_FOCAL, 0, (w - 1) / 2], [0, VIEW_FOCAL, (h - 1) / 2], [0, 0, 1.0]])
    image, _ = render_points(points, colors, K, pose, VIEW_SIZE, radius=1, background=(32,) * 3)
    return image


def pick_frames(dataset, count: int) -> list[int]:
    """``count`` indices spread evenly over the items whose files (sources too) all exist."""
    usable = [
        i
        for i in range(len(dataset))
        if all(Path(p).is_file() for _, p in getattr(dataset, "required_files", lambda _: [])(i))
    ]
    if count <= 0 or not usable:
        return []
    count = min(count, len(usable))
    return [usable[int((k + 0.5) * len(usable) / count)] for k in range(count)]


def render_test_frames(
    checkpoint: Path, run: Path, out: Path, count: int
) -> tuple[list[dict[str, Any]], str]:
    """Run the training forward pass on ``count`` test frames and write their figures.

    Returns:
        One record per frame (its name, figure files, per-image metrics) and the stage name.
    """
    from monopp.batch import collate
    from monopp.data.loader import build_dataset
    from monopp.data.splits import split_path
    from monopp.schedule import stage_at
    from monopp.utils.pointcloud import depth_to_points, read_ply, write_ply
    from monopp.utils.visualize import colorize

    model, cfg = load_monopp(checkpoint)
    test_file = split_path(cfg.data.splits_dir, cfg.data.split, "test")
    dataset = build_dataset(cfg.data, test_file, mode="val", load_depth=True)
    indices = pick_frames(dataset, count)
    if not indices:
        return [], ""
    batch = collate([dataset[i] for i in indices])
    stage_name, stage = stage_at(cfg.schedule, cfg.schedule.total_epochs - 1)
    with torch.no_grad():
        output = model(batch, stage)
    per_image = _per_image(run)
    records = []
    for k, name in enumerate(batch.names):
        stem = f"frame{k + 1}"
        image = _chw_to_image(batch.target[k])
        inv = _inverse_depth(output.depth[k, 0])
        gt = gt_inv = None
        if batch.depth_gt is not None:
            gt = batch.depth_gt[k][0].float().cpu()
            gt_inv = _inverse_depth(gt)
        # One colour range for both, the GT's where there is one: a prediction off in scale
        # then shows as too bright or too dark, not as a copy of the GT's picture.
        reference = gt_inv if gt_inv is not None and torch.isfinite(gt_inv).any() else inv
        finite = reference[torch.isfinite(reference)]
        lo, hi = (float(finite.quantile(q)) for q in (0.05, 0.95)) if finite.numel() else (0, 1)
        files = {
            "input": _save(out / f"{stem}_input.png", image),
            "disparity": _save(out / f"{stem}_disparity.png", _chw_to_image(colorize(inv, lo, hi))),
        }
        if gt_inv is not None:
            files["gt_disparity"] = _save(
                out / f"{stem}_gt_disparity.png", _chw_to_image(colorize(gt_inv, lo, hi))
            )
        for key, label in (("flat_mask", "m_flat"), ("static_mask", "m_static")):
            if key in output.maps:
                overlay = _mask_overlay(image, output.maps[key][k, 0])
                files[label] = _save(out / f"{stem}_{label}.png", overlay)
        K = batch.intrinsics.K[k].double().cpu().numpy()
        pose = _view_pose(batch.normal[k].double().cpu().numpy(), float(batch.camera_height[k]))
        cloud = depth_to_points(output.depth[k, 0], K, image, max_range=CLOUD_RANGE)
        ply = write_ply(out / f"{stem}.ply", cloud.points, cloud.colors)
        points, colors = read_ply(ply)
        files["ply"] = ply.name
        files["cloud"] = _save(out / f"{stem}_cloud.png", _render_cloud(points, colors, pose), 0)
        if gt is not None and gt.shape == tuple(output.depth.shape[-2:]):
            gt_cloud = depth_to_points(gt, K, image, max_range=CLOUD_RANGE)
            files["gt_cloud"] = _save(
                out / f"{stem}_gt_cloud.png",
                _render_cloud(gt_cloud.points, gt_cloud.colors, pose),
                0,
            )
        row = per_image.get(name, {})
        records.append(
            {
                "name": name,
                "files": files,
                "abs_rel": row.get("metric_abs_rel"),
                "ratio": row.get("median_ratio"),
            }
        )
    return records, stage_name


# ----------------------------------------------------------------------------------------------
# Real KITTI frames through python -m monopp.infer


def find_kitti(root: Path) -> tuple[Path, Path | None] | None:
    """(frames folder, calib_cam_to_cam.txt or None) under ``root``, or None if absent."""
    from monopp.data.images import IMAGE_EXTENSIONS

    if not root.is_dir():
        return None
    frames = root / KITTI_SEQUENCE
    if not frames.is_dir():
        if not any(p.suffix.lower() in IMAGE_EXTENSIONS for p in root.iterdir()):
            return None
        frames = root
    calib = next(iter(sorted(root.glob(f"{KITTI_CALIB}/**/calib_cam_to_cam.txt"))), None)
    return frames, calib


def _kitti_intrinsics(calib: Path | None, frame: Path) -> list[str]:
    """--fx --fy --cx --cy of P_rect_02 at the frames' size (none without a calib file)."""
    from monopp.data.kitti import read_calib_file

    if calib is None:
        return []
    values = read_calib_file(calib)
    P, S = values.get("P_rect_02"), values.get("S_rect_02")
    if not isinstance(P, np.ndarray) or P.size != 12:
        return []
    P = P.reshape(3, 4)
    width, height = Image.open(frame).size
    sx = width / S[0] if isinstance(S, np.ndarray) and S.size == 2 else 1.0
    sy = height / S[1] if isinstance(S, np.ndarray) and S.size == 2 else 1.0
    fx, fy, cx, cy = P[0, 0] * sx, P[1, 1] * sy, P[0, 2] * sx, P[1, 2] * sy
    return ["--fx", f"{fx:.4f}", "--fy", f"{fy:.4f}", "--cx", f"{cx:.4f}", "--cy", f"{cy:.4f}"]


def run_kitti(
    checkpoint: Path, root: Path, run: Path, out: Path, count: int
) -> dict[str, Any] | None:
    """Run ``monopp.infer`` on ``count`` KITTI frames; None when ``root`` has none."""
    from monopp import infer
    from monopp.data.folder import list_frames

    found = find_kitti(root)
    if found is None:
        return None
    frames, calib = found
    files = list_frames(frames)
    every = max(1, len(files) // max(count, 1))
    target = run / "kitti_infer"
    shutil.rmtree(target, ignore_errors=True)
    argv = ["--checkpoint", str(checkpoint), "--input", str(frames), "--output", str(target)]
    argv += ["--every", str(every), "--camera-height", f"{KITTI_CAMERA_HEIGHT}"]
    argv += ["--colour-range", *(f"{v:g}" for v in KITTI_COLOUR_RANGE)]
    argv += _kitti_intrinsics(calib, files[0])
    command = " ".join(["python -m monopp.infer", *argv])
    print(f"{PROG}: {command}")
    try:
        status = infer.main(argv)
    except SystemExit as exit_:  # argparse
        status = exit_.code
    if status != 0 or not (target / "summary.json").is_file():
        print(f"{PROG}: warning: monopp.infer exited with status {status}", file=sys.stderr)
        return {"command": command, "status": status, "frames": []}
    summary = json.loads((target / "summary.json").read_text())
    records = []
    for frame in summary["frames"][:count]:
        source = Image.open(frame["source"]).convert("RGB")
        thumb = source.resize((source.width // 2, source.height // 2), Image.BILINEAR)
        input_png = f"kitti_{frame['name']}_input.png"
        thumb.save(out / input_png)
        records.append({**frame, "input_png": input_png})
    return {
        "command": command,
        "status": 0,
        "frames": records,
        "summary": summary,
        "calib": str(calib) if calib else None,
    }


# ----------------------------------------------------------------------------------------------
# The report


def _train_seconds(run: Path) -> float | None:
    path = run / "epochs.jsonl"
    if not path.is_file():
        return None
    total = 0.0
    for line in path.read_text().splitlines():
        try:
            total += float(json.loads(line).get("seconds", 0.0))
        except (ValueError, AttributeError):
            continue
    return total


def _minutes(seconds: float | None) -> str:
    return "n/a" if seconds is None else f"{seconds / 60:.1f} min"


def _model_label(run: Path) -> str:
    """The run's name: full MonoPP with every Table 3 component, else what it trained without."""
    from monopp.config import load_config

    try:
        flags = ablation_flags(load_config([run / "config.yaml"]))
    except Exception:  # noqa: BLE001 - no readable config: the plain name
        return "MonoPP"
    off = [name for name in ABLATION_COLUMNS if not flags[name]]
    return "full MonoPP" if not off else f"MonoPP without {', '.join(off)}"


def _flags_text(run: Path) -> str:
    """The Table 3 components a run trained with, from its saved config."""
    from monopp.config import load_config

    path = run / "config.yaml"
    if not path.is_file():
        return f"components unknown ({path} not found)"
    try:
        flags = ablation_flags(load_config([path]))
    except Exception as error:  # noqa: BLE001 - any config problem: say so, go on
        return f"config.yaml unreadable ({error})"
    on = [name for name in ABLATION_COLUMNS if flags[name]]
    off = [name for name in ABLATION_COLUMNS if not flags[name]]
    if not off:
        return f"trained with all of {', '.join(on)}"
    if not on:
        return f"trained without any of {', '.join(off)}"
    return f"trained with {', '.join(on)}; without {', '.join(off)}"


def _claim_rows(models: list[tuple[str, Path, MetricClaim]]) -> str:
    header = ["model", "ratio GT/pred (median)", "ratio std", "metric AbsRel",
              "median-scaled AbsRel", "metric / median AbsRel", "claim"]  # fmt: skip
    rows = []
    for label, run, claim in models:
        factor = claim.abs_rel_ratio
        rows.append(
            [
                f"{label} (`{run}`)",
                format_value(claim.ratio),
                format_value(claim.ratio_std),
                format_value(claim.abs_rel_metric),
                format_value(claim.abs_rel_median),
                "n/a" if factor is None else f"{factor:.2f}",
                f"**{claim.verdict}**",
            ]
        )
    return markdown_table(header, rows)


def _frames_section(records: list[dict[str, Any]], stage: str, requested: int) -> list[str]:
    lines = [
        "## Synthetic test frames",
        "",
        "Frames of the test split (held-out sequences), spread evenly over it. Disparity = "
        "1 / depth, the GT in the same colours (black: sky, no GT). M_flat and M_static come "
        f"from the training forward pass of the trained model in stage '{stage}' "
        "(pixels outside the mask dimmed): M_flat is the road the homography loss uses, "
        "M_static the pixels the teacher's depth explains (moving cars drop out). The point "
        f"clouds (predicted depth as PLY, and the GT, up to {CLOUD_RANGE:g} m) are seen from "
        f"{VIEW_EYE[0]:g} m above and {VIEW_EYE[1]:g} m behind the camera.",
        "",
    ]
    if requested <= 0:
        return [*lines, "None shown (--frames 0).", ""]
    if not records:
        return [*lines, "No test frame has both of its source frames on disk.", ""]
    for k, record in enumerate(records, 1):
        files = record["files"]

        def image(key: str, alt: str, files=files) -> str:
            return f"![{alt}](report/{files[key]})" if key in files else "(not computed)"

        lines += [
            f"### Frame {k}: `{record['name']}`",
            "",
            f"metric AbsRel {format_value(record['abs_rel'])}, ratio GT/pred "
            f"{format_value(record['ratio'])} (from per_image.csv)",
            "",
            markdown_table(
                ["input", "predicted disparity", "GT disparity"],
                [
                    [
                        image("input", "input"),
                        image("disparity", "disparity"),
                        image("gt_disparity", "GT disparity"),
                    ]
                ],
            ),
            "",
            markdown_table(
                ["M_flat", "M_static"],
                [[image("m_flat", "M_flat"), image("m_static", "M_static")]],
            ),
            "",
            markdown_table(
                [
                    f"point cloud of the prediction (`report/{files['ply']}`)",
                    "point cloud of the GT",
                ],
                [[image("cloud", "predicted cloud"), image("gt_cloud", "GT cloud")]],
            ),
            "",
        ]
    return lines


def pose_on_drives(checkpoint: Path, snippet_length: int = 5) -> list[dict[str, Any]]:
    """The pose net of ``checkpoint`` on each drive of its validation and test splits.

    For each drive (in split order) the numbers of :func:`monopp.evaluation.pose.
    evaluate_trajectory` on all its frames, as ``python -m monopp.evaluate --pose`` prints
    them (snippets of ``snippet_length`` frames, or the whole drive if it is shorter),
    plus the split and drive names. A split file that is absent is left out.
    """
    from monopp.data.splits import read_split_lines, split_path
    from monopp.evaluation import pose as pe

    net, cfg = pe.load_pose_model(checkpoint, "cpu")
    rows = []
    for mode in ("val", "test"):
        path = split_path(cfg.data.splits_dir, cfg.data.split, mode)
        if not Path(path).is_file():
            continue
        drives = list(dict.fromkeys(line.text.split()[0] for line in read_split_lines(path)))
        for drive in drives:
            frames, gt = pe.read_pose_sequence(cfg.data.data_path, drive, cfg.data.image_ext)
            pred = pe.predict_relative_poses(net, frames, cfg.data.height, cfg.data.width)
            length = min(snippet_length, len(frames))
            rows.append({"split": mode, "drive": drive,
                         **pe.evaluate_trajectory(gt, pred, length)})  # fmt: skip
    return rows


def _pose_section(poses: list[tuple[str, list[dict[str, Any]]]]) -> list[str]:
    lines = ["## The pose net on the unseen drives", ""]
    if not poses:
        return [*lines, "No run with a checkpoint.", ""]
    lines += [
        "The depth's metres come through the pose (L_homo sets its length, L_mono ties the "
        "depth to it), so the pose net is scored too: each validation and test drive's "
        "whole trajectory chained from the pose net's frame-to-frame poses against the GT "
        "(scale GT/pred is the least-squares factor of the whole trajectory; ATE over "
        "5-frame snippets, or the drive if shorter: `python -m monopp.evaluate --pose`).",
        "",
        "| model | split | drive | frames | GT path (m) | scale GT/pred | ATE unaligned (m) "
        "| ATE per-snippet scale (m) | end-point error |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for label, rows in poses:
        for r in rows:
            t = r["trajectory"]
            lines.append(
                f"| {label} | {r['split']} | `{r['drive']}` | {r['num_frames']} | "
                f"{t['path_length']:.1f} | {t['scale']:.3f} | {r['ate_unaligned']['mean']:.4f} "
                f"| {r['ate_aligned']['mean']:.4f} | {t['final_error']:.2f} m |"
            )
    return [*lines, ""]


def _kitti_section(kitti: dict[str, Any] | None, root: str | None) -> list[str]:
    lines = ["## Real KITTI frames", ""]
    if root is None:
        return [*lines, "Not run (no --kitti folder given).", ""]
    if kitti is None:
        return [*lines, f"Skipped: no KITTI frames under `{root}`.", ""]
    lines += [
        "A model trained only on the synthetic world is not expected to do well on real "
        "frames; this shows what it does. The camera height estimated from the predicted "
        "road (median N.X over the flat-area mask) should be KITTI's "
        f"{KITTI_CAMERA_HEIGHT:g} m for a metric model that generalises.",
        "",
        f"    {kitti['command']}",
        "",
    ]
    if kitti["status"] != 0:
        return [*lines, f"monopp.infer failed (exit status {kitti['status']}).", ""]
    summary = kitti["summary"]
    intrinsics = summary.get("intrinsics", {}).get("source", "?")
    if kitti.get("calib"):
        intrinsics = f"P_rect_02 of `{kitti['calib']}`, passed as {intrinsics}"
    near, far = KITTI_COLOUR_RANGE
    lines += [
        f"Intrinsics: {intrinsics}.",
        "",
        f"Depth maps: 1 / depth on one fixed colour scale for every frame, {near:g} m "
        f"(brightest) to {far:g} m (darkest), clipped; the median depth column gives the scale.",
        "",
    ]
    rows = []
    for frame in kitti["frames"]:
        depth = np.load(Path(summary["output"]) / f"{frame['name']}_depth.npy")
        valid = depth[np.isfinite(depth) & (depth > 0)]
        rows.append(
            [
                f"`{frame['name']}`",
                f"![input](report/{frame['input_png']})",
                f"![depth](kitti_infer/{frame['name']}_disp.png)",
                f"[mm PNG](kitti_infer/{frame['name']}_depth.png)",
                format_value(float(np.median(valid)) if valid.size else None, 1),
                format_value(frame["camera_height"]),
                format_value(frame["height_ratio"]),
            ]
        )
    lines.append(
        markdown_table(
            [
                "frame",
                "input",
                "predicted depth (as disparity)",
                "depth file",
                "median depth (m)",
                "estimated camera height (m)",
                f"ratio to {KITTI_CAMERA_HEIGHT:g} m",
            ],
            rows,
        )
    )
    stats = summary["camera_height"]
    if stats.get("frames_with_estimate"):
        lines += [
            "",
            f"Estimated camera height over {stats['frames_with_estimate']}/"
            f"{summary['num_frames']} frames: mean {format_value(stats['mean'])} m, median "
            f"{format_value(stats['median'])} m (ratio to {stats['configured']:g} m: "
            f"{format_value(stats['ratio_min'])} to {format_value(stats['ratio_max'])}).",
        ]
    else:
        lines += ["", "No frame has a flat road area in its prediction: no height estimate."]
    return [*lines, ""]


def write_report(args, run: Path, checkpoint: Path) -> Path:
    summary = _read(run)
    control = _read(Path(args.control)) if args.control else None
    out = run / "report"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    print(f"{PROG}: test frames through the model ({checkpoint})")
    from monopp.data.images import DataError

    try:
        records, stage = render_test_frames(checkpoint, run, out, args.frames)
    except (DataError, OSError, ValueError) as error:  # SplitError is a ValueError
        raise ReportError(f"the test frames of {checkpoint}'s dataset: {error}") from None
    kitti = None
    if args.kitti:
        kitti = run_kitti(checkpoint, Path(args.kitti), run, out, args.kitti_frames)

    tol, factor = args.ratio_tolerance, args.abs_rel_factor
    models = [(_model_label(run), run, check_metric_claim(summary, tol, factor))]
    if control is not None:
        models.append(("control", Path(args.control), check_metric_claim(control, tol, factor)))
    full = models[0][2]
    lines = [
        "# MonoPP demo: metric depth from one camera and its height",
        "",
        f"Run `{run}` (checkpoint `{checkpoint}`), evaluated on the {summary.get('split')} "
        f"test split: {summary.get('num_images')} images, depth compared with the exact GT.",
        "",
        "## The claim",
        "",
        "MonoPP learns depth in metres from video and the camera's mounting height alone: "
        'no scaling at test time. The demo\'s criterion for "metric": the median over test '
        f"images of median(GT) / median(prediction) lies within 1 +- {tol:g}, and the AbsRel "
        f"without any scaling is at most {factor:g} x the AbsRel after per-image median "
        "scaling (so each image's scale is right, not only the average).",
        "",
    ]
    if control is not None:
        lines += [
            f"The control `{args.control}` is the same training with fewer components "
            f"({_flags_text(Path(args.control))}); without the planar-parallax teacher and "
            "L_homo (configs/ablations/no_teacher.yaml) nothing ties its scale to metres.",
            "",
        ]
    lines += [_claim_rows(models), ""]
    for label, _, claim in models:
        lines.append(f"- {label}: {claim.explain()}")
    verdict = "met" if full.passed else "NOT met"
    lines += ["", f"**The claim is {verdict}** for {models[0][0]} (`{run}`)."]
    if control is not None:
        ctl = models[1][2]
        lines.append(
            "The control fails it, as expected without a source of scale."
            if not ctl.passed
            else "The control passes it too: on this run the scale does not come from the "
            "teacher and L_homo alone (e.g. from where the depth and pose networks start)."
        )
    lines += ["", "## Depth metrics", ""]
    for label, path, _ in models:
        evaluated = summary if path == run else control
        lines += [
            f"### {label} (`{path}`)",
            "",
            f"Components: {_flags_text(path)}. Training took {_minutes(_train_seconds(path))}.",
            "",
            metrics_rows(evaluated),
            "",
        ]
    by_class = class_rows(
        [(label, summary if path == run else control) for label, path, _ in models]
    )
    if by_class is not None:
        lines += [
            "### Where the error lies (median-scaled, per label class)",
            "",
            "Each image's pixels of a class under that image's median-scaling factor, averaged "
            "over the test images that show the class (`classes` in `metrics.json`).",
            "",
            by_class,
            "",
        ]
    lines += _frames_section(records, stage, args.frames)
    poses = []
    for label, path, _ in models:
        ckpt = checkpoint if path == run else path / "checkpoints" / "last.pt"
        if ckpt.is_file():
            print(f"{PROG}: the pose net of {ckpt} on the validation and test drives")
            try:  # CheckpointError and SplitError are ValueErrors
                poses.append((label, pose_on_drives(ckpt)))
            except (DataError, OSError, ValueError) as error:
                raise ReportError(f"the pose of {ckpt} on its drives: {error}") from None
    (out / "pose.json").write_text(
        json.dumps({label: rows for label, rows in poses}, indent=2) + "\n"
    )
    lines += _pose_section(poses)
    lines += _kitti_section(kitti, args.kitti)
    lines += ["## Time", ""]
    for label, path, _ in models:
        lines.append(f"- training of the {label}: {_minutes(_train_seconds(path))}")
    if args.started_at is not None:
        total = time.time() - args.started_at
        lines.append(f"- the whole demo (from --started-at) until this report: {_minutes(total)}")
        print(f"{PROG}: total wall time {total / 60:.1f} min")
    report = run / "report.md"
    report.write_text("\n".join(lines) + "\n")
    for label, _, claim in models:
        print(f"{PROG}: {label}: {claim.explain()}")
    return report


def _read(run: Path) -> dict[str, Any]:
    try:
        return read_metrics(run)
    except (FileNotFoundError, ValueError) as error:
        raise ReportError(
            f"{error}; evaluate first: python -m monopp.evaluate --checkpoint "
            f"{run}/checkpoints/last.pt --split synthetic --data-path DATA --scaling both "
            f"--output {run}"
        ) from None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run = Path(args.run)
    checkpoint = Path(args.checkpoint) if args.checkpoint else run / "checkpoints" / "last.pt"
    try:
        if not checkpoint.is_file():
            raise ReportError(f"checkpoint {checkpoint} not found")
        report = write_report(args, run, checkpoint)
    except ReportError as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    print(f"{PROG}: wrote {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
