"""Two-view relative pose from matched features: the rotation and the direction of travel.

A classical estimate that needs no training: ORB or SIFT features in the two native-size
frames, brute-force matches (Hamming for ORB, L2 for SIFT) kept by Lowe's ratio test, the
essential matrix by RANSAC (``cv2.findEssentialMat``) and its decomposition
(``cv2.recoverPose``). It gives the rotation and the translation's direction, not its length:
the essential matrix is scale-free, so the metric length still comes from the road homography
and the camera height (L_homo).

Why monopp has it: a pose network trained from scratch on a short turning clip does not find
the turn (README "Real video": on KITTI_sequence_2 it under-finds the rotation 4-5x and runs
backwards or collapses, depending on the seed), while this estimate is within about 0.1 deg
of the ground-truth rotation on the same frames. ``schedule.<stage>.prior`` uses it as a
prior on the pose net's rotation and direction (:func:`monopp.losses.pose_prior_loss`).

Conventions: ``T_src_tgt`` maps points from the target camera to the source camera (the
convention of ``Batch.poses_gt``); its translation has unit length.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

__all__ = ["TwoViewSettings", "TwoViewPoses", "relative_pose"]


@dataclass(frozen=True)
class TwoViewSettings:
    """Parameters of :func:`relative_pose`.

    Attributes:
        detector: "orb" (fast: 0.06 s a 1241x376 frame) or "sift" (0.35-0.4 s a frame; on
            KITTI_sequence_2's 50 pairs its direction of travel is within 0.58 deg of the GT's
            at the median against ORB's 1.88, its rotation within 0.05 deg against 0.09, and
            it has no sideways bias: ORB's direction sits 0.8 deg to the left on average).
        features: Features detected per frame (the strongest ones).
        ratio: Lowe's ratio test: a match is kept when its Hamming distance is below this
            fraction of the second-best candidate's.
        min_inliers: Fewest RANSAC inliers of an accepted estimate.
        min_parallax_px: Smallest median displacement (pixels, native size) of the inliers:
            below it the frames barely moved and the direction of travel is undetermined.
        ransac_px: RANSAC threshold of the epipolar error, in native pixels.
    """

    detector: str = "orb"
    features: int = 3000
    ratio: float = 0.75
    min_inliers: int = 50
    min_parallax_px: float = 1.0
    ransac_px: float = 0.5


def _grey(image) -> np.ndarray:
    array = np.asarray(image)
    if array.ndim == 3:
        import cv2

        array = cv2.cvtColor(np.ascontiguousarray(array[..., :3]), cv2.COLOR_RGB2GRAY)
    if array.dtype != np.uint8:
        raise ValueError(f"two-view pose needs 8-bit images, got {array.dtype}")
    return np.ascontiguousarray(array)


def relative_pose(
    target, source, K: np.ndarray, settings: TwoViewSettings = TwoViewSettings()
) -> np.ndarray | None:
    """T_src_tgt (4x4, unit translation) between two frames, or None where unreliable.

    Args:
        target: The target frame (H x W grey or H x W x 3 RGB, uint8; a PIL image works).
        source: The source frame, same size.
        K: 3x3 pixel intrinsics of these frames.
        settings: Feature count, inlier and parallax gates, RANSAC threshold.

    Returns:
        None when too few matches or inliers survive, or the median parallax of the inliers
        is below ``settings.min_parallax_px`` (standstill: the direction is undetermined).
    """
    import cv2

    a, b = _grey(target), _grey(source)
    if a.shape != b.shape:
        raise ValueError(f"two-view pose: frames of sizes {a.shape} and {b.shape}")
    K = np.asarray(K, dtype=np.float64)
    if settings.detector == "orb":
        detector, norm = cv2.ORB_create(settings.features), cv2.NORM_HAMMING
    elif settings.detector == "sift":
        detector, norm = cv2.SIFT_create(settings.features), cv2.NORM_L2
    else:
        raise ValueError(f"two-view pose: detector {settings.detector!r}, expected 'orb' or 'sift'")
    ka, da = detector.detectAndCompute(a, None)
    kb, db = detector.detectAndCompute(b, None)
    if da is None or db is None or len(ka) < settings.min_inliers or len(kb) < 2:
        return None
    pairs = cv2.BFMatcher(norm).knnMatch(da, db, k=2)
    matches = [
        p[0] for p in pairs if len(p) == 2 and p[0].distance < settings.ratio * p[1].distance
    ]
    if len(matches) < settings.min_inliers:
        return None
    pa = np.float64([ka[m.queryIdx].pt for m in matches])
    pb = np.float64([kb[m.trainIdx].pt for m in matches])
    if np.median(np.linalg.norm(pa - pb, axis=1)) < settings.min_parallax_px:
        return None  # a standstill (the five-point solver fails on identical points)
    try:
        E, inliers = cv2.findEssentialMat(pa, pb, K, cv2.RANSAC, 0.999, settings.ransac_px)
        if E is None or E.shape != (3, 3):  # several solutions stacked: ambiguous
            return None
        count, R, t, mask = cv2.recoverPose(E, pa, pb, K, mask=inliers)
    except cv2.error:  # degenerate point sets
        return None
    keep = mask.ravel() > 0
    if count < settings.min_inliers:
        return None
    parallax = np.median(np.linalg.norm(pa[keep] - pb[keep], axis=1))
    if parallax < settings.min_parallax_px:
        return None
    T = np.eye(4)
    T[:3, :3] = R  # x_src = R x_tgt + t
    T[:3, 3] = t.ravel() / np.linalg.norm(t)
    return T


class TwoViewPoses:
    """Per-sample two-view poses, computed once per (sample, source) and kept.

    Args:
        settings: The estimate's parameters.

    Calling it with a sample's key, its native frames {offset: image} (offset 0 the target)
    and native K gives {offset: 4x4 T_src_tgt}, NaN-filled where :func:`relative_pose`
    returned None. A dataset holds one; a data-loader worker fills its own copy.
    """

    def __init__(self, settings: TwoViewSettings = TwoViewSettings()):
        self.settings = settings
        self._cache: dict[tuple[str, int], np.ndarray] = {}

    def __call__(self, key: str, frames: Mapping[int, object], K) -> dict[int, np.ndarray]:
        """{offset: 4x4 T_src_tgt} of the sources of ``frames`` (NaN-filled where none).

        ``K``: the frames' 3x3 intrinsics (array or CPU tensor).
        """
        K = np.asarray(K, dtype=np.float64)
        out = {}
        for offset, image in frames.items():
            if offset == 0:
                continue
            cached = self._cache.get((key, offset))
            if cached is None:
                T = relative_pose(frames[0], image, K, self.settings)
                cached = np.full((4, 4), np.nan) if T is None else T
                self._cache[(key, offset)] = cached
            out[offset] = cached
        return out
