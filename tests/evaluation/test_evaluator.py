"""Evaluator pieces: post-processing blend (PROTOCOL.md D.2 / H), masks, scoring, aggregation."""

import csv
import json

import numpy as np
import pytest
import torch
from torch import nn

from monopp.evaluation.evaluator import (
    ImageResult,
    Prediction,
    evaluation_mask,
    format_table,
    post_process_disparity,
    post_process_weights,
    predict_disparity,
    rows_for_scaling,
    score_image,
    summarize,
    write_results,
)
from monopp.evaluation.metrics import METRIC_NAMES


def test_post_process_weights_at_640():
    w_orig, w_flip = post_process_weights(640)
    assert np.allclose(w_orig + w_flip, 1.0)
    assert np.all(w_flip[:32] == 1.0) and np.all(w_orig[:32] == 0.0)  # flipped pass only
    assert np.allclose(w_orig[64:576], 0.5) and np.allclose(w_flip[64:576], 0.5)  # mean
    assert np.all(w_orig[608:] == 1.0) and np.all(w_flip[608:] == 0.0)  # original pass only
    # The ramps: column 32 just past l = 0.05 mixes; the weights mirror each other.
    assert 0.5 < w_flip[32] < 1.0 and 0.5 < w_flip[63] < 0.52
    assert np.allclose(w_orig, w_flip[::-1])


def test_post_process_ramp_by_hand():
    # W = 21: l = c / 20; m_L = 1 - clip(20 (l - 0.05), 0, 1) = 1, 1, 0 for c = 0, 1, 2.
    w_orig, w_flip = post_process_weights(21)
    assert w_flip[:3].tolist() == pytest.approx([1.0, 1.0, 0.5])
    assert w_orig[-3:].tolist() == pytest.approx([0.5, 1.0, 1.0])


def test_post_process_disparity_numpy_and_torch():
    orig = np.full((2, 4, 640), 2.0, dtype=np.float32)
    back = np.full((2, 4, 640), 4.0, dtype=np.float32)
    out = post_process_disparity(orig, back)
    assert out.dtype == np.float32 and out.shape == orig.shape
    assert np.allclose(out[..., :32], 4.0) and np.allclose(out[..., 64:576], 3.0)
    assert np.allclose(out[..., 608:], 2.0)
    t = post_process_disparity(torch.from_numpy(orig), torch.from_numpy(back))
    assert torch.allclose(t, torch.from_numpy(out))


class ColumnDepth(nn.Module):
    """Depth = 1 + red channel (so mirroring the image mirrors the depth)."""

    def forward(self, image):
        return 1.0 + image[:, :1]


def test_predict_disparity_with_post_processing():
    image = torch.zeros(1, 3, 2, 64)
    image[:, 0] = torch.linspace(0, 1, 64)  # a left-to-right ramp
    plain = predict_disparity(ColumnDepth(), image)
    assert torch.allclose(plain, 1.0 / (1.0 + image[:, 0]))
    # A model that sees the mirrored image mirrors its output: the flipped pass flipped back
    # equals the plain pass, so the blend changes nothing.
    pp = predict_disparity(ColumnDepth(), image, post_process=True)
    assert torch.allclose(pp, plain, atol=1e-6)


def test_evaluation_masks():
    gt = np.full((375, 1242), 10.0, dtype=np.float32)
    gt[200, 600] = 0.0
    gt[200, 601] = 85.0
    eigen = evaluation_mask("eigen", gt)
    assert eigen.sum() == (371 - 153) * (1197 - 44) - 2
    bench = evaluation_mask("eigen_benchmark", gt)
    assert bench.sum() == gt.size - 1 and bench[200, 601]  # gt > 0 only, no 80 m cap
    synthetic = evaluation_mask("synthetic", gt)
    assert synthetic.sum() == gt.size - 2
    city = evaluation_mask("cityscapes", np.full((768, 2048), 5.0))
    assert city.sum() == 512 * 1664


def _prediction(gt, depth, index=0, scale=None):
    return Prediction(index, f"img{index}", (1.0 / depth).astype(np.float32), gt, scale=scale)


