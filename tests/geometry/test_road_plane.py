"""The road plane of matched points under a known pose (monopp.geometry.two_view)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from monopp.geometry.two_view import (
    TwoViewSettings,
    fit_road_plane,
    match_features,
    relative_pose,
    road_plane,
)
from tests.conftest import require_shared

SEQ2 = "data/kitti_odometry_clips/VisualOdometry/KITTI_sequence_2"
K_SEQ2 = np.array([[718.856, 0.0, 607.1928], [0.0, 718.856, 185.2157], [0.0, 0.0, 1.0]])
SIFT = TwoViewSettings(detector="sift", ratio=0.7, ransac_px=0.3)


@pytest.fixture
def reference():
    """Loader of one dense reference scene of ../shared/reference (skips without it)."""

    def load(name: str) -> dict:
        path = require_shared(f"reference/{name}.npz") / "reference" / f"{name}.npz"
        raw = np.load(path)
        return {
            k: raw[k].astype(np.float64) if raw[k].dtype.kind == "f" else raw[k] for k in raw.files
        }

    return load


def _homogeneous_map(H: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = np.hstack([p, np.ones((len(p), 1))]) @ H.T
    return q[:, :2] / q[:, 2:]


def _reference_matches(ref, label: str, count: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Exact target/source pixel pairs of the scene's road (``label`` 'road') or boxes.

    A static target pixel p appears in the source at H (p + u_res) (the reference's
    residual flow is defined on the homography-warped source).
    """
    labels = ref["label"]
    keep = (labels == 1) if label == "road" else (labels >= 2) & ref["covisible"]
    ys, xs = np.nonzero(keep)
    pick = rng.choice(len(ys), count, replace=False)
    target = np.stack([xs[pick], ys[pick]], axis=1).astype(np.float64)
    flow = ref["residual_flow"][:, ys[pick], xs[pick]].T.astype(np.float64)
    return target, _homogeneous_map(ref["H_src_tgt"], target + flow)


@pytest.mark.parametrize("name", ["kitti_prev", "kitti_next", "cityscapes_prev_pitch2.18"])
def test_exact_road_matches_give_the_normal_and_the_height(reference, name):
    ref = reference(name)
    rng = np.random.default_rng(0)
    target, source = _reference_matches(ref, "road", 200, rng)
    plane = fit_road_plane(target, source, ref["K"], ref["T_src_tgt"])
    assert plane is not None and plane.inliers == 200
    np.testing.assert_allclose(plane.normal, ref["normal"], atol=1e-6)
    assert 1.0 / plane.inverse_height == pytest.approx(float(ref["height"]), rel=1e-6)
    true_pitch = np.degrees(np.arcsin(ref["normal"][2]))
    assert plane.pitch_deg == pytest.approx(true_pitch, abs=1e-4)
    assert plane.roll_deg == pytest.approx(0.0, abs=1e-4)
    # a unit translation: the same normal, the height in units of the pose's length
    T = ref["T_src_tgt"].copy()
    length = np.linalg.norm(T[:3, 3])
    T[:3, 3] /= length
    unit = fit_road_plane(target, source, ref["K"], T)
    np.testing.assert_allclose(unit.normal, ref["normal"], atol=1e-6)
    assert unit.inverse_height == pytest.approx(length / float(ref["height"]), rel=1e-6)


def test_noise_and_box_points_are_tolerated(reference):
    ref = reference("cityscapes_prev_pitch2.18")
    rng = np.random.default_rng(1)
    road_t, road_s = _reference_matches(ref, "road", 300, rng)
    box_t, box_s = _reference_matches(ref, "box", 100, rng)  # 25% off the plane
    target = np.concatenate([road_t, box_t])
    source = np.concatenate([road_s, box_s]) + rng.normal(0.0, 0.3, (400, 2))
    plane = fit_road_plane(target, source, ref["K"], ref["T_src_tgt"])
    assert plane is not None
    assert 280 <= plane.inliers < 330  # the road points, few of the boxes'
    # measured: 0.02 deg of pitch, 0.2% of height with 0.3 px of noise
    angle = np.degrees(np.arccos(np.clip(plane.normal @ ref["normal"], -1, 1)))
    assert angle < 0.15
    assert 1.0 / plane.inverse_height == pytest.approx(float(ref["height"]), rel=0.02)


