"""The seven standard depth metrics (Eigen et al.), per image."""

from __future__ import annotations

import numpy as np

__all__ = ["METRIC_NAMES", "compute_depth_metrics"]

METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def compute_depth_metrics(
    gt: np.ndarray,
    pred: np.ndarray,
    median_scaling: bool,
    min_depth: float = 1e-3,
    max_depth: float = 80.0,
) -> dict[str, float]:
    """Metrics of one image's valid pixels.

    Median scaling (when asked) multiplies ``pred`` by median(gt) / median(pred) BEFORE the
    prediction is clamped to [min_depth, max_depth] (the community protocol).

    Args:
        gt: 1-D ground-truth depths of the evaluated pixels (metres, all > 0).
        pred: 1-D predicted depths of the same pixels.
        median_scaling: rescale by the median ratio first.
        min_depth: clamp floor for the prediction.
        max_depth: clamp ceiling for the prediction.

    Returns:
        abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3 (and ratio when scaling).
    """
    gt = np.asarray(gt, dtype=np.float64).ravel()
    pred = np.asarray(pred, dtype=np.float64).ravel()
    if gt.shape != pred.shape or gt.size == 0:
        raise ValueError(
            f"gt and pred must be non-empty and of one size, got {gt.shape}, {pred.shape}"
        )
    if np.any(gt <= 0) or not np.all(np.isfinite(gt)):
        raise ValueError("gt must hold positive finite depths only (mask invalid pixels first)")
    out: dict[str, float] = {}
    if median_scaling:
        ratio = float(np.median(gt) / np.median(pred))
        pred = pred * ratio
        out["ratio"] = ratio
    pred = np.clip(pred, min_depth, max_depth)
    thresh = np.maximum(gt / pred, pred / gt)
    out.update(
        abs_rel=float(np.mean(np.abs(gt - pred) / gt)),
        sq_rel=float(np.mean((gt - pred) ** 2 / gt)),
        rmse=float(np.sqrt(np.mean((gt - pred) ** 2))),
        rmse_log=float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
        a1=float(np.mean(thresh < 1.25)),
        a2=float(np.mean(thresh < 1.25**2)),
        a3=float(np.mean(thresh < 1.25**3)),
    )
    return {k: out[k] for k in (*METRIC_NAMES, *(["ratio"] if median_scaling else []))}
