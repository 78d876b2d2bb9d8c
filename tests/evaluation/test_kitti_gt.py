from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from conftest import require_shared

from monopp.data.images import DataError
from monopp.evaluation.kitti_gt import (
    load_gt_npz,
    load_velodyne,
    project_to_depth_map,
    save_gt_npz,
    velodyne_depth_map,
    velodyne_projection,
)

CALIB = Path("data/kitti_2011_09_26_calib/test_data/kitti/2011_09_26_calib/2011_09_26")
VELO = Path("data/kitti_frame_with_lidar/data/velodyne/0000000001.bin")

# A toy camera: LiDAR (x fwd, y left, z up) -> camera (x right, y down, z fwd), f = 10 px,
# c = (20, 10), no P[2,3] offset. A point at LiDAR (x, y, z) lands at
# u = 20 - 10 y / x, v = 10 - 10 z / x with projective depth w = x.
TOY = np.array([[20.0, -10.0, 0.0, 0.0], [10.0, 0.0, -10.0, 0.0], [1.0, 0.0, 0.0, 0.0]])


def point(u, v, depth):
    """The LiDAR point that the toy camera sees at (u, v) with depth x."""
    return [depth, (20 - u) * depth / 10, (10 - v) * depth / 10, 0.5]


def test_toy_projection_is_what_the_comment_says():
    X = np.array([[8.0, 0.8, 0.4, 1.0]])
    uvw = TOY @ X[0]
    assert np.allclose(uvw / uvw[2], [19, 9.5, 1]) and uvw[2] == 8.0


def test_round_half_even_minus_one():
    # u = 2.5 -> round 2 -> col 1; u = 3.5 -> 4 -> col 3; u = 0.5 -> 0 -> col -1 (dropped);
    # u = 1.5 -> 2 -> col 1; v likewise (rows 1, 3 and 5 for v = 2.5, 3.5, 5.5 (-> 6)).
    # The depths make every coordinate exact in binary floating point.
    pts = np.array(
        [
            point(2.5, 2.5, 10.0),
            point(3.5, 3.5, 20.0),
            point(0.5, 4.0, 40.0),
            point(1.5, 5.5, 5.0),
            point(2.49, 8.51, 10.0),
        ]
    )
    depth = project_to_depth_map(pts, TOY, (20, 40))
    assert {tuple(rc) for rc in np.argwhere(depth > 0)} == {(1, 1), (3, 3), (5, 1), (8, 1)}
    assert depth[1, 1] == 10.0 and depth[3, 3] == 20.0
    assert depth[5, 1] == 5.0 and depth[8, 1] == 10.0
    assert depth.dtype == np.float64 and depth.shape == (20, 40)


def test_duplicates_keep_the_minimum_at_the_first_points_pixel():
    # three points on one pixel (col 5, row 3): far, near, middle; the last write (7 m) would
    # win without the rule, the minimum (5 m) must
    pts = np.array([point(6.2, 4.1, 10.0), point(5.8, 3.9, 5.0), point(6.0, 4.0, 7.0)])
    depth = project_to_depth_map(pts, TOY, (20, 40))
    assert np.count_nonzero(depth) == 1 and depth[3, 5] == pytest.approx(5.0)
    # a lone point is simply written
    depth = project_to_depth_map(np.array([point(10, 12, 9.0)]), TOY, (20, 40))
    assert depth[11, 9] == pytest.approx(9.0)


def test_the_aliased_linear_index_of_the_reference():
    # index = row * (W - 1) + col - 1: pixel (r, 0) aliases pixel (r - 1, W - 1). The group's
    # minimum goes to the FIRST point's pixel; the other pixel keeps its own value.
    W = 40
    first = point(1.0, 5.0, 9.0)  # col 0, row 4
    second = point(W, 4.0, 3.0)  # col W - 1, row 3
    depth = project_to_depth_map(np.array([first, second]), TOY, (20, W))
    assert depth[4, 0] == pytest.approx(3.0) and depth[3, W - 1] == pytest.approx(3.0)
    depth = project_to_depth_map(np.array([second, first]), TOY, (20, W))
    assert depth[3, W - 1] == pytest.approx(3.0) and depth[4, 0] == pytest.approx(9.0)


