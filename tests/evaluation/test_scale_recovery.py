"""Scale recovery from the camera height on rendered scenes with exact depth."""

import pytest
import torch

from monopp.data.synthetic import make_scene
from monopp.evaluation.scale_recovery import recover_scale, scale_by_camera_height

CAMERAS = {
    "kitti": dict(camera_height=1.65),
    "cityscapes": dict(camera_height=1.22, pitch_deg=2.18),
}


def _scene(camera: str, seed: int = 2):
    s = make_scene(width=128, height=64, num_frames=1, seed=seed, **CAMERAS[camera])
    depth = torch.as_tensor(s.depths[0], dtype=torch.float32)[None, None]
    K = torch.as_tensor(s.K, dtype=torch.float32)[None]
    normal = torch.as_tensor(s.normals[0], dtype=torch.float32)[None]
    return depth, K, normal, s.height


@pytest.mark.parametrize("method", ["median", "ransac"])
@pytest.mark.parametrize("camera", list(CAMERAS))
@pytest.mark.parametrize("factor", [0.31, 2.7])
def test_scale_of_a_scaled_depth_map_within_one_percent(method, camera, factor):
    # Seed 2 has a sidewalk on a third of the flat pixels: a plane parallel to the road.
    depth, K, normal, height = _scene(camera)
    recovery = recover_scale(depth * factor, K, normal, height, method=method)
    assert recovery.scale.shape == (1,)
    assert float(recovery.scale) * factor == pytest.approx(1.0, rel=0.01)
    assert float(recovery.estimated_height) == pytest.approx(factor * height, rel=0.01)
    assert not bool(recovery.fallback) and int(recovery.num_pixels) > 100


def test_batch_and_rescaled_depth():
    depth, K, normal, height = _scene("kitti")
    batch = torch.cat([depth * 0.5, depth * 4.0])
    metric, recovery = scale_by_camera_height(batch, K.expand(2, 3, 3), normal.expand(2, 3), height)
    assert torch.allclose(recovery.scale, torch.tensor([2.0, 0.25]), rtol=1e-3)
    valid = depth[0] > 0
    for i in range(2):
        assert torch.allclose(metric[i][valid], depth[0][valid], rtol=1e-3)


def test_no_flat_road_falls_back_to_the_trapezoid():
    # A wall facing the camera: no pixel's normal is near the road normal.
    _, K, normal, height = _scene("kitti")
    wall = torch.full((1, 1, 64, 128), 7.0)
    recovery = recover_scale(wall, K, normal, height)
    assert bool(recovery.fallback)
    assert torch.isfinite(recovery.scale).all()
