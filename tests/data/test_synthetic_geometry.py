"""The synthetic world is photometrically and geometrically consistent with monopp.geometry."""

import numpy as np
import pytest
import torch

from monopp.data.synthetic import make_scene
from monopp.geometry import (
    Intrinsics,
    backproject,
    flat_area_mask,
    homography,
    project,
    transform_points,
    warp_with_depth,
    warp_with_homography,
)


def tensors(scene, k):
    img = torch.as_tensor(scene.images[k], dtype=torch.float64).permute(2, 0, 1)[None]
    depth = torch.as_tensor(scene.depths[k], dtype=torch.float64)[None, None]
    return img, depth


def covisible(scene, tgt, src):
    """Target pixels whose point the source sees unoccluded (depth test against the source)."""
    h, w = scene.depths.shape[1:]
    K = torch.as_tensor(scene.K)[None]
    T = torch.as_tensor(scene.relative_pose(src, tgt))[None]
    _, depth_t = tensors(scene, tgt)
    _, depth_s = tensors(scene, src)
    pts = transform_points(T, backproject(depth_t, Intrinsics(K, h, w).inverse))
    q, z = project(pts, K)
    sampled, inside = warp_with_depth(depth_s, depth_t, T, K)
    agree = (sampled - z).abs() < 0.03 * z
    return inside & agree & (depth_t > 0)


@pytest.mark.parametrize(
    "camera", [dict(), dict(camera_height=1.22, pitch_deg=2.18), dict(roll_deg=1.5, pitch_deg=1.0)]
)
def test_gt_depth_and_pose_reproduce_the_target(camera):
    scene = make_scene(
        width=256, height=96, num_frames=3, seed=2, moving_objects=3, lead_car=True, **camera
    )
    target, depth = tensors(scene, 1)
    K = torch.as_tensor(scene.K)[None]
    dynamic = torch.as_tensor(scene.dynamic_masks[1])[None, None]
    for src in (0, 2):
        source, _ = tensors(scene, src)
        T = torch.as_tensor(scene.relative_pose(src, 1))[None]
        warped, valid = warp_with_depth(source, depth, T, K)
        err = (warped - target).abs().mean(dim=1, keepdim=True)
        static = valid & covisible(scene, 1, src) & ~dynamic
        moving = valid & dynamic & (depth > 0)
        assert static.sum() > 5000 and moving.sum() > 100
        assert err[static].mean().item() < 0.02
        assert err[moving].mean().item() > 1.5 * err[static].mean().item()


def road_error(scene, src, scale):
    """Mean |I_w - I_t| on co-visible road pixels with the translation scaled by ``scale``."""
    target, _ = tensors(scene, 1)
    source, _ = tensors(scene, src)
    K = torch.as_tensor(scene.K)[None]
    normal = torch.as_tensor(scene.normals[1])[None]
    road = torch.as_tensor(scene.labels[1] == 1)[None, None]
    T = torch.as_tensor(scene.relative_pose(src, 1))[None].clone()
    T[:, :3, 3] *= scale
    warped, valid = warp_with_homography(source, homography(K, T, normal, scene.height))
    region = valid & road & covisible(scene, 1, src)
    return (warped - target).abs().mean(dim=1, keepdim=True)[region].mean().item()


def test_road_homography_aligns_the_road_and_a_wrong_scale_does_not():
    scene = make_scene(width=640, height=192, num_frames=3, seed=4)
    for src in (0, 2):
        exact = road_error(scene, src, 1.0)
        assert exact < 0.02
        # The signal that makes the pose metric: 10% too long or too short is measurably worse.
        assert (
            road_error(scene, src, 1.1) > 1.2 * exact and road_error(scene, src, 0.9) > 1.2 * exact
        )


def test_flat_mask_of_gt_depth_is_the_road():
    scene = make_scene(width=256, height=96, num_frames=1, seed=1)
    _, depth = tensors(scene, 0)
    K = torch.as_tensor(scene.K)[None]
    normal = torch.as_tensor(scene.normals[0])[None]
    flat = flat_area_mask(depth, K, normal, scene.height)[0, 0].numpy()
    labels = scene.labels[0]
    assert flat.sum() > 1000
    # Road, plus sidewalk tops (0.15 m high) where gamma = 0.15 / D < 0.05, i.e. beyond 3 m:
    # the paper's mask cannot tell them apart. Never a wall, a car or a pole.
    assert (labels[flat] == 1).mean() > 0.75
    assert np.isin(labels[flat], [1, 2]).all()
    depth_np = scene.depths[0]
    assert (depth_np[flat & (labels == 2)] > 3.0 - 1e-6).all()
