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

from monopp.geometry.normals import in_trapezoid

__all__ = [
    "RoadPlane",
    "TwoViewSettings",
    "TwoViewPoses",
    "fit_road_plane",
    "match_features",
    "relative_pose",
    "road_plane",
]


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


def _matches(a: np.ndarray, b: np.ndarray, settings: TwoViewSettings):
    """Matched pixel positions (pa in ``a``, pb in ``b``; N x 2) kept by the ratio test."""
    import cv2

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
    return pa, pb


def match_features(
    target, source, settings: TwoViewSettings = TwoViewSettings()
) -> tuple[np.ndarray, np.ndarray] | None:
    """One pair's feature matches: (target positions, source positions), N x 2 pixels each.

    Detection (``settings.detector``, ``settings.features``) and Lowe's ratio test
    (``settings.ratio``); None when fewer than ``settings.min_inliers`` matches survive.
    The result can be passed to :func:`relative_pose` and :func:`road_plane` (``matches=``)
    so that a pair's features are detected once.

    Args:
        target: The target frame (H x W grey or H x W x 3 RGB, uint8; a PIL image works).
        source: The source frame, same size.
        settings: Detector, feature count and ratio.
    """
    a, b = _grey(target), _grey(source)
    if a.shape != b.shape:
        raise ValueError(f"two-view matches: frames of sizes {a.shape} and {b.shape}")
    return _matches(a, b, settings)


