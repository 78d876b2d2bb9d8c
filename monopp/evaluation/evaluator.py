"""Depth evaluation of a checkpoint (or saved disparities) on a test split, PROTOCOL.md D and E.6.

The pipeline, per test image in split order:

1. Prediction at the network size: the student's depth D (metres), kept as the disparity
   1 / D (the "scaled disparity" of the protocol, 1/100 .. 1/0.1). With post-processing the
   image and its mirror go through the network together and the two disparities are blended
   with the ramp weights of PROTOCOL D.2 (:func:`post_process_disparity`). External
   predictions (``--ext-disp``) are read as such disparities, ``depth = 1 / disp``.
2. The disparity is resized bilinearly (OpenCV INTER_LINEAR) to the GT size and inverted.
3. The scored pixels (:func:`evaluation_mask`):

   * ``eigen``: 1e-3 < gt < 80 inside the Garg crop;
   * ``eigen_benchmark``: gt > 0 only (no crop, no upper bound; the reference code);
   * ``cityscapes``: 1e-3 < gt < 80 inside rows 256:768, columns 192:1856 of the top-3/4 GT;
   * ``synthetic``: 1e-3 < gt < 80 over the whole image (dense exact GT, no crop).

4. Rows (``scaling``): ``metric`` = the prediction as it is (MonoPP's claim: factor 1);
   ``median`` = times median(gt) / median(pred) of the image, before the clamp; and
   ``camera_height`` = times the per-image scale recovered from the road and the known camera
   height (:mod:`monopp.evaluation.scale_recovery`), the baseline for scale-less models.
   The prediction is clamped to [1e-3, 80] and the seven metrics computed per image
   (:func:`monopp.evaluation.metrics.compute_depth_metrics`).
5. Means over images; for ``median`` also the ratio statistics ``ratio_median`` =
   median(ratios) and ``ratio_std`` = std(ratios / ratio_median) (population std). Errors are
   also binned by GT distance, [0, 10), [10, 20), [20, 40), [40, 80) m: the metrics of each
   image's pixels in the bin, averaged over the images that have pixels there (GT beyond 80 m,
   possible only on eigen_benchmark, is in no bin).

Scale-less external predictions should be scored with ``median`` or ``camera_height`` scaling;
their ``metric`` row is meaningless.
"""

from __future__ import annotations

import csv
import json
import math
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import Tensor, nn

from monopp.data.images import DataError
from monopp.evaluation.crops import cityscapes_crop, garg_crop
from monopp.evaluation.metrics import METRIC_NAMES, compute_depth_metrics
from monopp.evaluation.scale_recovery import recover_scale

__all__ = [
    "DISTANCE_BINS",
    "ImageResult",
    "MAX_DEPTH",
    "MIN_DEPTH",
    "Prediction",
    "ROWS",
    "SCALINGS",
    "SPLITS",
    "ScaleSettings",
    "bin_label",
    "build_eval_dataset",
    "evaluation_mask",
    "format_table",
    "load_ext_disp",
    "post_process_disparity",
    "post_process_weights",
    "predict_disparity",
    "predictions_from_model",
    "resize_disparity",
    "rows_for_scaling",
    "score_image",
    "score_predictions",
    "summarize",
    "write_results",
]

SPLITS = ("eigen", "eigen_benchmark", "cityscapes", "synthetic")
SCALINGS = ("metric", "median", "both", "camera-height")
ROWS = ("metric", "median", "camera_height")
MIN_DEPTH = 1e-3
MAX_DEPTH = 80.0
DISTANCE_BINS = ((0.0, 10.0), (10.0, 20.0), (20.0, 40.0), (40.0, 80.0))


def bin_label(low: float, high: float) -> str:
    """The name of a distance bin, e.g. ``"0-10"``."""
    return f"{low:g}-{high:g}"


def rows_for_scaling(scaling: str) -> tuple[str, ...]:
    """The result rows a ``--scaling`` choice produces.

    Args:
        scaling: "metric", "median", "both" or "camera-height".

    Returns:
        ("metric",), ("median",), ("metric", "median") or ("metric", "median",
        "camera_height") (camera-height adds its row to both others).
    """
    table = {
        "metric": ("metric",),
        "median": ("median",),
        "both": ("metric", "median"),
        "camera-height": ("metric", "median", "camera_height"),
    }
    if scaling not in table:
        raise ValueError(f"scaling must be one of {SCALINGS}, got {scaling!r}")
    return table[scaling]


