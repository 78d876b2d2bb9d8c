"""The two-view pose estimate (ORB or SIFT, essential matrix) against exact and real GT."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from monopp.data.synthetic import make_scene
from monopp.geometry.two_view import TwoViewPoses, TwoViewSettings, relative_pose
from tests.conftest import require_shared

SEQ2 = "data/kitti_odometry_clips/VisualOdometry/KITTI_sequence_2"
K_SEQ2 = np.array([[718.856, 0.0, 607.1928], [0.0, 718.856, 185.2157], [0.0, 0.0, 1.0]])


def errors_deg(T: np.ndarray, G: np.ndarray) -> tuple[float, float]:
    """Rotation angle between T and G, and angle between their translation directions."""
    dR = G[:3, :3].T @ T[:3, :3]
    rot = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    g = G[:3, 3] / np.linalg.norm(G[:3, 3])
    return float(rot), float(np.degrees(np.arccos(np.clip(T[:3, 3] @ g, -1, 1))))


SIFT = TwoViewSettings(detector="sift", ratio=0.7, ransac_px=0.3)  # the accurate variant


@pytest.mark.parametrize(
    "settings, bounds",
    [
        # measured: rotation error 0.06-0.21 deg, direction error 0.4-3.6 deg
        (TwoViewSettings(), (0.2, 0.5, 3.0, 8.0)),
        # measured: rotation error 0.03-0.12 deg, direction error 0.3-2.3 deg
        (SIFT, (0.15, 0.3, 1.5, 5.0)),
    ],
    ids=["orb", "sift"],
)
def test_rendered_scenes_give_the_rotation_and_direction(settings, bounds):
    rot, dirs = [], []
    for seed in range(6):
        s = make_scene(width=640, height=192, num_frames=3, seed=seed, moving_objects=0)
        images = (np.clip(s.images, 0, 1) * 255).astype(np.uint8)
        T = relative_pose(images[1], images[2], s.K, settings)  # target 1, source 2
        assert T is not None, seed
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        assert np.linalg.norm(T[:3, 3]) == pytest.approx(1.0)
        r, d = errors_deg(T, s.relative_pose(2, 1))
        rot.append(r)
        dirs.append(d)
    rot_median, rot_max, dir_median, dir_max = bounds
    assert np.median(rot) < rot_median and max(rot) < rot_max
    assert np.median(dirs) < dir_median and max(dirs) < dir_max


def test_real_kitti_turn_within_a_few_tenths_of_a_degree():
    root = require_shared(SEQ2) / SEQ2
    poses = np.loadtxt(root / "poses.txt").reshape(-1, 3, 4)
    files = sorted((root / "image_l").glob("*.png"))
    rot, dirs = [], []
    for i in range(24, 30):  # the middle of the ramp's turn, about 2 deg a frame
        a, b = (np.asarray(Image.open(files[k]).convert("RGB")) for k in (i, i + 1))
        T = relative_pose(a, b, K_SEQ2)
        assert T is not None
        world_a, world_b = np.eye(4), np.eye(4)
        world_a[:3], world_b[:3] = poses[i], poses[i + 1]
        G = np.linalg.inv(world_b) @ world_a  # T_src_tgt, target i, source i + 1
        r, d = errors_deg(T, G)
        rot.append(r)
        dirs.append(d)
    # measured on frames 24-29: rotation error 0.04-0.13 deg (the turn is 1.9-2.4 deg a
    # frame), direction error 0.4-3.1 deg; over all 100 pairs of the clip 0.08 deg median,
    # 0.22 at most, direction 1.8 deg median, 9.4 at most
    assert np.median(rot) < 0.2 and max(rot) < 0.4
    assert np.median(dirs) < 4.0 and max(dirs) < 8.0


def test_sift_is_more_accurate_than_orb_on_the_real_turn():
    root = require_shared(SEQ2) / SEQ2
    poses = np.loadtxt(root / "poses.txt").reshape(-1, 3, 4)
    files = sorted((root / "image_l").glob("*.png"))
    errors = {"orb": [], "sift": []}
    for i in range(24, 30):
        a, b = (np.asarray(Image.open(files[k]).convert("RGB")) for k in (i, i + 1))
        world_a, world_b = np.eye(4), np.eye(4)
        world_a[:3], world_b[:3] = poses[i], poses[i + 1]
        G = np.linalg.inv(world_b) @ world_a
        for name, settings in (("orb", TwoViewSettings()), ("sift", SIFT)):
            errors[name].append(errors_deg(relative_pose(a, b, K_SEQ2, settings), G))
    rot, dirs = np.array(errors["sift"]).T
    # measured on frames 24-29: SIFT rotation 0.03-0.07 deg, direction 0.3-1.3 deg (ORB:
    # 0.04-0.13 and 0.4-3.1); over the clip's 50 forward pairs SIFT's direction is within
    # 0.58 deg of the GT's at the median (ORB 1.88), 4.3 at most (ORB 9.5)
    assert np.median(rot) < 0.1 and max(rot) < 0.15
    assert np.median(dirs) < 1.0 and max(dirs) < 2.0
    orb_rot, orb_dirs = np.array(errors["orb"]).T
    assert np.median(dirs) < np.median(orb_dirs) and np.median(rot) < np.median(orb_rot)


def test_a_standstill_has_no_direction():
    s = make_scene(width=640, height=192, num_frames=3, seed=1, moving_objects=0)
    image = (np.clip(s.images[1], 0, 1) * 255).astype(np.uint8)
    assert relative_pose(image, image, s.K) is None  # no parallax: undetermined direction
    blank = np.full_like(image, 128)
    assert relative_pose(blank, blank, s.K) is None  # no features at all


def test_bad_input_is_named():
    a = np.zeros((64, 128), np.uint8)
    with pytest.raises(ValueError, match="sizes"):
        relative_pose(a, np.zeros((64, 96), np.uint8), np.eye(3))
    with pytest.raises(ValueError, match="8-bit"):
        relative_pose(a.astype(np.float32), a.astype(np.float32), np.eye(3))
    with pytest.raises(ValueError, match="detector 'surf'"):
        relative_pose(a, a, np.eye(3), TwoViewSettings(detector="surf"))


def test_the_cache_computes_each_pair_once():
    s = make_scene(width=640, height=192, num_frames=3, seed=3, moving_objects=0)
    images = (np.clip(s.images, 0, 1) * 255).astype(np.uint8)
    frames = {-1: images[0], 0: images[1], 1: images[2]}
    cache = TwoViewPoses(TwoViewSettings())
    first = cache("item", frames, s.K)
    assert set(first) == {-1, 1}
    again = cache("item", {0: None, -1: None, 1: None}, s.K)  # served from the cache
    assert all(again[o] is first[o] for o in (-1, 1))
    # a failed estimate is a NaN matrix, and is kept as well
    blank = np.full_like(images[0], 128)
    failed = cache("blank", {0: blank, 1: blank}, s.K)
    assert np.isnan(failed[1]).all()