def test_points_behind_the_lidar_and_vel_depth():
    P = TOY.copy()
    P[2, 3] = 0.25  # like P_rect_02[2, 3]: w = x + 0.25
    behind = [-4.0, 0.0, 0.0, 1.0]  # would project to (20, 10) with w = -3.75
    pts = np.array([point(10, 5, 8.0), behind])
    w = project_to_depth_map(pts, P, (20, 40))
    assert np.count_nonzero(w) == 1 and w[4, 9] == pytest.approx(8.25, abs=0.02)
    x = project_to_depth_map(pts, P, (20, 40), vel_depth=True)
    assert np.count_nonzero(x) == 1 and x[np.nonzero(x)][0] == pytest.approx(8.0)


def reference_depth(points, P, shape):
    """An independent, loop-based reading of PROTOCOL C.1 (vel_depth=True)."""
    velo = points[points[:, 0] >= 0].astype(np.float64)
    velo[:, 3] = 1.0
    im = (P @ velo.T).T
    im[:, :2] /= im[:, 2:3]
    im[:, 2] = velo[:, 0]
    im[:, :2] = np.round(im[:, :2]) - 1
    ok = (im[:, 0] >= 0) & (im[:, 1] >= 0) & (im[:, 0] < shape[1]) & (im[:, 1] < shape[0])
    im = im[ok]
    depth = np.zeros(shape)
    for u, v, d in im:
        depth[int(v), int(u)] = d
    index = im[:, 1] * (shape[1] - 1) + im[:, 0] - 1
    for value, count in Counter(index).items():
        if count > 1:
            group = np.where(index == value)[0]
            depth[int(im[group[0], 1]), int(im[group[0], 0])] = im[group, 2].min()
    depth[depth < 0] = 0
    return depth, int(ok.sum())


def test_real_kitti_frame_with_lidar():
    shared_dir = require_shared(
        VELO, CALIB / "calib_cam_to_cam.txt", CALIB / "calib_velo_to_cam.txt"
    )
    calib_dir = shared_dir / CALIB
    depth = velodyne_depth_map(calib_dir, shared_dir / VELO, cam=2, vel_depth=True)
    assert depth.shape == (375, 1242)  # S_rect_02
    valid = depth > 0
    reference, on_image = reference_depth(
        load_velodyne(shared_dir / VELO), velodyne_projection(calib_dir)[0], (375, 1242)
    )
    assert np.array_equal(depth, reference)
    assert on_image == 19314 and valid.sum() == 19283  # 31 pixels hit twice
    assert 5.0 < depth[valid].min() < 6.0 and 75.0 < depth.max() < 80.0
    rows, cols = np.nonzero(valid)
    # the HDL-64 looks at most ~2 deg up: the top of the image has no points, the road does
    assert rows.min() > 100 and rows.max() > 360
    assert cols.min() < 20 and cols.max() > 1220  # it spans the image width
    # camera-z depth (+P[2,3]) is smaller than LiDAR x by ~0.27 m (the LiDAR sits behind)
    z = velodyne_depth_map(calib_dir, shared_dir / VELO, cam=2, vel_depth=False)
    both = valid & (z > 0)
    assert 0.2 < np.median(depth[both] - z[both]) < 0.35


def test_calibration_problems_are_named(tmp_path):
    (tmp_path / "calib_cam_to_cam.txt").write_text("S_rect_02: 10 5\n")
    (tmp_path / "calib_velo_to_cam.txt").write_text("R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n")
    with pytest.raises(DataError, match="calib_cam_to_cam.txt has no numeric R_rect_00"):
        velodyne_projection(tmp_path)
    with pytest.raises(DataError, match="missing calibration file"):
        velodyne_projection(tmp_path / "nope")
    (tmp_path / "bad.bin").write_bytes(b"\0" * 20)
    with pytest.raises(DataError, match="not a multiple of 4"):
        load_velodyne(tmp_path / "bad.bin")


def test_npz_is_a_ragged_object_array_under_data(tmp_path):
    maps = [np.ones((375, 1242), np.float32), np.full((370, 1224), 2.0, np.float64)]
    path = save_gt_npz(tmp_path / "gt" / "gt_depths.npz", maps)
    with np.load(path, allow_pickle=True) as f:
        assert list(f.keys()) == ["data"]
        data = f["data"]
        assert data.dtype == object and data.shape == (2,)
        assert data[1].shape == (370, 1224) and data[1].dtype == np.float32
    same = save_gt_npz(tmp_path / "same.npz", [np.zeros((2, 3)), np.zeros((2, 3))])
    assert load_gt_npz(same)[0].shape == (2, 3)  # equal sizes stay a list of maps
    loaded = load_gt_npz(path)
    assert [m.shape for m in loaded] == [(375, 1242), (370, 1224)] and loaded[1][0, 0] == 2.0