# ----------------------------------------------------------------------------------------
# Masks, post-processing, resizing


def evaluation_mask(split: str, gt: np.ndarray) -> np.ndarray:
    """The scored pixels of one GT map (module docs, step 3).

    Args:
        split: One of :data:`SPLITS`.
        gt: [H, W] GT depth in metres (0 = invalid); Cityscapes: the top-3/4 map.

    Returns:
        [H, W] bool.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    gt = np.asarray(gt)
    if gt.ndim != 2:
        raise ValueError(f"gt must be a 2-D depth map, got shape {gt.shape}")
    with np.errstate(invalid="ignore"):
        if split == "eigen_benchmark":
            return np.isfinite(gt) & (gt > 0)
        mask = np.isfinite(gt) & (gt > MIN_DEPTH) & (gt < MAX_DEPTH)
    if split == "eigen":
        mask &= garg_crop(*gt.shape)
    elif split == "cityscapes":
        mask &= cityscapes_crop(*gt.shape)
    return mask


def post_process_weights(width: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-column weights of the post-processing blend (PROTOCOL D.2).

    With l = linspace(0, 1, W) and m_L = 1 - clip(20 (l - 0.05), 0, 1), m_R = mirror(m_L):
    out = m_R d_orig + m_L d_flipback + (1 - m_L - m_R) (d_orig + d_flipback) / 2, i.e. the
    left 5 % of the columns come from the flipped pass only, the right 5 % from the original
    pass only, the middle is the mean, with linear ramps between.

    Args:
        width: Image width W.

    Returns:
        (weight of the original pass [W], weight of the flipped-back pass [W]), float64;
        they sum to 1 in every column.
    """
    if width < 1:
        raise ValueError(f"width must be positive, got {width}")
    ramp = np.linspace(0.0, 1.0, int(width))
    m_left = 1.0 - np.clip(20.0 * (ramp - 0.05), 0.0, 1.0)
    m_right = m_left[::-1]
    mean = 1.0 - m_left - m_right
    return m_right + 0.5 * mean, m_left + 0.5 * mean


def post_process_disparity(disp: Any, disp_flipped_back: Any) -> Any:
    """Blend the disparity of an image with that of its mirror, mirrored back (PROTOCOL D.2).

    Args:
        disp: [..., W] disparity of the original image (numpy array or tensor).
        disp_flipped_back: [..., W] disparity of the mirrored image, mirrored back.

    Returns:
        The blend, of the input's type, shape and dtype.
    """
    w_orig, w_flip = post_process_weights(disp.shape[-1])
    if isinstance(disp, Tensor):
        w_orig = torch.as_tensor(w_orig, dtype=disp.dtype, device=disp.device)
        w_flip = torch.as_tensor(w_flip, dtype=disp.dtype, device=disp.device)
        return w_orig * disp + w_flip * disp_flipped_back
    disp = np.asarray(disp)
    out = w_orig * disp + w_flip * np.asarray(disp_flipped_back)
    return out.astype(disp.dtype, copy=False)


@torch.no_grad()
def predict_disparity(model: nn.Module, images: Tensor, post_process: bool = False) -> Tensor:
    """The protocol's disparity 1 / depth [B,H,W] of a batch of images.

    Args:
        model: Maps [B,3,H,W] RGB in [0, 1] to depth [B,1,H,W] in metres
            (:class:`monopp.inference.DepthModel`).
        images: [B,3,H,W] in [0, 1].
        post_process: Blend with the mirrored pass (:func:`post_process_disparity`).

    Returns:
        [B,H,W] disparity (1 / metres) at the input size.
    """
    if not post_process:
        return 1.0 / model(images)[:, 0]
    both = 1.0 / model(torch.cat([images, images.flip(-1)]))[:, 0]
    batch = images.shape[0]
    return post_process_disparity(both[:batch], both[batch:].flip(-1))


