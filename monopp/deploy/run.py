"""Metric depth for images, folders of frames and videos: the run behind ``monopp.infer``.

Pipeline per frame: the RGB frame (any size) is resized to the model's training size with the
training resize (PIL LANCZOS, :func:`monopp.data.transforms.resize`), the student predicts
depth in metres there, and the depth is upsampled back to the frame's own size (bilinear,
pixel centres aligned). The intrinsics of the frame's own size describe the PLY; the same
camera scaled to the training size (:meth:`Intrinsics.scaled`) is used for the camera-height
check, which runs on the prediction at the training size:

    estimated height = median of N . X over the flat-road mask (:func:`flat_area_mask`)

of the predicted depth. A well-trained metric model gives estimated / configured close to 1;
a camera very unlike the training one (focal length, mounting height) shows up here first.
Each frame's depth range (5th / 50th / 95th percentile of the written depth map) is recorded
too: a model collapsed to one depth shows a narrow range whatever its colour map looks like.

The files written per frame are those of :mod:`monopp.deploy.outputs`; the camera is
:mod:`monopp.deploy.camera`'s.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from torch import Tensor
from tqdm import tqdm

from monopp.data.transforms import resize, to_tensor
from monopp.deploy.camera import CameraSetup
from monopp.deploy.frames import Frame, FrameSource
from monopp.deploy.model import DepthModel
from monopp.deploy.outputs import (
    DEFAULT_COLOUR_RANGE,
    PlyOptions,
    describe_colour_range,
    staged_output,
    write_frame_outputs,
)
from monopp.geometry import camera_height_from_depth, flat_area_mask, road_normal

__all__ = [
    "DEPTH_PERCENTILES",
    "depth_percentiles",
    "estimate_camera_height",
    "format_summary",
    "height_statistics",
    "predict_batch",
    "run_inference",
]

DEPTH_PERCENTILES = (5, 50, 95)
"""The percentiles of each frame's depth that the summary reports."""


def predict_batch(
    model: DepthModel, images: Sequence[Image.Image]
) -> tuple[list[np.ndarray], Tensor]:
    """Metric depth for a batch of frames of any sizes.

    Args:
        model: The student (eval mode) on its device.
        images: RGB frames (sizes may differ).

    Returns:
        The depth of each frame at its own size ([H,W] float32 metres, bilinear upsampling
        from the training size) and the raw prediction [B,1,h,w] at the training size
        (float32, on the CPU).
    """
    device = next(model.parameters()).device
    batch = torch.stack([to_tensor(resize(img, model.height, model.width)) for img in images])
    with torch.inference_mode():
        depth = model(batch.to(device)).float()
        out = []
        for k, img in enumerate(images):
            width, height = img.size
            d = depth[k : k + 1]
            if (height, width) != tuple(d.shape[-2:]):
                d = F.interpolate(d, size=(height, width), mode="bilinear", align_corners=False)
            out.append(d[0, 0].cpu().numpy().astype(np.float32))
    return out, depth.cpu()


def estimate_camera_height(
    depth: Tensor, K: Tensor, normal: Tensor, camera_height: float
) -> np.ndarray:
    """Camera height implied by each depth map: median N . X over its flat-road mask.

    Args:
        depth: [B,1,H,W] depth in metres (<= 0 = unknown).
        K: [B,3,3] intrinsics of the ``H`` x ``W`` depth maps.
        normal: [B,3] or [3] road normal (camera towards road).
        camera_height: the configured height, which the flat-area mask's gamma test uses.

    Returns:
        [B] float64 heights in metres, NaN where the mask holds no pixel.
    """
    depth = depth.detach().cpu()
    K = torch.as_tensor(K).to(depth.dtype).reshape(-1, 3, 3).expand(depth.shape[0], 3, 3)
    normal = torch.as_tensor(normal).to(depth.dtype).reshape(-1, 3).expand(depth.shape[0], 3)
    mask = flat_area_mask(depth, K, normal, float(camera_height))
    return camera_height_from_depth(depth, K, normal, mask).double().numpy()


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def height_statistics(estimates: Sequence[float], configured: float) -> dict[str, Any]:
    """Mean / median estimated camera height and min / max ratio to the configured one.

    Args:
        estimates: Per-frame estimates in metres (NaN = no estimate).
        configured: The configured camera height in metres.

    Returns:
        {"configured", "frames_with_estimate", "mean", "median", "ratio_min",
        "ratio_max"}; the statistics are None when no frame has an estimate.
    """
    values = np.asarray([e for e in estimates if math.isfinite(e)], dtype=np.float64)
    stats: dict[str, Any] = {"configured": float(configured), "frames_with_estimate": len(values)}
    if len(values):
        ratio = values / configured
        stats.update(
            mean=float(values.mean()),
            median=float(np.median(values)),
            ratio_min=float(ratio.min()),
            ratio_max=float(ratio.max()),
        )
    else:
        stats.update(mean=None, median=None, ratio_min=None, ratio_max=None)
    return stats


