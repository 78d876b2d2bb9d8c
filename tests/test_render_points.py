"""The z-buffer point-splat renderer and the look-at pose, on closed-form scenes."""

import numpy as np
import pytest

from monopp.data.synthetic import make_scene
from monopp.utils.pointcloud import depth_to_points, look_at, render_points

F, CX, CY = 100.0, 50.0, 40.0
K = np.array([[F, 0.0, CX], [0.0, F, CY], [0.0, 0.0, 1.0]])
SIZE = (80, 100)  # height, width
BLUE, RED = (0, 0, 255), (255, 0, 0)


def _plane(z: float, colour) -> tuple[np.ndarray, np.ndarray]:
    """A 3x3 grid of points on the plane Z = z, 0.2 z apart: they project 20 px apart."""
    xs = np.array([-0.2, 0.0, 0.2]) * z
    X, Y = np.meshgrid(xs, xs, indexing="xy")
    points = np.stack([X.ravel(), Y.ravel(), np.full(9, z)], axis=1)
    return points, np.tile(np.array(colour, np.uint8), (9, 1))


def _expected_pixels(step: int) -> set[tuple[int, int]]:
    return {(int(CY) + a * step, int(CX) + b * step) for a in (-1, 0, 1) for b in (-1, 0, 1)}


def test_a_plane_of_points_lands_on_the_pixels_of_the_pinhole_model():
    points, colours = _plane(5.0, BLUE)
    image, depth = render_points(points, colours, K, np.eye(4), SIZE, background=(9, 9, 9))
    assert image.shape == (80, 100, 3) and image.dtype == np.uint8 and depth.dtype == np.float32
    drawn = {tuple(p) for p in np.argwhere(np.isfinite(depth))}
    assert drawn == _expected_pixels(20)  # u = 50 + 100 X / 5, v = 40 + 100 Y / 5
    for i, j in drawn:
        assert tuple(image[i, j]) == BLUE and depth[i, j] == pytest.approx(5.0)
    empty = ~np.isfinite(depth)
    assert (image[empty] == 9).all() and empty.sum() == 80 * 100 - 9

    # The view camera 5 m behind: T_view_points translates by +5 m along z, so z = 10 and
    # the grid shrinks to 10 px spacing around the principal point.
    pose = np.eye(4)
    pose[2, 3] = 5.0
    _, depth = render_points(points, colours, K, pose, SIZE)
    assert {tuple(p) for p in np.argwhere(np.isfinite(depth))} == _expected_pixels(10)
    assert np.nanmax(np.where(np.isfinite(depth), depth, np.nan)) == pytest.approx(10.0)


def test_the_nearest_point_wins_whatever_the_order():
    far, far_c = _plane(5.0, BLUE)
    near, near_c = _plane(3.0, RED)  # projects onto the same nine pixels, nearer
    points, colours = np.concatenate([far, near]), np.concatenate([far_c, near_c])
    rng = np.random.default_rng(0)
    for _ in range(3):
        order = rng.permutation(len(points))
        image, depth = render_points(points[order], colours[order], K, np.eye(4), SIZE)
        for i, j in _expected_pixels(20):
            assert tuple(image[i, j]) == RED and depth[i, j] == pytest.approx(3.0)


def test_splat_radius_points_behind_and_outside_the_view():
    points, colours = _plane(5.0, BLUE)
    _, depth = render_points(points, colours, K, np.eye(4), SIZE, radius=1)
    expected = {(i + a, j + b) for i, j in _expected_pixels(20) for a in (-1, 0, 1)
                for b in (-1, 0, 1)}  # fmt: skip
    assert {tuple(p) for p in np.argwhere(np.isfinite(depth))} == expected
    # Behind the camera, at the camera, and far outside the image: nothing is drawn.
    others = np.array([[0.0, 0.0, -5.0], [0.0, 0.0, 0.0], [100.0, 0.0, 1.0], [np.nan, 0, 5]])
    image, depth = render_points(others, None, K, np.eye(4), SIZE, radius=2)
    assert not np.isfinite(depth).any() and (image == 0).all()
    # A point on the image border splats only inside.
    _, depth = render_points(np.array([[-0.5, -0.4, 1.0]]), None, K, np.eye(4), SIZE, radius=1)
    assert {tuple(p) for p in np.argwhere(np.isfinite(depth))} == {(0, 0), (0, 1), (1, 0), (1, 1)}


def test_look_at_poses():
    assert np.allclose(look_at((0, 0, 0), (0, 0, 7)), np.eye(4))
    eye, target = np.array([0.0, -6.0, -8.0]), np.array([0.0, 1.65, 15.0])
    T = look_at(eye, target)
    R, t = T[:3, :3], T[:3, 3]
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R @ eye + t, 0)  # the eye is the view's centre
    aim = R @ target + t
    assert np.allclose(aim[:2], 0) and aim[2] == pytest.approx(np.linalg.norm(target - eye))
    # Looking down from above: a point below the target appears lower in the image (+v).
    below = R @ (target + [0, 1, 0]) + t
    assert below[1] > 0
    with pytest.raises(ValueError):
        look_at((0, 0, 0), (0, 0, 0))
    with pytest.raises(ValueError):
        look_at((0, 0, 0), (0, 5, 0))


def test_a_road_seen_from_above_fills_the_lower_half_and_keeps_its_colours():
    scene = make_scene(width=128, height=64, num_frames=1, seed=1)
    image = (scene.images[0] * 255).round().astype(np.uint8)
    cloud = depth_to_points(scene.depths[0], scene.K, image, max_range=40.0)
    pose = look_at((0.0, -8.0, -10.0), (0.0, scene.height, 15.0))
    view, depth = render_points(cloud.points, cloud.colors, K, pose, SIZE, radius=1)
    drawn = np.isfinite(depth)
    assert drawn[SIZE[0] // 2 :].mean() > 0.3  # the road ahead, seen from above
    colours = {tuple(c) for c in cloud.colors}
    assert all(tuple(c) in colours for c in view[drawn][::50])
    with pytest.raises(ValueError):
        render_points(cloud.points, cloud.colors[:5], K, pose, SIZE)
