"""The Eigen evaluation on hand-computed numbers: the Garg crop, the 80 m caps and median
scaling together (PROTOCOL.md D), a disparity <= 0, and the --ext-disp benchmark selection
697 -> 652 with the real split files of ../shared/splits (skipped without them)."""

import math

import numpy as np
import pytest
from conftest import require_shared

from monopp.data.images import DataError
from monopp.evaluation.evaluator import MAX_DEPTH, Prediction, load_ext_disp, score_image

H, W = 375, 1242  # 2011_09_26: Garg crop rows 153:371, columns 44:1197


def _case():
    """GT and disparity at the native size; (row, col): (gt, predicted depth)."""
    scored = {(200, 100): (10.0, 20.0), (200, 101): (20.0, 40.0),
              (300, 600): (40.0, 100.0), (370, 1196): (79.0, 300.0)}  # fmt: skip
    dropped = {
        (152, 600): (10.0, 1000.0),  # one row above the crop
        (371, 600): (10.0, 1000.0),  # the first row below it
        (200, 43): (10.0, 1000.0),  # left of it
        (200, 1197): (10.0, 1000.0),  # right of it
        (250, 700): (85.0, 1.0),  # inside, but GT beyond 80 m
        (250, 701): (80.0, 1.0),  # GT = 80 m: the cap is strict
    }
    gt = np.zeros((H, W), np.float32)  # 0 = no lidar point
    disp = np.full((H, W), 0.5, np.float32)  # 2 m wherever nothing is scored
    for (r, c), (g, d) in {**scored, **dropped}.items():
        gt[r, c], disp[r, c] = g, 1.0 / d
    return gt, disp, scored


def test_garg_crop_80_m_caps_and_median_scaling_by_hand():
    gt, disp, scored = _case()
    result = score_image(Prediction(0, "frame", disp, gt), "eigen", ("metric", "median"))
    assert result.num_pixels == 4  # the four scored pixels and nothing else
    g = np.array([v[0] for v in scored.values()])  # 10, 20, 40, 79

    # metric row: the predictions 20, 40, 100, 300 m, clamped to 80 m
    m = result.metrics["metric"]
    assert m["abs_rel"] == pytest.approx((1 + 1 + 1 + 1 / 79) / 4, rel=1e-6)
    assert m["rmse"] == pytest.approx(math.sqrt((10**2 + 20**2 + 40**2 + 1**2) / 4), rel=1e-6)
    assert m["a1"] == 0.25 and m["a3"] == 0.25  # only 80 / 79 is within 1.25^3

    # median row: ratio median(10, 20, 40, 79) / median(20, 40, 100, 300) = 30 / 70, applied
    # before the clamp: 60/7, 120/7, 300/7 and 900/7 -> 80 m
    assert result.ratio == pytest.approx(3 / 7, rel=1e-6)
    p = np.array([60 / 7, 120 / 7, 300 / 7, 80.0])
    med = result.metrics["median"]
    assert med["abs_rel"] == pytest.approx(np.mean(np.abs(g - p) / g), rel=1e-6)
    assert med["abs_rel"] == pytest.approx((1 / 7 + 1 / 7 + 1 / 14 + 1 / 79) / 4, rel=1e-6)
    assert med["sq_rel"] == pytest.approx(np.mean((g - p) ** 2 / g), rel=1e-6)
    assert med["rmse_log"] == pytest.approx(np.sqrt(np.mean(np.log(g / p) ** 2)), rel=1e-6)
    assert (med["a1"], med["a2"], med["a3"]) == (1.0, 1.0, 1.0)
    # the benchmark protocol scores every GT pixel, uncropped and beyond 80 m
    assert score_image(Prediction(0, "f", disp, gt), "eigen_benchmark").num_pixels == 10


def test_a_disparity_at_or_below_zero_is_scored_as_80_m():
    """score_image's rule (an inline comment there, not yet in a docstring): a disparity <= 0
    or NaN is "far", 80 m, in every row and in the median ratio; no error, no NaN metric."""
    gt = np.zeros((H, W), np.float32)
    disp = np.full((H, W), 0.5, np.float32)
    pixels = {(200, 100): (10.0, 0.1), (200, 101): (20.0, 0.0), (200, 102): (30.0, -0.5),
              (200, 103): (40.0, np.nan)}  # fmt: skip
    for (r, c), (g, d) in pixels.items():
        gt[r, c], disp[r, c] = g, d
    result = score_image(Prediction(0, "f", disp, gt), "eigen", ("metric", "median"))
    assert result.num_pixels == 4
    m = result.metrics["metric"]
    assert m["abs_rel"] == pytest.approx((0 + 60 / 20 + 50 / 30 + 40 / 40) / 4, rel=1e-6)
    assert all(math.isfinite(v) for v in m.values())
    # median(10, 20, 30, 40) / median(10, 80, 80, 80)
    assert result.ratio == pytest.approx(25.0 / MAX_DEPTH, rel=1e-6)


def _split_lines(path):
    return [line.split() for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def splits():
    needed = ["eigen/test_files.txt", "eigen_benchmark/test_files.txt",
              "benchmark/eigen_to_benchmark_ids.npy"]  # fmt: skip
    return require_shared(*(f"splits/{name}" for name in needed)) / "splits"


def test_ext_disp_of_697_eigen_frames_selects_the_652_benchmark_frames(splits, tmp_path):
    eigen = _split_lines(splits / "eigen" / "test_files.txt")
    bench = _split_lines(splits / "eigen_benchmark" / "test_files.txt")
    assert (len(eigen), len(bench)) == (697, 652)
    # prediction i is constant i + 1: what comes back says which eigen frame it was
    disp = np.broadcast_to(np.arange(1, 698, dtype=np.float32)[:, None, None], (697, 2, 3))
    np.save(tmp_path / "eigen.npy", np.ascontiguousarray(disp))
    out = load_ext_disp(tmp_path / "eigen.npy", 652, "eigen_benchmark", splits)
    assert out.shape == (652, 2, 3) and out.dtype == np.float32
    assert all((out[k] == out[k, 0, 0]).all() for k in range(652))
    picked = out[:, 0, 0].astype(int) - 1
    assert len(set(picked.tolist())) == 652 and (np.diff(picked) > 0).all()
    # each selected prediction is of the very frame the benchmark line names
    for k, i in enumerate(picked):
        (folder_e, frame_e, side_e), (folder_b, frame_b, side_b) = eigen[i], bench[k]
        assert (folder_e, int(frame_e), side_e) == (folder_b, int(frame_b), side_b), k
    # 697 predictions for the eigen split itself, or 652 for the benchmark, stay as they are
    assert np.array_equal(load_ext_disp(tmp_path / "eigen.npy", 697, "eigen", splits), disp)
    np.save(tmp_path / "bench.npy", out)
    assert np.array_equal(load_ext_disp(tmp_path / "bench.npy", 652, "eigen_benchmark"), out)
    # without the ids file the selection is a clear error, naming the file
    with pytest.raises(DataError, match="eigen_to_benchmark_ids.npy"):
        load_ext_disp(tmp_path / "eigen.npy", 652, "eigen_benchmark", tmp_path)