def depth_percentiles(depth: np.ndarray) -> dict[str, float] | None:
    """The 5th / 50th / 95th percentile of a depth map's valid pixels (metres).

    Args:
        depth: Depth in metres (<= 0 or not finite = invalid).

    Returns:
        {"p5", "p50", "p95"} (:func:`numpy.percentile`, linear, in float64), or None when
        no pixel is valid.
    """
    depth = np.asarray(depth, dtype=np.float64)
    valid = depth[np.isfinite(depth) & (depth > 0)]
    if not valid.size:
        return None
    values = np.percentile(valid, DEPTH_PERCENTILES)
    return {f"p{q}": float(v) for q, v in zip(DEPTH_PERCENTILES, values, strict=True)}


def _batches(frames: FrameSource, size: int) -> Iterator[list[Frame]]:
    batch: list[Frame] = []
    for frame in frames:
        batch.append(frame)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


def run_inference(
    model: DepthModel,
    frames: FrameSource,
    camera: CameraSetup,
    output: str | Path,
    camera_height: float,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
    ply: PlyOptions | None = None,
    batch_size: int = 4,
    progress: bool = True,
    info: dict[str, Any] | None = None,
    colour_range: tuple[float, float] | None = DEFAULT_COLOUR_RANGE,
) -> dict[str, Any]:
    """Predict and write every frame, then ``summary.json``; all or nothing.

    Args:
        model: The student (eval mode) on its device.
        frames: The input frames.
        camera: Intrinsics of the input frames.
        output: Output folder (created if needed).
        camera_height: Configured camera height in metres (the check's reference).
        pitch_deg: Camera pitch in degrees (positive = looking down), for the road normal.
        roll_deg: Camera roll in degrees.
        ply: Write point clouds with these options; None = none.
        batch_size: Frames per forward pass.
        progress: Show a progress bar over frames.
        info: Extra entries for ``summary.json`` (checkpoint, settings).
        colour_range: (nearest, farthest) metres of the disparity PNGs' fixed colour scale;
            None = normalised per frame (:func:`monopp.deploy.outputs.disparity_rgb`).

    Returns:
        The summary (what ``summary.json`` holds).

    Raises:
        DataError: A frame cannot be read, or is not of the camera's aspect ratio
            (:meth:`CameraSetup.check_size`); nothing is left in ``output`` then.
    """
    output = Path(output)
    normal = road_normal(math.radians(pitch_deg), math.radians(roll_deg), dtype=torch.float64)
    records: list[dict[str, Any]] = []
    with staged_output(output) as stage:
        bar = tqdm(total=frames.total, desc="depth", unit="frame", disable=not progress)
        try:
            for batch in _batches(frames, batch_size):
                depths, raw = predict_batch(model, [f.image for f in batch])
                K_in = [camera.intrinsics(*f.image.size, f"frame {f.source}") for f in batch]
                K_model = torch.cat([k.scaled(model.height, model.width).K for k in K_in])
                heights = estimate_camera_height(raw, K_model, normal, camera_height)
                for frame, depth, K, h in zip(batch, depths, K_in, heights, strict=True):
                    files = write_frame_outputs(
                        stage, frame.name, frame.image, depth, K.K[0], ply, colour_range
                    )
                    records.append(
                        {
                            "name": frame.name,
                            "source": frame.source,
                            "width": frame.image.size[0],
                            "height": frame.image.size[1],
                            "K": K.K[0].tolist(),
                            "files": files,
                            "camera_height": _finite_or_none(h),
                            "height_ratio": _finite_or_none(h / camera_height),
                            "depth_percentiles": depth_percentiles(depth),
                        }
                    )
                bar.update(len(batch))
        finally:
            bar.close()
        summary = {
            **(info or {}),
            "input": str(frames.path),
            "input_kind": frames.kind,
            "output": str(output),
            "model_size": {"height": model.height, "width": model.width},
            "intrinsics": {"source": camera.source, "fallback": camera.fallback},
            "colour_range": "per-frame" if colour_range is None else list(colour_range),
            "pitch_deg": float(pitch_deg),
            "roll_deg": float(roll_deg),
            "num_frames": len(records),
            "files": [name for r in records for name in r["files"]],
            "camera_height": {
                **height_statistics(
                    [
                        math.nan if r["camera_height"] is None else r["camera_height"]
                        for r in records
                    ],
                    camera_height,
                ),
                "per_frame": [r["camera_height"] for r in records],
            },
            "frames": records,
        }
        (stage / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _format_depth(p: dict[str, float] | None) -> str:
    if p is None:
        return "no valid depth"
    return " / ".join(f"{p[f'p{q}']:.2f}" for q in DEPTH_PERCENTILES) + " m"


def _intrinsics_lines(summary: dict[str, Any], max_sizes: int = 3) -> list[str]:
    """Which K was used, where it came from, and its values at each frame size."""
    lines = [f"intrinsics: {summary['intrinsics']['source']}"]
    sizes: dict[tuple[int, int], list] = {}
    for record in summary["frames"]:
        sizes.setdefault((record["width"], record["height"]), record["K"])
    for (width, height), K in list(sizes.items())[:max_sizes]:
        lines.append(
            f"  K at {width}x{height}: fx {K[0][0]:.2f}, fy {K[1][1]:.2f}, cx {K[0][2]:.2f}, "
            f"cy {K[1][2]:.2f} px"
        )
    if len(sizes) > max_sizes:
        lines.append(f"  ... and {len(sizes) - max_sizes} more frame sizes (summary.json)")
    return lines


def format_summary(summary: dict[str, Any], max_frames: int = 10) -> list[str]:
    """Human-readable lines for the end of a run.

    The intrinsics used (their source and K at each frame size), the configured and the
    road-implied camera height, and per frame (up to ``max_frames`` frames; else their range)
    the road-implied camera height and the depth's 5th / 50th / 95th percentile in metres,
    then how the disparity PNGs are coloured.

    Args:
        summary: What :func:`run_inference` returned.
        max_frames: List the frames one by one when there are at most this many.

    Returns:
        The lines.
    """
    out = Path(summary["output"])
    hs = summary["camera_height"]
    n = summary["num_frames"]
    kinds = "depth .npy/.png, disparity .png" + (
        ", .ply" if any(f.endswith(".ply") for f in summary["files"]) else ""
    )
    source = summary.get("camera_height_source", "")
    lines = [
        f"wrote {n} frame{'s' * (n != 1)} to {out} ({kinds}) and {out / 'summary.json'}",
        *_intrinsics_lines(summary),
        f"camera height: configured {hs['configured']:.3f} m" + (f" ({source})" if source else ""),
    ]
    if hs["frames_with_estimate"]:
        lines += [
            f"  estimated from the predicted road (median N.X over the flat-area mask) in "
            f"{hs['frames_with_estimate']}/{n} frames: mean {hs['mean']:.3f} m, "
            f"median {hs['median']:.3f} m",
            f"  ratio estimated/configured: min {hs['ratio_min']:.3f}, max {hs['ratio_max']:.3f}",
        ]
    else:
        lines.append("  no frame has a flat road area in its prediction: no estimate")
    frames = summary["frames"]
    if n <= max_frames:
        lines.append(
            "per frame: camera height from the predicted road (ratio to configured); "
            "depth 5th / 50th / 95th percentile"
        )
        for record in frames:
            h = record["camera_height"]
            text = "no road" if h is None else f"{h:.3f} m (ratio {record['height_ratio']:.3f})"
            depth = _format_depth(record.get("depth_percentiles"))
            lines.append(f"  {record['name']}: {text}; depth {depth}")
    else:
        ranges = []
        for q in DEPTH_PERCENTILES:
            values = [r["depth_percentiles"][f"p{q}"] for r in frames if r.get("depth_percentiles")]
            if values:
                ranges.append(f"p{q} {min(values):.2f}-{max(values):.2f} m")
        if ranges:
            lines.append(
                f"depth percentiles, lowest-highest over the {n} frames: {', '.join(ranges)} "
                "(each frame's in summary.json)"
            )
    colour = summary.get("colour_range")
    if colour is not None:
        lines.append(describe_colour_range(None if colour == "per-frame" else tuple(colour)))
    return lines
