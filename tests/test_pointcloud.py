"""Point clouds from depth, PLY files, the mm depth PNG and the camera-height estimate."""

import math

import numpy as np
import pytest
import torch

from monopp.data.synthetic import make_scene
from monopp.deploy.outputs import depth_to_png_mm
from monopp.deploy.run import estimate_camera_height, height_statistics
from monopp.geometry import Intrinsics, road_normal
from monopp.utils.pointcloud import depth_to_points, read_ply, write_ply

ROAD = 1


@pytest.fixture(scope="module")
def scene():
    return make_scene(
        width=160, height=96, num_frames=1, seed=3, camera_height=1.4, pitch_deg=2.0, roll_deg=1.0
    )


def test_road_points_lie_on_the_road_plane(scene, tmp_path):
    depth, K = scene.depths[0], scene.K
    image = (scene.images[0] * 255).round().astype(np.uint8)
    cloud = depth_to_points(depth, K, image, max_range=None)
    assert len(cloud) == int((depth > 0).sum())  # every pixel with depth, sky left out
    road = scene.labels[0][cloud.rows, cloud.cols] == ROAD
    assert road.sum() > 1000
    heights = cloud.points[road].astype(np.float64) @ scene.normals[0]
    assert np.abs(heights - scene.height).max() < 1e-3
    # The points are X = D K^-1 (u, v, 1): their projection is the pixel they came from.
    proj = cloud.points.astype(np.float64) @ K.T
    assert np.allclose(proj[:, 0] / proj[:, 2], cloud.cols, atol=1e-3)
    assert np.allclose(proj[:, 1] / proj[:, 2], cloud.rows, atol=1e-3)
    assert np.array_equal(cloud.colors, image[cloud.rows, cloud.cols])
    # ... and they survive a PLY round trip (binary and ascii) on the same plane.
    for binary in (True, False):
        path = write_ply(
            tmp_path / f"road_{binary}.ply", cloud.points[road], cloud.colors[road], binary=binary
        )
        points, colors = read_ply(path)
        assert points.shape == (road.sum(), 3) and colors.dtype == np.uint8
        assert np.abs(points.astype(np.float64) @ scene.normals[0] - scene.height).max() < 1e-3
        assert np.array_equal(colors, cloud.colors[road])


def test_range_and_stride_select_pixels():
    depth = np.full((6, 8), 10.0, np.float32)
    depth[0, 0], depth[1, 1], depth[2, 2] = 0.0, np.nan, 100.0
    K = np.array([[8.0, 0, 3.5], [0, 8.0, 2.5], [0, 0, 1]])
    cloud = depth_to_points(depth, K, max_range=80.0)
    assert len(cloud) == 6 * 8 - 3  # invalid, NaN and far pixels left out
    assert len(depth_to_points(depth, K, max_range=None)) == 6 * 8 - 2
    strided = depth_to_points(depth, K, max_range=None, stride=2)
    assert set(strided.rows.tolist()) == {0, 2, 4} and set(strided.cols.tolist()) == {0, 2, 4, 6}
    assert len(strided) == 3 * 4 - 1  # (0, 0) has no depth; (1, 1) is off the grid
    assert cloud.colors is None
    with pytest.raises(ValueError, match="stride"):
        depth_to_points(depth, K, stride=0)
    with pytest.raises(ValueError, match="K must be 3x3"):
        depth_to_points(depth, K[:2])


def test_ply_header(tmp_path):
    points = np.array([[0.0, 1.0, 2.0], [3.0, -4.5, 5.25]], np.float32)
    colors = np.array([[255, 0, 10], [1, 2, 3]], np.uint8)
    path = write_ply(tmp_path / "a.ply", points, colors)
    header = path.read_bytes().split(b"end_header\n")[0].decode().splitlines()
    assert header[:2] == ["ply", "format binary_little_endian 1.0"]
    assert "element vertex 2" in header
    assert [h.split()[-1] for h in header if h.startswith("property")] == [
        "x",
        "y",
        "z",
        "red",
        "green",
        "blue",
    ]
    assert path.stat().st_size == len(b"\n".join(h.encode() for h in header)) + 12 + 2 * 15
    back, back_colors = read_ply(path)
    assert np.array_equal(back, points) and np.array_equal(back_colors, colors)
    path = write_ply(tmp_path / "b.ply", points, binary=False)
    assert read_ply(path)[1] is None and np.allclose(read_ply(path)[0], points)


def test_depth_png_is_rounded_millimetres():
    depth = np.array([[0.0, -1.0, np.nan, np.inf], [0.0004, 0.0006, 1.2345, 70.0]])
    mm = depth_to_png_mm(depth)
    assert mm.dtype == np.uint16
    assert mm.tolist() == [[0, 0, 0, 0], [0, 1, 1234, 65535]]
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.1, 65.0, (20, 30))
    assert np.array_equal(depth_to_png_mm(depth), np.rint(depth * 1000).astype(np.uint16))


def test_camera_height_estimate_of_the_true_depth_is_the_true_height(scene):
    depth = torch.from_numpy(scene.depths[0])[None, None]
    normal = torch.from_numpy(scene.normals[0])
    est = estimate_camera_height(depth, torch.from_numpy(scene.K), normal, scene.height)
    assert est.shape == (1,) and abs(est[0] - scene.height) < 1e-3
    # Scaled depth gives a scaled height (the check sees a wrong metric scale).
    est2 = estimate_camera_height(1.5 * depth, torch.from_numpy(scene.K), normal, scene.height)
    assert abs(est2[0] - 1.5 * scene.height) < 2e-3
    # The same at the training size with the scaled K (what monopp.infer does).
    small = torch.nn.functional.interpolate(depth, size=(48, 80), mode="nearest")
    K = Intrinsics(torch.from_numpy(scene.K)[None], 96, 160).scaled(48, 80).K
    normal = road_normal(math.radians(2.0), math.radians(1.0), dtype=torch.float64)
    assert abs(estimate_camera_height(small, K, normal, 1.4)[0] - 1.4) < 0.05


def test_height_statistics():
    stats = height_statistics([1.0, math.nan, 2.0, 3.0], 2.0)
    assert stats == {
        "configured": 2.0,
        "frames_with_estimate": 3,
        "mean": 2.0,
        "median": 2.0,
        "ratio_min": 0.5,
        "ratio_max": 1.5,
    }
    assert height_statistics([math.nan], 1.65)["mean"] is None
