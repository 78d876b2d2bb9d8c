"""Tests of the synthetic world (monopp.data.synthetic): exact geometry, motion, files, CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from monopp.data import synthetic as syn

REPO = Path(__file__).resolve().parents[2]
W, H = 128, 64

CAMERAS = {
    "kitti": dict(pitch_deg=0.0, roll_deg=0.0, camera_height=1.65),
    "cityscapes": dict(pitch_deg=2.18, roll_deg=0.0, camera_height=1.22),
    "rolled": dict(pitch_deg=1.5, roll_deg=2.0, camera_height=1.4),
}


def expected_normal(pitch_deg: float, roll_deg: float) -> np.ndarray:
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    return np.array([math.cos(p) * math.sin(r), math.cos(p) * math.cos(r), math.sin(p)])


def rays(K: np.ndarray, height: int, width: int) -> np.ndarray:
    """K^-1 (u, v, 1) for every pixel, [H, W, 3], pixel centres at integers."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)


def camera_points(scene: syn.SyntheticScene, k: int) -> np.ndarray:
    return scene.depths[k][..., None] * rays(scene.K, *scene.image_size)


def world_points(scene: syn.SyntheticScene, k: int) -> np.ndarray:
    pose = scene.poses[k]
    return camera_points(scene, k) @ pose[:3, :3].T + pose[:3, 3]


@pytest.fixture(scope="module", params=list(CAMERAS))
def camera_scene(request):
    return request.param, syn.make_scene(W, H, num_frames=2, seed=11, moving_objects=3,
                                         lead_car=True, **CAMERAS[request.param])


@pytest.fixture(scope="module")
def busy_scene():
    return syn.make_scene(W, H, num_frames=4, seed=5, moving_objects=6, lead_car=True)


# ---------------------------------------------------------------------------------------
# In-memory scene: exact geometry
# ---------------------------------------------------------------------------------------


def test_scene_shapes_and_dtypes(busy_scene):
    s = busy_scene
    assert s.images.shape == (4, H, W, 3) and s.images.dtype == np.float32
    assert 0.0 <= s.images.min() and s.images.max() <= 1.0
    assert s.depths.shape == (4, H, W) and s.depths.dtype == np.float64
    assert s.labels.shape == (4, H, W) and s.labels.dtype == np.uint8
    assert s.dynamic_masks.dtype == bool and s.poses.shape == (4, 4, 4)
    assert s.K.shape == (3, 3) and s.normals.shape == (4, 3)
    np.testing.assert_array_equal(s.K, [[0.58 * W, 0, 0.5 * W], [0, 1.92 * H, 0.5 * H], [0, 0, 1]])
    assert s.speeds.shape == (3,) and s.motion_states.shape == (3,)
    present = set(np.unique(s.labels).tolist())
    assert {syn.SKY, syn.ROAD, syn.SIDEWALK, syn.BUILDING, syn.MOVING_CAR} <= present


def test_road_depth_is_closed_form(camera_scene):
    name, s = camera_scene
    cam = CAMERAS[name]
    normal = expected_normal(cam["pitch_deg"], cam["roll_deg"])
    np.testing.assert_allclose(s.normal, normal, atol=1e-15)
    denom = rays(s.K, H, W) @ normal
    for k in range(s.num_frames):
        road = s.labels[k] == syn.ROAD
        assert road.mean() > 0.1
        expected = cam["camera_height"] / denom[road]
        np.testing.assert_allclose(s.depths[k][road], expected, rtol=1e-9)
        np.testing.assert_allclose(s.normals[k], normal, atol=1e-12)


def test_sky_has_no_depth(camera_scene):
    _, s = camera_scene
    sky = s.labels == syn.SKY
    assert sky[:, 0].mean() > 0.1  # the top row sees sky
    np.testing.assert_array_equal(s.depths == 0, sky)
    assert (s.depths[~sky] > 0).all() and (s.depths <= s.max_depth).all()