def relative_pose(
    target,
    source,
    K: np.ndarray,
    settings: TwoViewSettings = TwoViewSettings(),
    matches: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray | None:
    """T_src_tgt (4x4, unit translation) between two frames, or None where unreliable.

    Args:
        target: The target frame (H x W grey or H x W x 3 RGB, uint8; a PIL image works).
        source: The source frame, same size.
        K: 3x3 pixel intrinsics of these frames.
        settings: Feature count, inlier and parallax gates, RANSAC threshold.
        matches: this pair's :func:`match_features` result, when already computed (the
            frames are then not searched again).

    Returns:
        None when too few matches or inliers survive, or the median parallax of the inliers
        is below ``settings.min_parallax_px`` (standstill: the direction is undetermined).
    """
    import cv2

    K = np.asarray(K, dtype=np.float64)
    matched = match_features(target, source, settings) if matches is None else matches
    if matched is None:
        return None
    pa, pb = matched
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


@dataclass(frozen=True)
class RoadPlane:
    """The road plane that best carries one pair's matches (:func:`road_plane`).

    Attributes:
        normal: (3,) unit road normal in the target camera frame, pointing from the camera
            towards the road (N.X = h on the road; the convention of
            :func:`monopp.geometry.road_normal`).
        inverse_height: 1 / h in the units of the pose's translation: with a unit two-view
            translation the ratio (length / height), with a metric pose 1 / metres.
        pitch_deg: asin(N_z), positive = camera looks down.
        roll_deg: atan2(N_x, N_y).
        inliers: Matches within the threshold of the plane's homography.
        candidates: Matches inside the road region the fit started from.
    """

    normal: np.ndarray
    inverse_height: float
    pitch_deg: float
    roll_deg: float
    inliers: int
    candidates: int


def fit_road_plane(
    target_px: np.ndarray,
    source_px: np.ndarray,
    K: np.ndarray,
    T_src_tgt: np.ndarray,
    threshold_px: float = 1.0,
    min_matches: int = 20,
    iterations: int = 300,
    seed: int = 0,
) -> RoadPlane | None:
    """The plane N.X = h that carries matched points from the target to the source camera.

    For points on the plane of the target camera, X_src = R X_tgt + t (N.X_tgt) / h: in
    normalised coordinates x_src ~ R x_tgt + t (m . x_tgt) with m = N / h, two equations a
    match, linear in m. RANSAC on three matches, then least squares on the inliers
    (reprojection error in the source below ``threshold_px``), three times. The direction of m
    is the normal whatever the length of t (scale-free); its length is 1 / h in t's units.

    Args:
        target_px: N x 2 pixel positions in the target frame (x right, y down).
        source_px: N x 2 pixel positions of the same points in the source frame.
        K: 3x3 pixel intrinsics.
        T_src_tgt: 4x4 pose of the pair (x_src = R x_tgt + t), unit or metric translation.
        threshold_px: RANSAC inlier threshold (source pixels).
        min_matches: Fewest matches, and fewest inliers, of an accepted fit.
        iterations: RANSAC samples.
        seed: Seed of the RANSAC samples (the same matches give the same plane).

    Returns:
        None when there are fewer than ``min_matches`` matches or inliers, the translation is
        zero, or the plane is behind the camera (m . x <= 0 on the inliers' median ray).
    """
    T = np.asarray(T_src_tgt, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"road plane: T_src_tgt must be a finite 4x4 pose, got shape {T.shape}")
    pa = np.asarray(target_px, dtype=np.float64).reshape(-1, 2)
    pb = np.asarray(source_px, dtype=np.float64).reshape(-1, 2)
    if pa.shape != pb.shape:
        raise ValueError(f"road plane: {len(pa)} target and {len(pb)} source points")
    R, t = T[:3, :3], T[:3, 3]
    n = len(pa)
    if np.linalg.norm(t) < 1e-9 or n < max(min_matches, 3):
        return None
    K = np.asarray(K, dtype=np.float64)
    ones = np.ones((n, 1))
    xt = np.hstack([pa, ones]) @ np.linalg.inv(K).T
    xs = np.hstack([pb, ones]) @ np.linalg.inv(K).T
    u = xt @ R.T
    # x_s (u_z + t_z w) = u_x + t_x w with w = m . x_t, and the same for y
    A = np.concatenate([(xs[:, :1] * t[2] - t[0]) * xt, (xs[:, 1:2] * t[2] - t[1]) * xt])
    rhs = np.concatenate([u[:, 0] - xs[:, 0] * u[:, 2], u[:, 1] - xs[:, 1] * u[:, 2]])

    def error_px(m: np.ndarray) -> np.ndarray:
        p = (u + np.outer(xt @ m, t)) @ K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            err = np.linalg.norm(p[:, :2] / p[:, 2:3] - pb, axis=1)
        return np.where(np.isfinite(err), err, np.inf)

    def solve(rows: np.ndarray) -> np.ndarray:
        both = np.concatenate([rows, rows + n])
        return np.linalg.lstsq(A[both], rhs[both], rcond=None)[0]

    rng = np.random.default_rng(seed)
    best = None
    for _ in range(iterations):
        inliers = error_px(solve(rng.choice(n, 3, replace=False))) < threshold_px
        if best is None or inliers.sum() > best.sum():
            best = inliers
    m = None
    for _ in range(3):  # refit on the inliers, then re-select them
        if best.sum() < 3:
            return None
        m = solve(np.flatnonzero(best))
        best = error_px(m) < threshold_px
    if best.sum() < min_matches or float(np.median(xt[best] @ m)) <= 0:
        return None
    inverse_height = float(np.linalg.norm(m))
    normal = m / inverse_height
    return RoadPlane(
        normal=normal,
        inverse_height=inverse_height,
        pitch_deg=float(np.degrees(np.arcsin(np.clip(normal[2], -1, 1)))),
        roll_deg=float(np.degrees(np.arctan2(normal[0], normal[1]))),
        inliers=int(best.sum()),
        candidates=n,
    )


def road_plane(
    target,
    source,
    K: np.ndarray,
    T_src_tgt: np.ndarray,
    settings: TwoViewSettings = TwoViewSettings(),
    trapezoid: tuple[float, ...] = (0.55, 0.35, 0.65, 1.0, 0.0, 1.0),
    threshold_px: float = 1.0,
    min_matches: int = 20,
    matches: tuple[np.ndarray, np.ndarray] | None = None,
) -> RoadPlane | None:
    """The road plane of one pair's feature matches inside ``trapezoid``, given its pose.

    The matches of :func:`relative_pose` (``settings``) whose target position lies in the
    trapezoid (normalised, as :func:`monopp.geometry.normals.trapezoid_mask`) go to
    :func:`fit_road_plane`. With the pair's two-view pose (unit translation) the normal is a
    scale-free estimate of the camera's pitch and roll against the road. ``matches``: the
    pair's :func:`match_features` result when already computed.
    """
    height, width = _grey(target).shape
    matched = match_features(target, source, settings) if matches is None else matches
    if matched is None:
        return None
    pa, pb = matched
    x, y = (pa[:, 0] + 0.5) / width, (pa[:, 1] + 0.5) / height  # OpenCV: 0 = first centre
    inside = in_trapezoid(x, y, trapezoid)
    return fit_road_plane(pa[inside], pb[inside], K, T_src_tgt, threshold_px, min_matches)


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