def resize_disparity(disp: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear (OpenCV INTER_LINEAR) resize of a [h, w] disparity to ``shape`` = (H, W)."""
    disp = np.ascontiguousarray(disp, dtype=np.float32)
    height, width = int(shape[0]), int(shape[1])
    if disp.shape == (height, width):
        return disp
    return cv2.resize(disp, (width, height), interpolation=cv2.INTER_LINEAR)


# ----------------------------------------------------------------------------------------
# Scoring


@dataclass
class ScaleSettings:
    """Scale recovery settings of the ``camera_height`` row.

    Attributes:
        method: "median" (appendix method 2) or "ransac" (method 1).
        max_angle_deg: Flat mask: largest angle between a surface normal and the road normal.
        max_gamma: Flat mask: largest |gamma|.
        normal_offset: Flat mask: neighbour offset of the surface normals.
        trapezoid: Flat mask: the road region (normalised corners).
        camera_height: Known camera height in metres; None = each sample's own.
    """

    method: str = "median"
    max_angle_deg: float = 3.0
    max_gamma: float = 0.05
    normal_offset: int = 1
    trapezoid: tuple[float, ...] = (0.55, 0.35, 0.65, 1.0, 0.0, 1.0)
    camera_height: float | None = None


@dataclass
class Prediction:
    """One test image's prediction with what scoring needs.

    Attributes:
        index: Position in the split.
        name: Identifier (the split line).
        disparity: [h, w] disparity (1 / depth) at the prediction size.
        gt: [H, W] GT depth in metres (0 = invalid).
        scale: Camera-height scale of this prediction (None = not computed).
        estimated_height: Camera height implied by the unscaled prediction.
        known_height: The camera height it was scaled to.
        fallback: The road trapezoid replaced an empty flat mask.
    """

    index: int
    name: str
    disparity: np.ndarray
    gt: np.ndarray
    scale: float | None = None
    estimated_height: float | None = None
    known_height: float | None = None
    fallback: bool = False


@dataclass
class ImageResult:
    """The scores of one image.

    Attributes:
        index: Position in the split.
        name: Identifier.
        num_pixels: Scored pixels.
        metrics: {row: {metric: value}}.
        bins: {row: {bin label: {metric: value} or None (no pixel in the bin)}}.
        bin_pixels: {bin label: scored pixels in the bin}.
        ratio: Median-scaling ratio median(gt) / median(pred) (None without the median row).
        scale: Camera-height scale (None without that row; NaN when no estimate existed).
        estimated_height: Camera height implied by the unscaled prediction.
        known_height: The camera height used.
        fallback: The flat mask was too small and the road trapezoid was used.
    """

    index: int
    name: str
    num_pixels: int
    metrics: dict[str, dict[str, float]] = field(default_factory=dict)
    bins: dict[str, dict[str, dict[str, float] | None]] = field(default_factory=dict)
    bin_pixels: dict[str, int] = field(default_factory=dict)
    ratio: float | None = None
    scale: float | None = None
    estimated_height: float | None = None
    known_height: float | None = None
    fallback: bool = False


def score_image(
    prediction: Prediction, split: str, rows: Sequence[str] = ("metric", "median")
) -> ImageResult | None:
    """Score one prediction (module docs, steps 2-4).

    Args:
        prediction: The prediction and its GT.
        split: One of :data:`SPLITS` (selects the mask).
        rows: Rows to compute, a subset of :data:`ROWS`.

    Returns:
        The result, or None when the image has no scored pixel.
    """
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        raise ValueError(f"unknown rows {unknown}; expected a subset of {ROWS}")
    gt = np.asarray(prediction.gt, dtype=np.float32)
    disp = resize_disparity(prediction.disparity, gt.shape)
    mask = evaluation_mask(split, gt)
    if not mask.any():
        return None
    with np.errstate(divide="ignore"):
        pred = 1.0 / disp[mask].astype(np.float64)
    pred = np.where(np.isfinite(pred) & (pred > 0), pred, MAX_DEPTH)  # disparity <= 0: far
    g = gt[mask].astype(np.float64)
    result = ImageResult(prediction.index, prediction.name, int(mask.sum()))
    factors: dict[str, float] = {}
    for row in rows:
        if row == "metric":
            factors[row] = 1.0
        elif row == "median":
            result.ratio = float(np.median(g) / np.median(pred))
            factors[row] = result.ratio
        else:
            scale = prediction.scale
            result.scale = float("nan") if scale is None else float(scale)
            result.estimated_height = prediction.estimated_height
            result.known_height = prediction.known_height
            result.fallback = prediction.fallback
            factors[row] = result.scale if math.isfinite(result.scale) else 1.0
    in_bin = {bin_label(lo, hi): (g >= lo) & (g < hi) for lo, hi in DISTANCE_BINS}
    result.bin_pixels = {label: int(b.sum()) for label, b in in_bin.items()}
    for row, factor in factors.items():
        scaled = pred * factor
        kwargs = dict(median_scaling=False, min_depth=MIN_DEPTH, max_depth=MAX_DEPTH)
        result.metrics[row] = compute_depth_metrics(g, scaled, **kwargs)
        result.bins[row] = {
            label: compute_depth_metrics(g[b], scaled[b], **kwargs) if b.any() else None
            for label, b in in_bin.items()
        }
    return result


def predictions_from_model(
    model: nn.Module,
    dataset: Any,
    ground_truth: Callable[[int, Any], np.ndarray],
    post_process: bool = False,
    batch_size: int = 16,
    num_workers: int = 0,
    device: str | torch.device = "cpu",
    scale: ScaleSettings | None = None,
    ext_disp: np.ndarray | None = None,
) -> Iterator[Prediction]:
    """Predictions for every item of an evaluation dataset, in order.

    Args:
        model: The depth model (ignored when ``ext_disp`` is given; may then be None).
        dataset: Map-style dataset of :class:`monopp.batch.Sample` (target at the prediction
            size, K, normal, camera height).
        ground_truth: ``ground_truth(index, sample)`` -> [H, W] GT depth.
        post_process: Blend with the mirrored pass.
        batch_size: Images per forward pass.
        num_workers: DataLoader worker processes.
        device: Where the model runs.
        scale: Also recover the camera-height scale of each prediction (None = no).
        ext_disp: [N, h, w] external disparities to use instead of the model; the dataset
            must deliver samples at (h, w) when ``scale`` is on (K must match).

    Yields:
        One :class:`Prediction` per item.
    """
    from torch.utils.data import DataLoader

    loader = DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=False,
        num_workers=num_workers,
        collate_fn=_as_list,
    )
    index = 0
    for samples in loader:
        if ext_disp is None:
            images = torch.stack([s.target for s in samples]).to(device)
            disp = predict_disparity(model, images, post_process).float()
        else:
            disp = torch.as_tensor(
                np.stack([ext_disp[index + i] for i in range(len(samples))]), dtype=torch.float32
            ).to(device)
        recovery = None
        if scale is not None:
            recovery = _recover(disp, samples, scale, device)
        disp_np = disp.cpu().numpy()
        for i, sample in enumerate(samples):
            pred = Prediction(index, sample.name, disp_np[i], ground_truth(index, sample))
            if recovery is not None:
                pred.scale = float(recovery.scale[i])
                pred.estimated_height = float(recovery.estimated_height[i])
                pred.known_height = float(recovery.known_height[i])
                pred.fallback = bool(recovery.fallback[i])
            yield pred
            index += 1


def _as_list(samples: list) -> list:
    return samples


def _recover(disp: Tensor, samples: Sequence[Any], scale: ScaleSettings, device):
    height, width = disp.shape[-2:]
    for s in samples:
        if tuple(s.target.shape[-2:]) != (height, width):
            raise ValueError(
                f"sample {s.name!r} is {tuple(s.target.shape[-2:])}, the prediction "
                f"{(height, width)}: K would not match"
            )
    K = torch.stack([s.K for s in samples]).to(device=device, dtype=torch.float32)
    normal = torch.stack([s.normal for s in samples]).to(device=device, dtype=torch.float32)
    if scale.camera_height is not None:
        known = torch.full((len(samples),), float(scale.camera_height), device=device)
    else:
        known = torch.tensor([float(s.camera_height) for s in samples], device=device)
    depth = torch.where(disp > 0, 1.0 / disp.clamp_min(1e-12), torch.zeros_like(disp))
    return recover_scale(
        depth[:, None].float(),
        K,
        normal,
        known,
        method=scale.method,
        max_angle_deg=scale.max_angle_deg,
        max_gamma=scale.max_gamma,
        normal_offset=scale.normal_offset,
        trapezoid=tuple(scale.trapezoid),
    )


def score_predictions(
    predictions: Iterator[Prediction] | Sequence[Prediction],
    split: str,
    rows: Sequence[str] = ("metric", "median"),
    total: int | None = None,
    progress: bool = False,
) -> tuple[list[ImageResult], list[str]]:
    """Score a stream of predictions, with a progress bar over the images.

    Args:
        predictions: The predictions in split order.
        split: One of :data:`SPLITS`.
        rows: Rows to compute.
        total: Number of images (for the progress bar).
        progress: Show the progress bar.

    Returns:
        (results of the scored images, names of the images without a scored pixel).
    """
    from tqdm import tqdm

    results, skipped = [], []
    for pred in tqdm(
        predictions, total=total, desc=f"eval {split}", unit="img", disable=not progress
    ):
        result = score_image(pred, split, rows)
        if result is None:
            skipped.append(pred.name)
            warnings.warn(f"{pred.name}: no scored GT pixel, image skipped", stacklevel=2)
        else:
            results.append(result)
    return results, skipped


# ----------------------------------------------------------------------------------------
# Aggregation and output


def _mean_metrics(values: Sequence[dict[str, float]]) -> dict[str, float]:
    return {k: float(np.mean([v[k] for v in values])) for k in METRIC_NAMES}


def _ratio_stats(values: Sequence[float]) -> tuple[float, float]:
    finite = np.asarray([v for v in values if v is not None and math.isfinite(v)], np.float64)
    if finite.size == 0:
        return float("nan"), float("nan")
    med = float(np.median(finite))
    return med, float(np.std(finite / med))


def summarize(
    results: Sequence[ImageResult],
    rows: Sequence[str],
    split: str,
    checkpoint: str | None,
    post_process: bool = False,
    ext_disp: str | None = None,
    scale: ScaleSettings | None = None,
    skipped: Sequence[str] = (),
) -> dict[str, Any]:
    """The ``metrics.json`` content: the mean rows, ratio statistics and distance bins.

    Args:
        results: Per-image results.
        rows: The rows computed.
        split: The split name.
        checkpoint: The checkpoint path (None for external disparities only).
        post_process: Whether post-processing was on.
        ext_disp: The external disparity file, if any.
        scale: The camera-height settings (for the ``camera_height`` row).
        skipped: Images without a scored pixel.

    Returns:
        {"split", "num_images", "checkpoint", "post_process", "ext_disp", <row>: {metric:
        mean, ...}, "bins": {row: {bin: {metric: mean, "num_images", "num_pixels"}}}};
        ``median`` adds ``ratio_median`` / ``ratio_std``; ``camera_height`` adds
        ``scale_median``, ``scale_std``, ``method``, ``failures`` (images without an estimate)
        and ``fallbacks`` (images scored with the trapezoid instead of the flat mask);
        ``skipped`` lists images without a scored pixel, when there are any.
    """
    if not results:
        raise ValueError("no image was scored")
    out: dict[str, Any] = {
        "split": split,
        "num_images": len(results),
        "checkpoint": checkpoint,
        "post_process": bool(post_process),
        "ext_disp": ext_disp,
    }
    for row in rows:
        out[row] = _mean_metrics([r.metrics[row] for r in results])
    if "median" in rows:
        out["median"]["ratio_median"], out["median"]["ratio_std"] = _ratio_stats(
            [r.ratio for r in results]
        )
    if "camera_height" in rows:
        scales = [r.scale for r in results]
        med, std = _ratio_stats(scales)
        out["camera_height"].update(
            scale_median=med,
            scale_std=std,
            method=(scale or ScaleSettings()).method,
            failures=sum(1 for s in scales if s is None or not math.isfinite(s)),
            fallbacks=sum(1 for r in results if r.fallback),
        )
    bins: dict[str, Any] = {}
    for row in rows:
        bins[row] = {}
        for lo, hi in DISTANCE_BINS:
            label = bin_label(lo, hi)
            present = [r for r in results if r.bins[row][label] is not None]
            entry: dict[str, Any] = (
                _mean_metrics([r.bins[row][label] for r in present])
                if present
                else dict.fromkeys(METRIC_NAMES)
            )
            entry["num_images"] = len(present)
            entry["num_pixels"] = int(sum(r.bin_pixels[label] for r in results))
            bins[row][label] = entry
    out["bins"] = bins
    if skipped:
        out["skipped"] = list(skipped)
    return out


def format_table(summary: dict[str, Any]) -> str:
    """The community's table: one row per scaling, abs_rel ... a3 with 3 decimals.

    Columns are separated by ``&`` and rows end in a double backslash (LaTeX-ready).
    """
    rows = [r for r in ROWS if r in summary]
    pp = "with" if summary.get("post_process") else "without"
    lines = [
        f"{summary['split']}: {summary['num_images']} images, {pp} post-processing",
        (f"{'':<14}" + "".join(f"| {name:>8} " for name in METRIC_NAMES)).rstrip(),
    ]
    for row in rows:
        values = "".join(f"& {summary[row][k]:8.3f} " for k in METRIC_NAMES)
        lines.append(f"{row:<14}{values}\\\\")
    if "median" in summary:
        m = summary["median"]
        lines.append(
            f"median scaling ratios | med: {m['ratio_median']:.3f} | std: {m['ratio_std']:.3f}"
        )
    if "camera_height" in summary:
        c = summary["camera_height"]
        lines.append(
            f"camera-height scales ({c['method']}) | med: {c['scale_median']:.3f} | "
            f"std: {c['scale_std']:.3f} | no estimate: {c['failures']} | "
            f"trapezoid fallback: {c['fallbacks']}"
        )
    return "\n".join(lines)


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def write_results(
    output: str | Path,
    summary: dict[str, Any],
    results: Sequence[ImageResult],
    rows: Sequence[str],
) -> dict[str, Path]:
    """Write ``metrics.json``, ``metrics.csv`` and ``per_image.csv`` into ``output``.

    ``metrics.csv`` has one line per (row, bin) with ``bin`` = "all" for the overall means;
    ``per_image.csv`` one line per image with every row's metrics, the median ratio and the
    camera-height scale. Non-finite numbers are written as JSON null / empty CSV cells.

    Args:
        output: Folder (created).
        summary: :func:`summarize`'s result.
        results: The per-image results.
        rows: The rows computed.

    Returns:
        {"json", "csv", "per_image"} paths.
    """
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    paths = {
        "json": output / "metrics.json",
        "csv": output / "metrics.csv",
        "per_image": output / "per_image.csv",
    }
    paths["json"].write_text(json.dumps(_json_safe(summary), indent=2) + "\n")

    def cell(value: Any) -> Any:
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            return ""
        return f"{value:.6g}" if isinstance(value, float) else value

    with paths["csv"].open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["row", "bin", "num_images", "num_pixels", *METRIC_NAMES])
        for row in rows:
            pixels = sum(r.num_pixels for r in results)
            writer.writerow(
                [row, "all", summary["num_images"], pixels]
                + [cell(summary[row][k]) for k in METRIC_NAMES]
            )
            for label, entry in summary["bins"][row].items():
                writer.writerow(
                    [row, label, entry["num_images"], entry["num_pixels"]]
                    + [cell(entry[k]) for k in METRIC_NAMES]
                )
    with paths["per_image"].open("w", newline="") as f:
        writer = csv.writer(f)
        header = ["index", "name", "num_pixels"]
        header += [f"{row}_{k}" for row in rows for k in METRIC_NAMES]
        if "median" in rows:
            header.append("median_ratio")
        if "camera_height" in rows:
            header += ["camera_height_scale", "estimated_height", "known_height", "fallback"]
        writer.writerow(header)
        for r in results:
            line = [r.index, r.name, r.num_pixels]
            line += [cell(r.metrics[row][k]) for row in rows for k in METRIC_NAMES]
            if "median" in rows:
                line.append(cell(r.ratio))
            if "camera_height" in rows:
                line += [
                    cell(r.scale),
                    cell(r.estimated_height),
                    cell(r.known_height),
                    int(r.fallback),
                ]
            writer.writerow(line)
    return paths


# ----------------------------------------------------------------------------------------
# Datasets and ground truth of the splits

KITTI_CAMERA = (1.65, 0.0, 0.0)
"""KITTI camera height (m), pitch and roll (deg), PROTOCOL.md F.1."""


def _sample_gt(sample: Any, where: str) -> np.ndarray:
    if sample.depth_gt is None:
        raise DataError(f"no GT depth for {sample.name!r}: missing {where}")
    gt = np.asarray(sample.depth_gt, dtype=np.float32)
    return gt[0] if gt.ndim == 3 else gt


def build_eval_dataset(
    split: str,
    data_path: str | Path,
    split_file: str | Path,
    height: int,
    width: int,
    data_cfg: Any = None,
    gt: str | Path | None = None,
    image_ext: str | None = None,
) -> tuple[Any, Callable[[int, Any], np.ndarray], str]:
    """The test images of a split at the prediction size, and where their GT comes from.

    * ``eigen``: GT from ``gt`` (a ``gt_depths.npz`` of ``python -m monopp.export_gt``), else
      ``gt_depths.npz`` beside the split file, else computed per image from the Velodyne
      scans under ``data_path`` (PROTOCOL C.2).
    * ``eigen_benchmark``: the npz likewise, else the annotated maps
      ``proj_depth/groundtruth/image_02`` under ``data_path`` (C.3).
    * ``cityscapes``: the ``{i:03d}_depth.npy`` maps of folder ``gt`` (default: ``gt_depths``
      beside the split file), top 3/4 (E.4).
    * ``synthetic``: the dense GT of the synthetic dataset at ``data_path`` (KITTI layout:
      ``proj_depth/groundtruth``; Cityscapes layout: ``gt_depths`` beside the split file).

    Camera height / pitch / roll (for camera-height scaling) come from the files where the
    dataset has them (Cityscapes and synthetic camera jsons), else from ``data_cfg`` when it
    describes KITTI, else KITTI's 1.65 m, pitch 0 (PROTOCOL F.1).

    Args:
        split: One of :data:`SPLITS`.
        data_path: Dataset root.
        split_file: The split's test file.
        height: Prediction height (the network's, or the external disparities').
        width: Prediction width.
        data_cfg: The checkpoint's :class:`monopp.config.DataConfig` (image extension,
            intrinsics mode, camera); None = the defaults.
        gt: GT file (KITTI npz) or folder (Cityscapes npy maps).
        image_ext: KITTI image extension (default: the checkpoint's; png for synthetic).

    Returns:
        (dataset of :class:`monopp.batch.Sample`, ``ground_truth(index, sample)``, a
        description of the GT source).

    Raises:
        DataError: GT file missing or of the wrong length.
    """
    import dataclasses

    from monopp.config import DataConfig
    from monopp.data.cityscapes import CityscapesEvalDataset
    from monopp.data.kitti import KittiRawDataset
    from monopp.data.loader import dataset_kind
    from monopp.evaluation.kitti_gt import load_gt_npz, velodyne_depth_map

    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    data_cfg = data_cfg if data_cfg is not None else DataConfig()
    data_path, split_file = Path(data_path), Path(split_file)
    if split in ("eigen", "eigen_benchmark"):
        kind = "kitti"
    elif split == "cityscapes":
        kind = "cityscapes"
    else:
        probe = dataclasses.replace(DataConfig(), dataset="synthetic", data_path=str(data_path))
        kind = dataset_kind(probe)

    if kind == "cityscapes":
        gt_dir = Path(gt) if gt is not None else None
        if gt_dir is not None and not gt_dir.is_dir():
            raise DataError(f"--gt {gt_dir} is not a folder of {{i:03d}}_depth.npy maps")
        # data.cityscapes_camera of the checkpoint's run: "config" uses its camera for every
        # image (the depth metrics do not read it; the camera-height row does)
        camera = {}
        if data_cfg is not None and data_cfg.cityscapes_camera == "config":
            camera = {
                "camera_source": "config",
                "camera_height": data_cfg.camera_height,
                "camera_pitch_deg": data_cfg.camera_pitch_deg,
                "camera_roll_deg": data_cfg.camera_roll_deg,
            }
        dataset = CityscapesEvalDataset(
            data_path,
            split_file,
            height=height,
            width=width,
            gt_dir=gt_dir,
            load_depth=True,
            **camera,
        )

        def from_npy(index: int, sample: Any) -> np.ndarray:
            return _sample_gt(sample, str(dataset.gt_path(index)))

        return dataset, from_npy, str(dataset.gt_dir)

    own = (data_cfg.camera_height, data_cfg.camera_pitch_deg, data_cfg.camera_roll_deg)
    camera = own if split == "synthetic" or data_cfg.dataset == "kitti" else KITTI_CAMERA
    ext = image_ext or ("png" if split == "synthetic" else data_cfg.image_ext)
    maps = None
    if split != "synthetic":
        npz = Path(gt) if gt is not None else split_file.parent / "gt_depths.npz"
        if gt is not None and not npz.is_file():
            raise DataError(f"--gt file {npz} not found (write it with python -m monopp.export_gt)")
        if npz.is_file():
            maps = load_gt_npz(npz)
    dataset = KittiRawDataset(
        data_path,
        split_file,
        height=height,
        width=width,
        source_frames=(),
        mode="test",
        image_ext=ext,
        intrinsics=data_cfg.intrinsics,
        camera_height=camera[0],
        camera_pitch_deg=camera[1],
        camera_roll_deg=camera[2],
        load_depth=maps is None and split != "eigen",
    )
    if maps is not None:
        if len(maps) != len(dataset):
            raise DataError(
                f"GT file {npz} holds {len(maps)} maps, the split {split_file} {len(dataset)} lines"
            )
        return dataset, lambda index, sample: maps[index], str(npz)
    if split == "eigen":

        def from_velodyne(index: int, sample: Any) -> np.ndarray:
            item = dataset.items[index]
            velo = data_path / item.folder / "velodyne_points" / "data" / f"{item.frame:010d}.bin"
            if not velo.is_file():
                raise DataError(f"missing velodyne file {velo} (needed by {item.line.where})")
            depth = velodyne_depth_map(data_path / item.date, velo, cam=2, vel_depth=True)
            return depth.astype(np.float32)

        return dataset, from_velodyne, f"velodyne scans under {data_path}"

    def from_png(index: int, sample: Any) -> np.ndarray:
        return _sample_gt(sample, str(dataset.depth_path(dataset.items[index])))

    return dataset, from_png, f"proj_depth/groundtruth maps under {data_path}"


def load_ext_disp(
    path: str | Path, num_items: int, split: str, splits_dir: str | Path | None = None
) -> np.ndarray:
    """External disparities [N, h, w] for the N items of a split.

    A 697-long array for ``eigen_benchmark`` is reduced to its 652 frames with
    ``<splits_dir>/benchmark/eigen_to_benchmark_ids.npy`` (PROTOCOL D.8).

    Args:
        path: ``.npy`` file of [N, h, w] (or [N, 1, h, w]) disparities (1 / depth, any scale).
        num_items: Number of lines of the split.
        split: The split name.
        splits_dir: Folder of the split folders (for the eigen -> benchmark ids).

    Returns:
        float32 [N, h, w].

    Raises:
        DataError: Unreadable file, wrong shape or length.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"--ext-disp file {path} not found")
    try:
        disp = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as error:
        raise DataError(f"--ext-disp file {path} is not a readable .npy array: {error}") from None
    if disp.ndim == 4 and disp.shape[1] == 1:
        disp = disp[:, 0]
    if disp.ndim != 3:
        raise DataError(f"--ext-disp {path} has shape {disp.shape}, expected [N, H, W]")
    if split == "eigen_benchmark" and len(disp) == 697 and num_items != 697:
        ids_path = Path(splits_dir or "splits") / "benchmark" / "eigen_to_benchmark_ids.npy"
        if not ids_path.is_file():
            raise DataError(
                f"--ext-disp {path} holds 697 eigen predictions; selecting the "
                f"eigen_benchmark frames needs {ids_path}"
            )
        disp = disp[np.load(ids_path)]
    if len(disp) != num_items:
        raise DataError(
            f"--ext-disp {path} holds {len(disp)} predictions, the split {num_items} images"
        )
    return disp.astype(np.float32, copy=False)