def test_sidewalk_and_curb_planes(camera_scene):
    name, s = camera_scene
    cam = CAMERAS[name]
    normal = expected_normal(cam["pitch_deg"], cam["roll_deg"])
    for k in range(s.num_frames):
        top = s.instances[k] == syn.INSTANCE_SIDEWALK
        assert top.any()
        heights = camera_points(s, k)[top] @ normal
        np.testing.assert_allclose(heights, cam["camera_height"] - syn.SIDEWALK_HEIGHT,
                                   rtol=1e-9)
        pts = world_points(s, k)
        for inst, x_curb in ((syn.INSTANCE_CURB_LEFT, s.curb_x[0]),
                             (syn.INSTANCE_CURB_RIGHT, s.curb_x[1])):
            face = pts[s.instances[k] == inst]
            np.testing.assert_allclose(face[:, 0], x_curb, atol=1e-9)
            assert ((face[:, 1] >= -syn.SIDEWALK_HEIGHT - 1e-9) & (face[:, 1] <= 1e-9)).all()
        walk = (s.instances[k] >= syn.INSTANCE_SIDEWALK) & (s.instances[k] < syn.FIRST_BOX_INSTANCE)
        assert (s.labels[k][walk] == syn.SIDEWALK).all()


def test_box_pixels_lie_on_their_box(busy_scene):
    s = busy_scene
    for k in range(s.num_frames):
        pts = world_points(s, k)
        boxes = s.instances[k] >= syn.FIRST_BOX_INSTANCE
        b = s.instances[k][boxes] - syn.FIRST_BOX_INSTANCE
        rel = pts[boxes] - s.box_centres[k, b]
        c, sn = np.cos(s.box_yaws[b]), np.sin(s.box_yaws[b])
        local = np.stack(
            [c * rel[:, 0] - sn * rel[:, 2], rel[:, 1], sn * rel[:, 0] + c * rel[:, 2]], axis=1)
        half = s.box_half_sizes[b]
        gap = half - np.abs(local)  # >= 0 inside, 0 on a face
        scale = np.abs(pts[boxes]).max() + 1.0
        assert (gap >= -1e-9 * scale).all()
        np.testing.assert_allclose(gap.min(axis=1), 0.0, atol=1e-9 * scale)
        np.testing.assert_array_equal(s.labels[k][boxes], s.box_labels[b])


def test_objects_stand_on_the_ground(busy_scene):
    s = busy_scene
    bottom = s.box_centres[0, :, 1] + s.box_half_sizes[:, 1]
    on_road = np.isin(s.box_labels, [syn.PARKED_CAR, syn.MOVING_CAR])
    on_walk = np.isin(s.box_labels, [syn.BUILDING, syn.POLE])
    # Car bodies touch the road; cabins sit on the bodies.
    assert np.isclose(bottom[on_road], 0.0).sum() == on_road.sum() // 2
    np.testing.assert_allclose(bottom[on_walk], -syn.SIDEWALK_HEIGHT, atol=1e-12)


def test_dynamic_mask_is_the_moving_car_label(busy_scene):
    s = busy_scene
    np.testing.assert_array_equal(s.dynamic_masks, s.labels == syn.MOVING_CAR)
    assert s.dynamic_masks.any()
    moving = np.isin(s.instances, [i for i in range(syn.FIRST_BOX_INSTANCE, 1000)
                                   if i - syn.FIRST_BOX_INSTANCE < len(s.box_labels)
                                   and s.box_labels[i - syn.FIRST_BOX_INSTANCE]
                                   == syn.MOVING_CAR])
    np.testing.assert_array_equal(moving, s.dynamic_masks)


def test_lead_car_sits_near_the_epipole(busy_scene):
    s = busy_scene
    assert len(s.lead_car_instances) == 2
    lead_boxes = np.array(s.lead_car_instances) - syn.FIRST_BOX_INSTANCE
    gaps = s.box_centres[:, lead_boxes[0], 2] - s.poses[:, 2, 3]
    np.testing.assert_allclose(gaps, gaps[0], atol=1e-9)  # exactly the ego speed
    for k in range(s.num_frames - 1):
        centre = s.source_centre(k + 1, k)  # next camera centre in frame k
        assert centre[2] > 0.5
        e = (s.K @ centre)[:2] / centre[2]
        v, u = np.nonzero(np.isin(s.instances[k], s.lead_car_instances))
        assert u.size > 20
        distance = np.hypot(u - e[0], v - e[1]).min()
        assert distance < 0.1 * H, (k, distance)