def test_score_image_rows_and_bins():
    gt = np.array([[5.0, 15.0, 30.0, 60.0], [0.0, 5.0, 15.0, 90.0]], dtype=np.float32)
    result = score_image(_prediction(gt, 3.0 * np.maximum(gt, 1.0), scale=1 / 3), "synthetic",
                         rows=("metric", "median", "camera_height"))  # fmt: skip
    assert result.num_pixels == 6  # 0 and 90 m are out of range
    # 3 x gt, but 90 and 180 m are clamped to 80 m.
    assert result.metrics["metric"]["abs_rel"] == pytest.approx((4 * 2 + 50 / 30 + 20 / 60) / 6)
    assert result.ratio == pytest.approx(1 / 3)
    assert result.metrics["median"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert result.metrics["camera_height"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert result.bin_pixels == {"0-10": 2, "10-20": 2, "20-40": 1, "40-80": 1}
    # Bin 40-80: the prediction 180 m is clamped to 80 m before scoring.
    assert result.bins["metric"]["40-80"]["abs_rel"] == pytest.approx(20 / 60)
    assert result.bins["median"]["0-10"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)


def test_score_image_per_label_class_under_the_image_scale():
    # Labels 1 (road) and 3 (building); 0 (sky) only where the GT is invalid, so not scored.
    gt = np.array([[10.0, 10.0, 20.0, 0.0], [10.0, 20.0, 20.0, 40.0]], dtype=np.float32)
    labels = np.array([[1, 1, 3, 0], [1, 3, 3, 3]], dtype=np.uint8)
    depth = np.array([[10.0, 10.0, 30.0, 1.0], [20.0, 20.0, 40.0, 40.0]])
    pred = _prediction(gt, depth)
    pred.labels = labels
    result = score_image(pred, "synthetic", rows=("metric", "median"))
    assert result.class_pixels == {"road": 3, "building": 4}
    # road: 10/10, 10/10, 20/10 -> abs_rel (0 + 0 + 1) / 3; building: 30/20, 20/20, 40/20, 40/40.
    assert result.classes["metric"]["road"]["abs_rel"] == pytest.approx(1 / 3)
    assert result.classes["metric"]["building"]["abs_rel"] == pytest.approx((0.5 + 0 + 1 + 0) / 4)
    assert result.classes["metric"]["road"]["a1"] == pytest.approx(2 / 3)
    # depth_scale: the median of pred / GT, road (1, 1, 2), building (1.5, 1, 2, 1)
    assert result.classes["metric"]["road"]["depth_scale"] == pytest.approx(1.0)
    assert result.classes["metric"]["building"]["depth_scale"] == pytest.approx(1.25)
    # median: the image's factor median(gt) / median(pred) = 20 / 20 = 1 for every class here
    ratio = np.median(gt[gt > 0]) / np.median(depth[gt > 0])
    assert result.ratio == pytest.approx(ratio)
    road = np.array([10.0, 10.0, 20.0]) * ratio
    assert result.classes["median"]["road"]["abs_rel"] == pytest.approx(
        np.mean(np.abs(road - 10.0) / 10.0)
    )

    other = _prediction(np.full((2, 4), 10.0, np.float32), np.full((2, 4), 20.0), index=1)
    other.labels = np.full((2, 4), 1, np.uint8)  # road only, abs_rel 1
    b = score_image(other, "synthetic", rows=("metric", "median"))
    summary = summarize([result, b], ("metric", "median"), "synthetic", None)
    road = summary["classes"]["metric"]["road"]
    assert road["abs_rel"] == pytest.approx((1 / 3 + 1.0) / 2)  # a mean over the images
    assert road["num_images"] == 2 and road["num_pixels"] == 11
    assert road["depth_scale"] == pytest.approx(1.5)  # the median of the images' 1 and 2
    assert road["pixel_share"] == pytest.approx(11 / 15)
    assert summary["classes"]["metric"]["building"]["num_images"] == 1
    assert "pole" not in summary["classes"]["metric"]  # absent classes are left out
    table = format_table(summary)
    assert "per class, median" in table
    # the median row: image 1 at factor 1 (road 1, 1, 2), image 2 at 0.5 (exact): both at 1
    assert "road 0.167 / 0.833 / x1.00 (73%)" in table  # abs_rel / a1 / pred:GT (pixels)


def test_score_image_refuses_a_label_map_that_does_not_fit():
    gt = np.full((2, 4), 10.0, np.float32)
    pred = _prediction(gt, np.full((2, 4), 10.0))
    pred.labels = np.ones((4, 8), np.uint8)
    with pytest.raises(ValueError, match=r"img0: label map of shape \(4, 8\), the GT is \(2, 4\)"):
        score_image(pred, "synthetic")
    pred.labels = np.full((2, 4), 9, np.uint8)
    with pytest.raises(ValueError, match=r"label ids \[9\] are no class"):
        score_image(pred, "synthetic")


def test_no_label_map_no_classes():
    gt = np.full((2, 4), 10.0, np.float32)
    result = score_image(_prediction(gt, np.full((2, 4), 10.0)), "synthetic")
    assert result.classes == {} and result.class_pixels == {}
    assert "classes" not in summarize([result], ("metric", "median"), "synthetic", None)


def test_score_image_resizes_the_disparity_and_skips_empty_gt():
    gt = np.full((8, 16), 10.0, dtype=np.float32)
    pred = Prediction(0, "a", np.full((4, 8), 0.1, dtype=np.float32), gt)
    assert score_image(pred, "synthetic", ("metric",)).metrics["metric"]["abs_rel"] == (
        pytest.approx(0.0, abs=1e-6)
    )
    empty = Prediction(0, "b", np.ones((4, 8), np.float32), np.zeros((8, 16), np.float32))
    assert score_image(empty, "synthetic") is None


def test_summary_is_a_mean_over_images_not_pixels(tmp_path):
    # Image 0: 1 pixel, abs_rel 1; image 1: 3 pixels, abs_rel 0 -> mean 0.5 (pooled: 0.25).
    big = np.zeros((2, 2), np.float32)
    big[0, 0] = 10.0
    a = score_image(_prediction(big, np.full((2, 2), 20.0)), "synthetic")
    full = np.full((2, 2), 10.0, np.float32)
    full[1, 1] = 0.0
    b = score_image(_prediction(full, np.full((2, 2), 10.0), index=1), "synthetic")
    rows = rows_for_scaling("both")
    summary = summarize([a, b], rows, "synthetic", "ckpt.pt")
    assert summary["metric"]["abs_rel"] == pytest.approx(0.5)
    assert summary["median"]["ratio_median"] == pytest.approx(0.75)  # median of 0.5, 1
    assert summary["median"]["ratio_std"] == pytest.approx(np.std([0.5 / 0.75, 1 / 0.75]))
    assert summary["num_images"] == 2 and summary["split"] == "synthetic"
    assert summary["bins"]["metric"]["0-10"]["num_images"] == 0
    assert summary["bins"]["metric"]["10-20"]["num_images"] == 2

    paths = write_results(tmp_path, summary, [a, b], rows)
    data = json.loads(paths["json"].read_text())
    assert {"metric", "median", "split", "num_images", "checkpoint", "bins"} <= set(data)
    assert set(METRIC_NAMES) <= set(data["metric"])
    assert data["bins"]["metric"]["0-10"]["abs_rel"] is None  # no pixel: null
    lines = list(csv.DictReader(paths["csv"].open()))
    assert [(r["row"], r["bin"]) for r in lines][:2] == [("metric", "all"), ("metric", "0-10")]
    per_image = list(csv.DictReader(paths["per_image"].open()))
    assert [r["name"] for r in per_image] == ["img0", "img1"]
    assert float(per_image[0]["median_ratio"]) == pytest.approx(0.5)
    table = format_table(summary)
    assert "abs_rel" in table and "metric" in table and "med: 0.750" in table


def test_rows_for_scaling():
    assert rows_for_scaling("metric") == ("metric",)
    assert rows_for_scaling("camera-height") == ("metric", "median", "camera_height")
    with pytest.raises(ValueError):
        rows_for_scaling("mean")
    assert isinstance(ImageResult(0, "x", 1).metrics, dict)