def test_too_few_points_or_no_motion_give_none(reference):
    ref = reference("kitti_prev")
    target, source = _reference_matches(ref, "road", 30, np.random.default_rng(2))
    assert fit_road_plane(target[:10], source[:10], ref["K"], ref["T_src_tgt"]) is None
    still = np.eye(4)
    assert fit_road_plane(target, source, ref["K"], still) is None
    with pytest.raises(ValueError, match="4x4"):
        fit_road_plane(target, source, ref["K"], np.eye(3))
    with pytest.raises(ValueError, match="30 target and 29 source"):
        fit_road_plane(target, source[:29], ref["K"], ref["T_src_tgt"])


def test_real_kitti_road_lies_a_camera_height_below():
    """With KITTI_sequence_2's metric GT poses, the features' road plane is 1.65 m down."""
    root = require_shared(SEQ2) / SEQ2
    poses = np.loadtxt(root / "poses.txt").reshape(-1, 3, 4)
    files = sorted((root / "image_l").glob("*.png"))
    heights, pitches, two_view = [], [], []
    for i in range(0, 10, 2):
        a, b = (np.asarray(Image.open(files[k]).convert("L")) for k in (i + 1, i))
        world_a, world_b = np.eye(4), np.eye(4)
        world_a[:3], world_b[:3] = poses[i + 1], poses[i]
        G = np.linalg.inv(world_b) @ world_a  # T_src_tgt: target i + 1, source i
        plane = road_plane(a, b, K_SEQ2, G, SIFT)
        assert plane is not None
        heights.append(1.0 / plane.inverse_height)
        pitches.append(plane.pitch_deg)
        T = relative_pose(a, b, K_SEQ2, SIFT)
        two_view.append(road_plane(a, b, K_SEQ2, T, SIFT).pitch_deg)
    # measured on these five pairs: heights 1.65-1.82 m (median 1.80), pitch 1.3-2.9 deg;
    # KITTI's camera is 1.65 m above the road. The two-view pose (0.03-0.08 deg of rotation
    # from the GT's) gives a pitch 0.1-0.4 deg higher.
    assert 1.5 < np.median(heights) < 1.95
    assert 0.0 < np.median(pitches) < 4.0
    assert abs(np.median(two_view) - np.median(pitches)) < 1.0


def test_matches_computed_once_give_the_same_pose_and_plane():
    """relative_pose / road_plane with a pair's match_features equal the self-matching calls."""
    root = require_shared(SEQ2) / SEQ2
    files = sorted((root / "image_l").glob("*.png"))
    a, b = (np.asarray(Image.open(files[k]).convert("L")) for k in (1, 0))
    matches = match_features(a, b, SIFT)
    assert matches is not None and matches[0].shape == matches[1].shape
    T = relative_pose(a, b, K_SEQ2, SIFT)
    assert np.array_equal(relative_pose(a, b, K_SEQ2, SIFT, matches), T)
    once = road_plane(a, b, K_SEQ2, T, SIFT, matches=matches)
    again = road_plane(a, b, K_SEQ2, T, SIFT)
    assert once is not None and np.array_equal(once.normal, again.normal)
    assert (once.inverse_height, once.inliers) == (again.inverse_height, again.inliers)
    # the matches given are the ones used: read backwards (source as target) under this pose
    # they fit another plane, or none
    backwards = road_plane(a, b, K_SEQ2, T, SIFT, matches=(matches[1], matches[0]))
    assert backwards is None or not np.allclose(backwards.normal, once.normal)