def test_rigid_mount_keeps_height_and_normal():
    s = syn.make_scene(W, H, num_frames=6, seed=2, camera_height=1.3, pitch_deg=1.0)
    np.testing.assert_array_equal(s.poses[:, 1, 3], -1.3)
    np.testing.assert_allclose(s.normals, np.tile(s.normal, (6, 1)), atol=1e-12)
    np.testing.assert_array_equal(s.poses[0, :3, 3], [0.0, -1.3, 0.0])
    for k in range(6):
        R = s.poses[k, :3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(R[1], s.normals[k], atol=1e-15)


def test_oscillation_moves_the_normal_not_the_height():
    s = syn.make_scene(W, H, num_frames=6, seed=2, oscillation_deg=1.0)
    np.testing.assert_array_equal(s.poses[:, 1, 3], -1.65)
    assert np.ptp(s.normals[:, 2]) > 1e-3
    denom = np.einsum("hwc,kc->khw", rays(s.K, H, W), s.normals)
    road = s.labels == syn.ROAD
    np.testing.assert_allclose(s.depths[road], (1.65 / denom)[road], rtol=1e-9)


def test_standstill_is_exactly_zero_motion():
    s = syn.make_scene(W, H, num_frames=12, seed=4, standstill_fraction=0.3, creep_fraction=0.2)
    states = s.motion_states
    assert (states == syn.STANDSTILL).sum() == 3 and (states == syn.CREEP).sum() == 2
    for k in range(s.num_frames - 1):
        T = s.relative_pose(k, k + 1)
        if states[k] == syn.STANDSTILL:
            np.testing.assert_array_equal(s.poses[k], s.poses[k + 1])
            assert np.all(T[:3, 3] == 0.0)
            np.testing.assert_array_equal(s.images[k], s.images[k + 1])  # static world
        else:
            assert np.linalg.norm(T[:3, 3]) >= s.speeds[k] > 0
    creep = s.speeds[states == syn.CREEP]
    assert ((creep >= 0.02) & (creep <= 0.1)).all()


def test_cruise_speed_in_range_and_forward():
    for seed in range(4):
        s = syn.make_scene(16, 8, num_frames=5, seed=seed)
        assert 0.6 <= s.cruise_speed <= 1.4
        np.testing.assert_allclose(s.speeds, s.cruise_speed, rtol=0, atol=0)
        np.testing.assert_allclose(np.diff(s.poses[:, 2, 3]), s.speeds, rtol=1e-12)
        for k in range(4):
            assert s.source_centre(k + 1, k)[2] > 0  # T_z > 0 for the next frame
            assert s.source_centre(k, k + 1)[2] < 0  # T_z < 0 for the previous frame
    fixed = syn.make_scene(16, 8, num_frames=3, seed=0, speed_range=(1.0, 1.0))
    np.testing.assert_array_equal(fixed.speeds, [1.0, 1.0])


def test_relative_pose_convention(busy_scene):
    s = busy_scene
    T = s.relative_pose(2, 1)
    np.testing.assert_allclose(T, np.linalg.inv(s.poses[2]) @ s.poses[1], atol=1e-12)
    # The source centre in the target frame, T_st, is minus R^T t of T_src_tgt.
    np.testing.assert_allclose(s.source_centre(2, 1), -T[:3, :3].T @ T[:3, 3], atol=1e-12)
    same = s.relative_pose(1, 1)
    np.testing.assert_allclose(same[:3, :3], np.eye(3), atol=1e-15)
    np.testing.assert_array_equal(same[:3, 3], 0.0)


def test_determinism_and_seed():
    a = syn.make_scene(W, H, num_frames=2, seed=9, moving_objects=2)
    b = syn.make_scene(W, H, num_frames=2, seed=9, moving_objects=2)
    c = syn.make_scene(W, H, num_frames=2, seed=10, moving_objects=2)
    np.testing.assert_array_equal(a.images, b.images)
    np.testing.assert_array_equal(a.depths, b.depths)
    assert not np.array_equal(a.images, c.images)


def test_world_does_not_depend_on_image_size():
    a = syn.make_scene(64, 32, num_frames=3, seed=1, moving_objects=2)
    b = syn.make_scene(96, 48, num_frames=3, seed=1, moving_objects=2)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.box_centres, b.box_centres)


