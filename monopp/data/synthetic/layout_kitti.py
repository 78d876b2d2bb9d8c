"""The KITTI raw layout: drive folders, calibration files, frames, depth, lidar and poses.

KITTI layout (``--layout kitti``)
---------------------------------
One sequence = one drive ``DIR/2011_01_01/2011_01_01_drive_%04d_sync`` (drives 0000, 0001, ...)::

    DIR/2011_01_01/calib_cam_to_cam.txt     KITTI format: calib_time, corner_dist, S/K/D/R/T/
                                            S_rect/R_rect/P_rect_0x for x = 0..3. R_rect_00 = I,
                                            S_rect_02 = "W H", P_rect_02 = [K | K (0.06, 0, 0)]:
                                            cam 0 (the rectified reference) sits 6 cm to the
                                            right of cam 2 (the rendered camera), cam 3 0.54 m
                                            right of cam 2 (not rendered).
    DIR/2011_01_01/calib_velo_to_cam.txt    R, T (velodyne -> cam 0): R = [[0,-1,0],[0,0,-1],
                                            [1,0,0]], T = (0, -0.08, -0.27): the lidar is 8 cm
                                            above and 27 cm behind cam 0, rigid with the camera.
    <drive>/image_02/data/%010d.png         8-bit RGB frames, W x H.
    <drive>/proj_depth/groundtruth/image_02/%010d.png
                                            dense GT depth, uint16 = round(metres * 256),
                                            0 = invalid (sky / beyond max_depth).
    <drive>/velodyne_points/data/%010d.bin  float32 N x 4: x forward, y left, z up (velodyne
                                            frame), reflectance in [0, 1]. 64 beams from +2 to
                                            -24.8 deg, 1000 azimuth steps over 360 deg, range
                                            <= max_depth; ray cast from the lidar centre in
                                            the same scene. Points inside the camera view are
                                            kept only when the camera sees the same surface
                                            point (so P_rect_02 R_rect_00 T_velo_cam X gives
                                            w = the GT depth at (u, v) = (u'/w, v'/w), with the
                                            integer-centre convention: pixel (round(v),
                                            round(u)); monodepth2's export uses round - 1,
                                            one pixel off for this data).
    <drive>/dynamic_mask/%010d.png          uint8 0/255, 255 = moving car.
    <drive>/labels/%010d.png                uint8 label ids (0..6, see above).
    <drive>/poses.txt                       one line per frame: the 12 numbers (row-major) of
                                            the 3x4 camera-to-world matrix [R_wc | C] of cam 2,
                                            world frame as above.
    <drive>/camera.json                     camera_height and height (both the camera height
                                            in m), pitch_deg, roll_deg, width and height_px
                                            (image size, pixels), fps (10), K (pixels, 3x3),
                                            K_normalised [fx/W, fy/H, cx/W, cy/H], normal (N of
                                            the nominal mount), oscillation_deg, max_depth,
                                            cruise_speed (m/frame), lead_car (bool),
                                            motion_states (per frame step: 0 cruise,
                                            1 standstill, 2 creep).
    DIR/2011_01_01/calib_imu_to_velo.txt    identity (no IMU; for readers that expect it).
    DIR/splits/synthetic/{train,val,test}_files.txt
                                            KITTI split lines "2011_01_01/<drive> <frame> l".
                                            Whole drives are held out: the first drives are
                                            train, then val, then test (the last ones).
                                            train/val skip each drive's first and last frame
                                            (targets need both neighbours); test lists every
                                            frame of the test drives.
    DIR/synthetic_info.json                 generator settings and a per-sequence summary.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from monopp.data.synthetic.lidar import _lidar_scan
from monopp.data.synthetic.render import _render
from monopp.data.synthetic.rig import (
    CAM2_FROM_CAM0,
    CAM3_FROM_CAM0,
    FPS,
    VELO_TO_CAM_R,
    VELO_TO_CAM_T,
)
from monopp.data.synthetic.world import _World
from monopp.data.synthetic.writers import _to_uint8, _write_json, _write_png, _write_text

KITTI_DATE = "2011_01_01"
_CALIB_TIME = "calib_time: 01-Jan-2011 00:00:00"
# Rectified camera x relative to cam 0: X_camx = X_cam0 + offset (KITTI's T_0x).
_CAM_OFFSETS = (
    np.zeros(3),
    np.array([-0.54, 0.0, 0.0]),
    CAM2_FROM_CAM0,
    CAM3_FROM_CAM0,
)


def _fmt(values) -> str:
    return " ".join(f"{float(v):e}" for v in np.asarray(values, dtype=np.float64).ravel())


def kitti_calib_text(K: np.ndarray, width: int, height: int) -> tuple[str, str, str]:
    """Text of calib_cam_to_cam.txt, calib_velo_to_cam.txt and calib_imu_to_velo.txt.

    Args:
        K: [3, 3] intrinsics in pixels (every rectified camera gets this K).
        width: Image width in pixels (S_0x, S_rect_0x).
        height: Image height in pixels.

    Returns:
        (cam_to_cam, velo_to_cam, imu_to_velo) file contents in the KITTI raw formats.
    """
    lines = [_CALIB_TIME, "corner_dist: 9.950000e-02"]
    for cam, offset in enumerate(_CAM_OFFSETS):
        proj = np.concatenate([K, (K @ offset)[:, None]], axis=1)
        lines += [
            f"S_0{cam}: {_fmt([width, height])}",
            f"K_0{cam}: {_fmt(K)}",
            f"D_0{cam}: {_fmt(np.zeros(5))}",
            f"R_0{cam}: {_fmt(np.eye(3))}",
            f"T_0{cam}: {_fmt(offset)}",
            f"S_rect_0{cam}: {_fmt([width, height])}",
            f"R_rect_0{cam}: {_fmt(np.eye(3))}",
            f"P_rect_0{cam}: {_fmt(proj)}",
        ]
    cam_to_cam = "\n".join(lines) + "\n"
    velo_to_cam = "\n".join([
        _CALIB_TIME,
        f"R: {_fmt(VELO_TO_CAM_R)}",
        f"T: {_fmt(VELO_TO_CAM_T)}",
        f"delta_f: {_fmt([0, 0])}",
        f"delta_c: {_fmt([0, 0])}",
    ]) + "\n"
    imu_to_velo = "\n".join([_CALIB_TIME, f"R: {_fmt(np.eye(3))}", f"T: {_fmt(np.zeros(3))}"])
    return cam_to_cam, velo_to_cam, imu_to_velo + "\n"


def _depth_png(depth: np.ndarray) -> np.ndarray:
    return np.clip(np.round(depth * 256.0), 0, 65535).astype(np.uint16)


def kitti_drive_name(index: int) -> str:
    """Folder of sequence ``index`` in the KITTI layout, relative to the dataset root."""
    return f"{KITTI_DATE}/{KITTI_DATE}_drive_{index:04d}_sync"


def _camera_summary(world: _World, K: np.ndarray, width: int, height: int) -> dict:
    p = world.params
    pitch, roll = math.radians(p.pitch_deg), math.radians(p.roll_deg)
    return {
        "camera_height": p.camera_height,
        "height": p.camera_height,
        "pitch_deg": p.pitch_deg,
        "roll_deg": p.roll_deg,
        "width": width,
        "height_px": height,
        "fps": FPS,
        "K": K.tolist(),
        "K_normalised": [K[0, 0] / width, K[1, 1] / height, K[0, 2] / width, K[1, 2] / height],
        "normal": [math.cos(pitch) * math.sin(roll), math.cos(pitch) * math.cos(roll),
                   math.sin(pitch)],
        "oscillation_deg": p.oscillation_deg,
        "max_depth": p.max_depth,
        "cruise_speed": world.cruise_speed,
        "lead_car": bool(world.lead_instances),
        "motion_states": [int(s) for s in world.states],
    }


def _write_kitti_sequence(root: Path, world: _World, index: int, K, width, height,
                          supersample, progress) -> None:
    drive = root / kitti_drive_name(index)
    poses = []
    for k in range(world.params.num_frames):
        image, depth, inst = _render(world, k, K, width, height, supersample)
        name = f"{k:010d}"
        _write_png(drive / "image_02" / "data" / f"{name}.png", _to_uint8(image))
        _write_png(drive / "proj_depth" / "groundtruth" / "image_02" / f"{name}.png",
                   _depth_png(depth))
        _write_png(drive / "dynamic_mask" / f"{name}.png",
                   world.prim_moving[inst].astype(np.uint8) * 255)
        _write_png(drive / "labels" / f"{name}.png", world.prim_label[inst])
        points = _lidar_scan(world, k, K, width, height)
        velo = drive / "velodyne_points" / "data" / f"{name}.bin"
        velo.parent.mkdir(parents=True, exist_ok=True)
        velo.write_bytes(points.astype("<f4").tobytes())
        pose = np.concatenate([world.rotations[k], world.centres[k][:, None]], axis=1)
        poses.append(" ".join(f"{v:.12e}" for v in pose.ravel()))
        progress(1)
    _write_text(drive / "poses.txt", "\n".join(poses) + "\n")
    _write_json(drive / "camera.json", _camera_summary(world, K, width, height))
