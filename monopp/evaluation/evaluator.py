"""Depth evaluation of a checkpoint (or saved disparities) on a test split, PROTOCOL.md D and E.6.

The pipeline, per test image in split order:

1. Prediction at the network size: the student's depth D (metres), kept as the disparity
   1 / D (the "scaled disparity" of the protocol, 1/100 .. 1/0.1). With post-processing the
   image and its mirror go through the network together and the two disparities are blended
   with the ramp weights of PROTOCOL D.2
   (:func:`~monopp.evaluation.predictions.post_process_disparity`). External predictions
   (``--ext-disp``) are read as such disparities, ``depth = 1 / disp``.
2. The disparity is resized bilinearly (OpenCV INTER_LINEAR) to the GT size and inverted.
3. The scored pixels (:func:`~monopp.evaluation.scoring.evaluation_mask`):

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
   possible only on eigen_benchmark, is in no bin). On a synthetic world with label maps the
   same metrics per label class (road, building, parked car, ...), each image's pixels of the
   class under the image's own scale factor, averaged over the images that show the class.

Scale-less external predictions should be scored with ``median`` or ``camera_height`` scaling;
their ``metric`` row is meaningless.

Where each part lives (this module names them together, as :mod:`monopp.evaluate` uses them):

* :mod:`monopp.evaluation.benchmarks`: the test images and GT of each split;
* :mod:`monopp.evaluation.predictions`: step 1, ``--ext-disp`` included;
* :mod:`monopp.evaluation.scoring`: steps 2-5;
* :mod:`monopp.evaluation.results`: the printed table and the result files.
"""

from monopp.evaluation.benchmarks import SPLITS, build_eval_dataset, synthetic_labels
from monopp.evaluation.predictions import (
    Prediction,
    ScaleSettings,
    load_ext_disp,
    post_process_disparity,
    post_process_weights,
    predict_disparity,
    predictions_from_model,
)
from monopp.evaluation.results import format_table, write_results
from monopp.evaluation.scoring import (
    DISTANCE_BINS,
    MAX_DEPTH,
    MIN_DEPTH,
    ROWS,
    SCALINGS,
    ImageResult,
    bin_label,
    class_names,
    evaluation_mask,
    resize_disparity,
    rows_for_scaling,
    score_image,
    score_predictions,
    summarize,
)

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
    "class_names",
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
    "synthetic_labels",
    "write_results",
]