def test_supersampling_changes_colour_only():
    a = syn.make_scene(64, 32, num_frames=1, seed=3, moving_objects=2)
    b = syn.make_scene(64, 32, num_frames=1, seed=3, moving_objects=2, supersample=2)
    np.testing.assert_array_equal(a.depths, b.depths)
    np.testing.assert_array_equal(a.labels, b.labels)
    assert 0 < np.abs(a.images - b.images).mean() < 0.05


def test_brightness_jitter_is_a_global_gain():
    a = syn.make_scene(64, 32, num_frames=3, seed=3)
    b = syn.make_scene(64, 32, num_frames=3, seed=3, brightness_jitter=0.1)
    np.testing.assert_array_equal(a.brightness, 1.0)
    assert np.all(np.abs(b.brightness - 1.0) <= 0.1) and np.ptp(b.brightness) > 0
    for k in range(3):
        unclipped = (a.images[k] * b.brightness[k] < 0.999) & (a.images[k] > 0.01)
        np.testing.assert_allclose(b.images[k][unclipped],
                                   (a.images[k] * b.brightness[k])[unclipped], rtol=1e-5)


def test_textures_are_not_flat(busy_scene):
    # Photometric self-supervision needs texture: intensity varies within road pixels.
    grey = busy_scene.images[0].mean(-1)
    road = busy_scene.labels[0] == syn.ROAD
    dx = np.abs(np.diff(grey, axis=1))[road[:, 1:] & road[:, :-1]]
    assert grey[road].std() > 0.02 and dx.mean() > 0.005


# The renderer's speed (ms per frame) is measured by scripts/benchmark_synthetic.py, not here:
# a wall-clock bound in a test flakes on a loaded machine.


@pytest.mark.parametrize(
    "kwargs",
    [dict(width=0), dict(height=4), dict(camera_height=0.1), dict(pitch_deg=45.0),
     dict(standstill_fraction=1.5), dict(speed_range=(2.0, 1.0)), dict(supersample=0)],
)
def test_make_scene_rejects_bad_settings(kwargs):
    with pytest.raises(ValueError):
        syn.make_scene(**{"width": 16, "height": 8, **kwargs})


# ---------------------------------------------------------------------------------------
# Written datasets
# ---------------------------------------------------------------------------------------

KITTI_ARGS = ["--layout", "kitti", "--sequences", "2", "--frames", "5", "--width", str(W),
              "--height", str(H), "--moving-objects", "3", "--lead-car-fraction", "0",
              "--standstill-fraction", "0", "--creep-fraction", "0", "--val-sequences", "0",
              "--test-sequences", "1", "--quiet"]
CITY_ARGS = ["--layout", "cityscapes", "--sequences", "3", "--frames", "5", "--width", str(W),
             "--height", str(H), "--quiet"]


def write(out: Path, args: list[str], seed: int = 0) -> Path:
    assert syn.main(["--out", str(out), "--seed", str(seed), *args]) == 0
    return out


@pytest.fixture(scope="module")
def kitti_dir(tmp_path_factory):
    return write(tmp_path_factory.mktemp("kitti") / "data", KITTI_ARGS)


@pytest.fixture(scope="module")
def city_dir(tmp_path_factory):
    return write(tmp_path_factory.mktemp("city") / "data", CITY_ARGS)


