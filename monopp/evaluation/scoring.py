"""Steps 2-5 of the depth evaluation: resize, mask, scale, the seven metrics, the means.

:func:`score_image` scores one :class:`~monopp.evaluation.predictions.Prediction` against its
GT (the scored pixels of each split: :func:`evaluation_mask`; one result per row of
:data:`ROWS`); :func:`score_predictions` runs it over a stream of predictions;
:func:`summarize` averages the images, with the ratio statistics, the distance bins and, where
the prediction carries a label map (the synthetic world's ``labels/``), the label classes. The
protocol step by step: :mod:`monopp.evaluation.evaluator`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from monopp.evaluation.benchmarks import SPLITS
from monopp.evaluation.crops import cityscapes_crop, garg_crop
from monopp.evaluation.metrics import METRIC_NAMES, compute_depth_metrics
from monopp.evaluation.predictions import Prediction, ScaleSettings

__all__ = [
    "DISTANCE_BINS",
    "ImageResult",
    "MAX_DEPTH",
    "MIN_DEPTH",
    "ROWS",
    "SCALINGS",
    "bin_label",
    "class_names",
    "evaluation_mask",
    "resize_disparity",
    "rows_for_scaling",
    "score_image",
    "score_predictions",
    "summarize",
]

SCALINGS = ("metric", "median", "both", "camera-height")
ROWS = ("metric", "median", "camera_height")
MIN_DEPTH = 1e-3
MAX_DEPTH = 80.0
DISTANCE_BINS = ((0.0, 10.0), (10.0, 20.0), (20.0, 40.0), (40.0, 80.0))


def class_names() -> tuple[str, ...]:
    """The label classes scored per class: the synthetic world's ``LABEL_NAMES`` (id = index)."""
    from monopp.data.synthetic.world import LABEL_NAMES

    return tuple(LABEL_NAMES)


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


def evaluation_mask(split: str, gt: np.ndarray) -> np.ndarray:
    """The scored pixels of one GT map (:mod:`monopp.evaluation.evaluator`, step 3).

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


def resize_disparity(disp: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear (OpenCV INTER_LINEAR) resize of a [h, w] disparity to ``shape`` = (H, W)."""
    disp = np.ascontiguousarray(disp, dtype=np.float32)
    height, width = int(shape[0]), int(shape[1])
    if disp.shape == (height, width):
        return disp
    return cv2.resize(disp, (width, height), interpolation=cv2.INTER_LINEAR)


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
        classes: {row: {class name: {metric: value}}} over the scored pixels of each label
            class present in the image (empty without a label map); besides the seven
            metrics ``depth_scale``, the median of pred / GT over the class's pixels (under
            the row's factor, before the clamp: above 1 the class is drawn too far).
        class_pixels: {class name: scored pixels of the class} (the classes present).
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
    classes: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    class_pixels: dict[str, int] = field(default_factory=dict)
    ratio: float | None = None
    scale: float | None = None
    estimated_height: float | None = None
    known_height: float | None = None
    fallback: bool = False


def score_image(
    prediction: Prediction, split: str, rows: Sequence[str] = ("metric", "median")
) -> ImageResult | None:
    """Score one prediction (:mod:`monopp.evaluation.evaluator`, steps 2-4).

    Args:
        prediction: The prediction and its GT.
        split: One of :data:`SPLITS` (selects the mask).
        rows: Rows to compute, a subset of :data:`ROWS`.

    Returns:
        The result, or None when the image has no scored pixel. With ``prediction.labels``
        (an [H, W] map of label ids at the GT size) it also holds the metrics of each label
        class's scored pixels, under the image's own scale factor of each row.

    Raises:
        ValueError: The label map's size differs from the GT's, or it holds an id that is no
            class of :func:`class_names`.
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
    in_class = _class_masks(prediction, gt.shape, mask)
    result.class_pixels = {name: int(c.sum()) for name, c in in_class.items()}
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
        if in_class:
            result.classes[row] = {}
            for name, c in in_class.items():
                entry = compute_depth_metrics(g[c], scaled[c], **kwargs)
                entry["depth_scale"] = float(np.median(scaled[c] / g[c]))
                result.classes[row][name] = entry
    return result


def _class_masks(
    prediction: Prediction, shape: tuple[int, int], mask: np.ndarray
) -> dict[str, np.ndarray]:
    """{class name: bool over the scored pixels} for the classes present (none: no labels)."""
    if prediction.labels is None:
        return {}
    labels = np.asarray(prediction.labels)
    if labels.shape != tuple(shape):
        raise ValueError(
            f"{prediction.name}: label map of shape {labels.shape}, the GT is {tuple(shape)}"
        )
    names = class_names()
    scored = labels[mask].astype(np.int64)
    unknown = np.setdiff1d(np.unique(scored), np.arange(len(names)))
    if unknown.size:
        raise ValueError(f"{prediction.name}: label ids {unknown.tolist()} are no class of {names}")
    return {names[i]: scored == i for i in np.unique(scored)}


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
        ``skipped`` lists images without a scored pixel, when there are any; ``classes``
        ({row: {class: {metric: mean over the images with the class, "depth_scale": the
        median over those images of each one's median pred / GT, "num_images",
        "num_pixels", "pixel_share"}}}) is there when the results have label maps.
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
    if any(r.class_pixels for r in results):
        total = sum(r.class_pixels.get(name, 0) for r in results for name in class_names())
        out["classes"] = {}
        for row in rows:
            out["classes"][row] = {}
            for name in class_names():
                present = [r for r in results if name in r.class_pixels]
                if not present:
                    continue
                entry = _mean_metrics([r.classes[row][name] for r in present])
                entry["depth_scale"] = float(
                    np.median([r.classes[row][name]["depth_scale"] for r in present])
                )
                pixels = int(sum(r.class_pixels[name] for r in present))
                entry.update(num_images=len(present), num_pixels=pixels, pixel_share=pixels / total)
                out["classes"][row][name] = entry
    if skipped:
        out["skipped"] = list(skipped)
    return out
