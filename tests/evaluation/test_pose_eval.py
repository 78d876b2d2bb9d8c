"""Odometry metrics on trajectories with known answers."""

import math

import numpy as np
import pytest

from monopp.data.synthetic import make_scene
from monopp.evaluation.pose import (
    evaluate_trajectory,
    relative_poses,
    segment_errors,
    snippet_ate,
    snippet_ates,
    snippet_positions,
    trajectory_errors,
    trajectory_from_relative,
)


def _scaled(T_next_prev, factor):
    out = T_next_prev.copy()
    out[:, :3, 3] *= factor
    return out


@pytest.fixture(scope="module")
def gt_poses():
    # A rendered drive: camera-to-world poses with yaw, sway and a non-identity first pose.
    return make_scene(width=16, height=8, num_frames=9, seed=4).poses


def test_snippet_ate_by_hand():
    gt = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    pred = np.array([[5.0, 5, 5], [7.0, 5, 5]])  # moved onto gt[0], then twice as far
    assert snippet_ate(gt, pred, align_scale=True) == pytest.approx(0.0)
    # sqrt(0 + 1^2) / 2 frames (the community formula divides the root by L).
    assert snippet_ate(gt, pred, align_scale=False) == pytest.approx(0.5)
    three = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 1, 0]])
    off = three + np.array([[0, 0, 0], [0, 0.3, 0], [0, 0, 0.4]])
    assert snippet_ate(three, off, align_scale=False) == pytest.approx(0.5 / 3)


def test_relative_round_trip(gt_poses):
    rel = relative_poses(gt_poses)
    assert rel.shape == (8, 4, 4)
    chained = trajectory_from_relative(rel)
    expected = np.linalg.inv(gt_poses[0])[None] @ gt_poses
    assert np.allclose(chained, expected, atol=1e-9)
    pos = snippet_positions(rel, 2, 5)
    assert np.allclose(pos[0], 0.0)
    assert np.allclose(pos, (np.linalg.inv(gt_poses[2]) @ gt_poses[2:7])[:, :3, 3], atol=1e-9)


def test_gt_against_gt_and_twice_gt(gt_poses):
    rel = relative_poses(gt_poses)
    assert np.allclose(snippet_ates(gt_poses, rel, 5, True), 0.0, atol=1e-9)
    assert np.allclose(snippet_ates(gt_poses, rel, 5, False), 0.0, atol=1e-9)
    doubled = _scaled(rel, 2.0)
    aligned = snippet_ates(gt_poses, doubled, 5, True)
    unaligned = snippet_ates(gt_poses, doubled, 5, False)
    assert aligned.shape == unaligned.shape == (5,)
    assert np.allclose(aligned, 0.0, atol=1e-9)
    # Twice the translation: the error at each frame is the GT position itself.
    for i, value in enumerate(unaligned):
        g = snippet_positions(rel, i, 5)
        assert value == pytest.approx(math.sqrt(np.sum(g**2)) / 5)
    assert unaligned.min() > 0.1

    result = evaluate_trajectory(gt_poses, doubled)
    assert result["num_snippets"] == 5 and result["ate_aligned"]["mean"] == pytest.approx(0)
    traj = result["trajectory"]
    assert traj["scale"] == pytest.approx(0.5)
    assert traj["ate_rmse_scaled"] == pytest.approx(0.0, abs=1e-9)
    g = (np.linalg.inv(gt_poses[0]) @ gt_poses)[:, :3, 3]
    assert traj["ate_rmse"] == pytest.approx(math.sqrt(np.mean(np.sum(g**2, axis=1))))
    assert traj["final_error"] == pytest.approx(np.linalg.norm(g[-1]))
    assert traj["segments"] is None  # far shorter than 100 m


def test_segment_errors_on_a_straight_line():
    poses = np.tile(np.eye(4), (301, 1, 1))
    poses[:, 2, 3] = np.arange(301.0)  # 1 m per frame along z
    pred = trajectory_from_relative(_scaled(relative_poses(poses), 1.1))
    seg = segment_errors(poses, pred, lengths=(100.0, 200.0), step=10)
    assert seg["translation_pct"] == pytest.approx(10.0)
    assert seg["rotation_deg_per_100m"] == pytest.approx(0.0, abs=1e-9)
    assert seg["num_segments"] == 21 + 11  # starts 0..200 for 100 m, 0..100 for 200 m
    assert trajectory_errors(poses, relative_poses(poses))["segments"]["translation_pct"] == (
        pytest.approx(0.0, abs=1e-9)
    )


def test_shape_errors(gt_poses):
    with pytest.raises(ValueError):
        snippet_ates(gt_poses, relative_poses(gt_poses)[:-1])
    with pytest.raises(ValueError):
        snippet_ate(np.zeros((3, 3)), np.zeros((2, 3)))