def parse_calib(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        key, value = line.split(":", 1)
        try:
            out[key] = np.array([float(x) for x in value.split()])
        except ValueError:
            pass  # calib_time
    return out


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def test_kitti_layout_files_and_splits(kitti_dir):
    date = kitti_dir / "2011_01_01"
    assert (date / "calib_cam_to_cam.txt").is_file() and (date / "calib_velo_to_cam.txt").is_file()
    for drive in range(2):
        d = date / f"2011_01_01_drive_{drive:04d}_sync"
        for sub, ext in (("image_02/data", "png"), ("proj_depth/groundtruth/image_02", "png"),
                         ("velodyne_points/data", "bin"), ("dynamic_mask", "png"),
                         ("labels", "png")):
            names = sorted(p.name for p in (d / sub).iterdir())
            assert names == [f"{k:010d}.{ext}" for k in range(5)], sub
        image = cv2.imread(str(d / "image_02/data/0000000002.png"), cv2.IMREAD_UNCHANGED)
        assert image.shape == (H, W, 3) and image.dtype == np.uint8
        depth = cv2.imread(str(d / "proj_depth/groundtruth/image_02/0000000002.png"),
                           cv2.IMREAD_UNCHANGED)
        assert depth.shape == (H, W) and depth.dtype == np.uint16
        mask = cv2.imread(str(d / "dynamic_mask/0000000002.png"), cv2.IMREAD_UNCHANGED)
        assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
        poses = np.loadtxt(d / "poses.txt")
        assert poses.shape == (5, 12)
        np.testing.assert_allclose(poses[0].reshape(3, 4)[:, 3], [0, -1.65, 0], atol=1e-12)
        camera = json.loads((d / "camera.json").read_text())
        assert camera["camera_height"] == 1.65 and camera["fps"] == 10
        assert camera["height"] == 1.65 and (camera["width"], camera["height_px"]) == (W, H)
        np.testing.assert_allclose(camera["K_normalised"], syn.KITTI_INTRINSICS, rtol=1e-12)
    splits = kitti_dir / "splits" / "synthetic"
    drive0, drive1 = (f"2011_01_01/2011_01_01_drive_{i:04d}_sync" for i in (0, 1))
    assert (splits / "train_files.txt").read_text().splitlines() == [
        f"{drive0} {k} l" for k in (1, 2, 3)]
    assert (splits / "val_files.txt").read_text() == ""
    assert (splits / "test_files.txt").read_text().splitlines() == [
        f"{drive1} {k} l" for k in range(5)]
    info = json.loads((kitti_dir / "synthetic_info.json").read_text())
    assert info["complete"] and info["layout"] == "kitti"
    assert [s["split"] for s in info["sequences"]] == ["train", "test"]


def test_kitti_calib_matches_the_rendered_camera(kitti_dir):
    cam = parse_calib(kitti_dir / "2011_01_01" / "calib_cam_to_cam.txt")
    np.testing.assert_array_equal(cam["S_rect_02"], [W, H])
    np.testing.assert_array_equal(cam["R_rect_00"], np.eye(3).ravel())
    scene = syn.make_scene(W, H, num_frames=1)
    P = cam["P_rect_02"].reshape(3, 4)
    np.testing.assert_array_equal(P[:, :3], scene.K)  # bit-exact: K written == K rendered
    camera = json.loads((kitti_dir / "2011_01_01/2011_01_01_drive_0000_sync/camera.json")
                        .read_text())
    np.testing.assert_array_equal(camera["K"], scene.K)


def test_kitti_files_match_make_scene(kitti_dir):
    # Sequence 0 of seed S is make_scene(seed=S) with the same settings.
    s = syn.make_scene(W, H, num_frames=5, seed=0, moving_objects=3)
    d = kitti_dir / "2011_01_01" / "2011_01_01_drive_0000_sync"
    for k in range(5):
        depth = cv2.imread(str(d / f"proj_depth/groundtruth/image_02/{k:010d}.png"),
                           cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(depth, np.round(s.depths[k] * 256).astype(np.uint16))
        image = cv2.imread(str(d / f"image_02/data/{k:010d}.png"))[..., ::-1]
        np.testing.assert_array_equal(image, np.round(s.images[k] * 255).astype(np.uint8))
        mask = cv2.imread(str(d / f"dynamic_mask/{k:010d}.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(mask > 0, s.dynamic_masks[k])
        labels = cv2.imread(str(d / f"labels/{k:010d}.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(labels, s.labels[k])
    poses = np.loadtxt(d / "poses.txt").reshape(5, 3, 4)
    np.testing.assert_allclose(poses, s.poses[:, :3], atol=1e-11)


def check_velodyne(root: Path, drive_index: int, num_frames: int) -> None:
    """Project every scan with the calib files read back from disk; compare to the GT."""
    date = root / "2011_01_01"
    cam = parse_calib(date / "calib_cam_to_cam.txt")
    velo = parse_calib(date / "calib_velo_to_cam.txt")
    velo_to_cam = np.eye(4)
    velo_to_cam[:3, :3] = velo["R"].reshape(3, 3)
    velo_to_cam[:3, 3] = velo["T"]
    rect = np.eye(4)
    rect[:3, :3] = cam["R_rect_00"].reshape(3, 3)
    P = cam["P_rect_02"].reshape(3, 4) @ rect @ velo_to_cam
    width, height = cam["S_rect_02"].astype(int)
    drive = date / f"2011_01_01_drive_{drive_index:04d}_sync"
    checked = 0
    for k in range(num_frames):
        pts = np.fromfile(drive / f"velodyne_points/data/{k:010d}.bin", dtype=np.float32)
        pts = pts.reshape(-1, 4).astype(np.float64)
        assert len(pts) > 10000 and (pts[:, 0] < 0).any()  # points outside the view too
        assert ((pts[:, 3] >= 0) & (pts[:, 3] <= 1)).all()
        gt = cv2.imread(str(drive / f"proj_depth/groundtruth/image_02/{k:010d}.png"),
                        cv2.IMREAD_UNCHANGED).astype(np.float64) / 256.0
        proj = np.c_[pts[:, :3], np.ones(len(pts))] @ P.T
        w = proj[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = proj[:, 0] / w, proj[:, 1] / w
        inside = (w > 0) & (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1)
        assert inside.sum() > 500
        u, v, w = u[inside], v[inside], w[inside]
        # Every in-view point lands on a pixel with depth (no points on the sky).
        ui, vi = np.round(u).astype(int), np.round(v).astype(int)
        assert (gt[vi, ui] > 0).mean() > 0.99
        # Where the 3x3 neighbourhood is one plane (inverse depth affine in the pixel), the
        # GT interpolated at the exact sub-pixel position equals the point depth.
        vi, ui = np.clip(vi, 1, height - 2), np.clip(ui, 1, width - 2)
        inv = np.where(gt > 0, 1.0 / np.where(gt > 0, gt, 1.0), np.nan)
        patch = np.stack([inv[vi + dv, ui + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)])
        patch = patch.reshape(3, 3, -1)
        d2u = patch[:, 0] + patch[:, 2] - 2 * patch[:, 1]
        d2v = patch[0] + patch[2] - 2 * patch[1]
        twist = patch[0, 0] + patch[2, 2] - patch[0, 2] - patch[2, 0]
        noise = 2.0 / 256.0 * patch[1, 1] ** 2 + 1e-9  # depth quantisation in inverse depth
        valid = ~np.isnan(patch).any(axis=(0, 1))
        curvature = np.abs(np.concatenate([d2u, d2v, twist[None]])).max(axis=0)
        planar = valid & (np.where(valid, curvature, np.inf) < 2 * noise)
        grad_u = (patch[1, 2] - patch[1, 0]) / 2
        grad_v = (patch[2, 1] - patch[0, 1]) / 2
        interp = patch[1, 1] + grad_u * (u - ui) + grad_v * (v - vi)
        err = np.abs(1.0 / interp - w)[planar]
        match = err <= 1e-3 * w[planar] + 2.0 / 256.0
        assert planar.mean() > 0.3 and match.mean() > 0.99
        # The few others are sub-pixel thin objects (distant poles) that the lidar hits
        # between pixel centres: always in front of the surface the pixels see.
        assert (w[planar][~match] < 1.0 / interp[planar][~match]).all()
        checked += planar.sum()
    assert checked > 1000


def test_velodyne_projects_onto_the_gt_depth(kitti_dir):
    check_velodyne(kitti_dir, 0, 5)
    check_velodyne(kitti_dir, 1, 5)


def test_velodyne_full_size(tmp_path):
    args = ["--sequences", "1", "--frames", "3", "--moving-objects", "4", "--lead-car-fraction",
            "1", "--pitch", "1.0", "--roll", "0.5", "--quiet"]  # 640 x 192
    check_velodyne(write(tmp_path / "full", args), 0, 3)


def test_kitti_same_seed_same_bytes(kitti_dir, tmp_path):
    again = write(tmp_path / "again", KITTI_ARGS)
    assert files(again) == files(kitti_dir)
    other = files(write(tmp_path / "other", KITTI_ARGS, seed=1))
    reference = files(kitti_dir)
    assert other.keys() == reference.keys()
    images = [name for name in reference if "image_02/data" in name]
    assert all(other[name] != reference[name] for name in images)


def test_cityscapes_layout(city_dir):
    splits = city_dir / "splits" / "synthetic"
    train = (splits / "train_files.txt").read_text().splitlines()
    val = (splits / "val_files.txt").read_text().splitlines()
    test = (splits / "test_files.txt").read_text().splitlines()
    assert train == [f"synth synth_000000_{k:06d}" for k in (1, 2, 3)]
    assert val == [f"synth synth_000001_{k:06d}" for k in (1, 2, 3)]
    assert test == [f"synth synth_000002_{k:06d}" for k in range(5)]
    K = syn.make_scene(W, H, num_frames=1, intrinsics=syn.CITYSCAPES_INTRINSICS).K
    for line in train + val:
        city, stem = line.split()
        image = cv2.imread(str(city_dir / city / f"{stem}.jpg"))
        assert image.shape == (H, 3 * W, 3)
        values = [float(x) for x in (city_dir / city / f"{stem}_cam.txt").read_text().split(",")]
        np.testing.assert_array_equal(np.reshape(values, (3, 3)), K)
        camera = json.loads((city_dir / "camera_trainvaltest/camera/train" / city
                             / f"{stem}_camera.json").read_text())
        assert camera["extrinsic"]["z"] == 1.22
        assert camera["extrinsic"]["pitch"] == pytest.approx(math.radians(2.18))
    full_height = math.ceil(4 * H / 3)
    assert full_height * 3 // 4 == H
    for i, line in enumerate(test):
        city, stem = line.split()
        image = cv2.imread(str(city_dir / "leftImg8bit/test" / city / f"{stem}_leftImg8bit.png"))
        assert image.shape == (full_height, W, 3)
        gt = np.load(city_dir / "splits/synthetic/gt_depths" / f"{i:03d}_depth.npy")
        assert gt.shape == (full_height, W) and gt.dtype == np.float32
        assert (gt == 0).any() and (gt > 0).mean() > 0.3
        camera = json.loads((city_dir / "camera_trainvaltest/camera/test" / city
                             / f"{stem}_camera.json").read_text())
        assert camera["intrinsic"] == {"fx": K[0, 0], "fy": K[1, 1], "u0": K[0, 2], "v0": K[1, 2]}
    assert len(list((city_dir / "splits/synthetic/gt_depths").iterdir())) == 5


def test_cityscapes_same_seed_same_bytes(city_dir, tmp_path):
    assert files(write(tmp_path / "again", CITY_ARGS)) == files(city_dir)


def test_overwrite(tmp_path):
    args = ["--sequences", "1", "--frames", "3", "--width", "16", "--height", "8", "--quiet"]
    out = write(tmp_path / "d", args)
    (out / "stale.txt").write_text("x")
    write(out, [*args, "--overwrite"])
    assert not (out / "stale.txt").exists()


@pytest.mark.parametrize(
    ("extra", "name"),
    [
        (["--width", "0"], "--width"),
        (["--height", "abc"], "--height"),
        (["--layout", "foo"], "--layout"),
        (["--frames", "2"], "--frames"),
        (["--camera-height", "-1"], "--camera-height"),
        (["--pitch", "45"], "--pitch"),
        (["--speed-range", "2,1"], "--speed-range"),
        (["--sequences", "2", "--val-sequences", "2", "--test-sequences", "1"],
         "--val-sequences"),
    ],
)
def test_cli_rejects_bad_arguments(tmp_path, capsys, extra, name):
    with pytest.raises(SystemExit) as exc:
        syn.main(["--out", str(tmp_path / "x"), "--quiet", *extra])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and name in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()


def test_cli_refuses_a_non_empty_directory(tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    for extra in ([], ["--overwrite"]):
        result = subprocess.run(
            [sys.executable, "-m", "monopp.data.synthetic", "--out", str(out), "--width", "16",
             "--height", "8", "--frames", "3", "--sequences", "1", *extra],
            capture_output=True, text=True, cwd=REPO, timeout=300)
        assert result.returncode == 2
        assert result.stderr.count("\n") == 1 and "--out" in result.stderr
        assert "Traceback" not in result.stderr
    assert (out / "keep.txt").read_text() == "mine"
