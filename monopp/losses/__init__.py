"""Loss terms and masks (pure functions of tensors; never the config)."""

from monopp.losses.masks import automask, certainty_mask, parallax_certainty, static_mask
from monopp.losses.photometric import (
    min_over,
    photometric_error,
    shared_target_statistics,
    ssim_error,
)
from monopp.losses.pose_prior import pose_prior_errors, pose_prior_loss
from monopp.losses.smoothness import edge_aware_smoothness
from monopp.losses.terms import (
    coarse_mono_loss,
    consistency_loss,
    homography_loss,
    masked_mean,
    mono_loss,
    pp_loss,
    residual_loss,
)

__all__ = [
    "automask",
    "certainty_mask",
    "coarse_mono_loss",
    "consistency_loss",
    "edge_aware_smoothness",
    "homography_loss",
    "masked_mean",
    "min_over",
    "mono_loss",
    "parallax_certainty",
    "photometric_error",
    "pose_prior_errors",
    "pose_prior_loss",
    "pp_loss",
    "residual_loss",
    "shared_target_statistics",
    "ssim_error",
    "static_mask",
]
