"""compute_depth_metrics against hand-computed values (PROTOCOL.md D.3-D.4)."""

import math

import numpy as np
import pytest

from monopp.evaluation.metrics import METRIC_NAMES, compute_depth_metrics

GT = np.array([2.0, 4.0, 8.0, 16.0])


def test_three_times_gt_without_and_with_median_scaling():
    pred = 3.0 * GT
    raw = compute_depth_metrics(GT, pred, median_scaling=False)
    assert set(raw) == set(METRIC_NAMES)
    assert raw["abs_rel"] == pytest.approx(2.0)
    assert raw["sq_rel"] == pytest.approx(np.mean(4.0 * GT))  # (2 g)^2 / g
    assert raw["rmse"] == pytest.approx(2.0 * math.sqrt(np.mean(GT**2)))
    assert raw["rmse_log"] == pytest.approx(math.log(3.0))
    assert (raw["a1"], raw["a2"], raw["a3"]) == (0.0, 0.0, 0.0)  # 3 > 1.25^3 = 1.95

    scaled = compute_depth_metrics(GT, pred, median_scaling=True)
    assert scaled["ratio"] == pytest.approx(1.0 / 3.0)
    for name in ("abs_rel", "sq_rel", "rmse", "rmse_log"):
        assert scaled[name] == pytest.approx(0.0, abs=1e-12)
    assert (scaled["a1"], scaled["a2"], scaled["a3"]) == (1.0, 1.0, 1.0)


def test_equal_depths_are_perfect():
    out = compute_depth_metrics(GT, GT.copy(), median_scaling=False)
    assert [out[k] for k in METRIC_NAMES] == [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0]


def test_thresholds_are_strict():
    # pred / gt = 1.25 exactly (powers of two): not < 1.25, but < 1.25^2.
    out = compute_depth_metrics(GT, 1.25 * GT, median_scaling=False)
    assert (out["a1"], out["a2"], out["a3"]) == (0.0, 1.0, 1.0)


def test_median_scaling_comes_before_the_clamp():
    # Clamping first would lift every prediction to 1e-3 and leave the error large.
    out = compute_depth_metrics(GT, GT / 1e5, median_scaling=True)
    assert out["ratio"] == pytest.approx(1e5)
    assert out["abs_rel"] == pytest.approx(0.0, abs=1e-9)


def test_prediction_is_clamped_to_the_range():
    out = compute_depth_metrics(np.array([50.0]), np.array([500.0]), median_scaling=False)
    assert out["abs_rel"] == pytest.approx(30.0 / 50.0)  # 500 -> 80
    out = compute_depth_metrics(np.array([1.0]), np.array([1e-9]), median_scaling=False)
    assert out["abs_rel"] == pytest.approx(1.0 - 1e-3)  # 1e-9 -> 1e-3
