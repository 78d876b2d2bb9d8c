"""A procedural driving world with exact ground truth: depth, pose, road plane and motion.

Every pixel of a rendered frame has an exact depth, the camera has a known height, pitch and
roll above a flat road, and the ego-motion is known, so the whole planar-parallax pipeline
(GEOMETRY.md) can be tested and trained against closed-form truth. Rendering is vectorised
numpy ray casting (planes and boxes, analytic intersection, nearest hit), deterministic for a
seed. Two entry points:

* ``make_scene(...)`` renders a short sequence in memory and returns a ``SyntheticScene``
  (what unit tests and the training demo use).
* ``python -m monopp.data.synthetic --out DIR ...`` writes a dataset in the KITTI raw layout
  or the preprocessed Cityscapes layout, readable by the real loaders.

The world
---------
A straight road (world-fixed asphalt texture, dashed and solid lane markings, road-edge
lines) with parking strips; raised sidewalks (top 0.15 m above the road, ``SIDEWALK_HEIGHT``,
with a vertical curb face); building blocks on both sides (boxes with brick or plain walls,
windows and floor bands, at varying set-backs, with gaps) and a second row of taller blocks
seen through the gaps; parked cars (a body box and a cabin box each, yawed by up to 2 deg),
poles; and a sky (no depth). Moving cars drive in the lanes with their own velocity
(oncoming on the left); optionally a "lead car" drives ahead in the ego lane at exactly the
ego speed, near the epipole (the classic failure case of self-supervised depth). Surfaces
farther than ``max_depth`` (z-depth, default 100 m) are not rendered: they count as sky.

Textures live in world coordinates (in the box's own frame for moving cars), so a surface
looks the same from every frame. Shading is fixed Lambertian (one sun direction, no
shadows), and there is no per-frame noise unless ``brightness_jitter`` is set (one global
gain per frame). Textures are band-limited to the pixel footprint, computed per pixel and per
texture axis from ray differentials: stripes, bricks, tiles, windows and markings are box-
filtered over 1.5 footprints, and each value-noise octave fades out as its lattice spacing
shrinks from 3 to 1.5 footprints (octaves elongated along the road keep detail at grazing
angles). Frames are thus not aliased at any size (640x192 down to 128x64 and below) and
bilinear resampling reproduces them; ``supersample`` adds s x s colour rays per pixel (the
filter shrinks by s; geometry always comes from the single ray through the pixel centre).

Ego-motion: the car drives along the road (+z) at a cruise speed drawn per sequence
(``speed_range``, default 0.6-1.4 m per frame, KITTI-like at 10 Hz), weaving gently in its
lane (lateral sway up to 0.35 m over 60-160 m, hence a smooth yaw and yaw rate), with an
optional block of standstill frames (exactly zero motion) and slow creeping (0.02-0.1 m per
frame), and an optional small pitch/roll oscillation of the camera about its own centre
(the camera centre stays exactly ``camera_height`` above the road in every frame).

Frames and conventions
----------------------
* Camera frame: x right, y down, z forward (OpenCV/KITTI), metres. Pixel (i, j) is
  p = (u, v) = (j, i), pixel centres at integer coordinates; depth is the z coordinate,
  X = depth * K^-1 (u, v, 1). K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with, by default,
  KITTI's normalised values fx = 0.58 W, fy = 1.92 H, cx = 0.5 W, cy = 0.5 H exactly (like the
  KITTI loaders: the principal point is half a pixel right of/below the geometric centre
  under the integer-centre convention). Every K entry is rounded to 7 significant digits
  before rendering, so the K written to disk (``%e`` / ``%f`` text, json) is exactly the K
  the frames were rendered with.
* World frame: x right, y DOWN, z forward, along the road; the road surface is the plane
  y = 0, the sidewalk tops are y = -0.15; the origin is on the road directly below the
  camera centre of frame 0 (so frame 0's camera centre is (0, -h, 0)). The road runs along z.
* Camera-to-world rotation of frame k: R_wc = Ry(yaw) Rx(-pitch) Rz(roll) with
  Ry(a) = [[cos a, 0, sin a], [0, 1, 0], [-sin a, 0, cos a]] (positive yaw turns right),
  so the road normal in the camera frame is N = R_wc^T (0, 1, 0) =
  (cos(pitch) sin(roll), cos(pitch) cos(roll), sin(pitch)) and road points satisfy
  N . X = h (GEOMETRY.md); sidewalk tops satisfy N . X = h - 0.15.
* Poses: ``poses[k]`` is the 4x4 camera-to-world matrix T_world_cam(k). The relative pose
  used for warping a source frame s into a target t is T_src_tgt = T_world_cam(s)^-1
  T_world_cam(t) (X_s = R X_t + t_vec), see ``SyntheticScene.relative_pose``.
* Labels: 0 sky, 1 road (markings included), 2 sidewalk (top and curb face), 3 building,
  4 parked car, 5 pole, 6 moving car. The dynamic mask is exactly label 6.
* Instances: 0 sky, 1 road, 2 sidewalk top, 3 left curb face (plane x = curb_x[0]), 4 right
  curb face (x = curb_x[1]), 5 + b box b (``box_centres`` etc. of the scene).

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

Cityscapes layout (``--layout cityscapes``, PROTOCOL.md E.2-E.5)
----------------------------------------------------------------
City ``synth``, stems ``synth_%06d_%06d`` (sequence, frame); the triplet neighbours are the
adjacent rendered frames (t-1, t, t+1)::

    DIR/synth/<stem>.jpg                    train/val targets: frames t-1 | t | t+1 side by side
                                            (3W x H, JPEG quality 95 by default).
    DIR/synth/<stem>_cam.txt                "fx,0,cx,0,fy,cy,0,0,1" (%f) for one W x H frame.
    DIR/camera_trainvaltest/camera/{train,test}/synth/<stem>_camera.json
                                            Cityscapes camera json: extrinsic {baseline 0.22,
                                            pitch (rad), roll (rad), x 1.7, y 0, yaw 0,
                                            z = camera height}, intrinsic {fx, fy, u0, v0} (pixels
                                            of the full test image / of a W x H frame; the
                                            bottom crop leaves them unchanged). train holds the
                                            train and val stems.
    DIR/leftImg8bit/test/synth/<stem>_leftImg8bit.png
                                            test frames rendered at W x Hf with Hf = ceil(4H/3),
                                            the bottom quarter included, so the Cityscapes eval
                                            crop to the top rows [0, Hf * 3 // 4) = [0, H) gives a
                                            W x H frame with the training geometry.
    DIR/splits/synthetic/gt_depths/%03d_depth.npy
                                            float32 Hf x W GT depth (metres, 0 = invalid) of
                                            test line i.
    DIR/splits/synthetic/{train,val,test}_files.txt
                                            "synth <stem>" lines (PROTOCOL section 1 format):
                                            train/val targets skip each sequence's first and
                                            last frame; test lists every frame.
    DIR/synthetic_info.json

The frames are W x H (default 1024 x 384, the preprocessed Cityscapes size, with the
Cityscapes normalised K (1.10475, 2.94961, 0.53563, 0.66815), 1.22 m, pitch 2.18 deg). A
loader should normalise ``_cam.txt`` by the actual frame size (image width / 3, height);
manydepth's hard-coded 1024 / 384 is only right at the default size.

Notes on the lidar: a point is kept in the camera view when the camera ray through its exact
sub-pixel position sees it, so a sub-pixel thin object (a distant pole) can be hit between
pixel centres while the nearest pixel shows the surface behind it, as with a real lidar.

Reproducibility: sequence i of a run with seed S depends only on (S, i) and the scene
settings (not on the number of sequences, image size or layout); ``make_scene(seed=S)``
renders sequence 0 of seed S. Re-running the CLI with the same arguments writes the same
bytes.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from monopp.utils.cli import OneLineParser

__all__ = [
    "BUILDING",
    "CITYSCAPES_INTRINSICS",
    "CREEP",
    "CRUISE",
    "FIRST_BOX_INSTANCE",
    "KITTI_INTRINSICS",
    "LABEL_NAMES",
    "MOVING_CAR",
    "PARKED_CAR",
    "POLE",
    "ROAD",
    "SIDEWALK",
    "SIDEWALK_HEIGHT",
    "SKY",
    "STANDSTILL",
    "SyntheticScene",
    "build_parser",
    "cityscapes_stem",
    "kitti_calib_text",
    "kitti_drive_name",
    "main",
    "make_scene",
]

# ----------------------------------------------------------------------------------------
# Public constants
# ----------------------------------------------------------------------------------------

SKY, ROAD, SIDEWALK, BUILDING, PARKED_CAR, POLE, MOVING_CAR = range(7)
LABEL_NAMES = ("sky", "road", "sidewalk", "building", "parked_car", "pole", "moving_car")
SIDEWALK_HEIGHT = 0.15
KITTI_INTRINSICS = (0.58, 1.92, 0.5, 0.5)
CITYSCAPES_INTRINSICS = (1.10475, 2.94961, 0.53563, 0.66815)
FPS = 10
CRUISE, STANDSTILL, CREEP = 0, 1, 2
INSTANCE_SKY, INSTANCE_ROAD, INSTANCE_SIDEWALK, INSTANCE_CURB_LEFT, INSTANCE_CURB_RIGHT = range(5)
FIRST_BOX_INSTANCE = 5

# The sensor rig (KITTI-like). X_cam2 = X_cam0 + CAM2_FROM_CAM0; X_cam0 = R X_velo + T.
VELO_TO_CAM_R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
VELO_TO_CAM_T = np.array([0.0, -0.08, -0.27])
CAM2_FROM_CAM0 = np.array([0.06, 0.0, 0.0])
CAM3_FROM_CAM0 = np.array([-0.48, 0.0, 0.0])
LIDAR_ELEVATIONS_DEG = np.linspace(2.0, -24.8, 64)
LIDAR_AZIMUTH_STEPS = 1000

KITTI_DATE = "2011_01_01"
CITY = "synth"

# ----------------------------------------------------------------------------------------
# Internal constants: materials, lighting, texture filtering
# ----------------------------------------------------------------------------------------

_M_NONE, _M_ROAD, _M_SIDEWALK, _M_CURB, _M_WALL, _M_BODY, _M_CABIN, _M_POLE = range(8)
_SUN = np.array([-0.35, -0.85, 0.40]) / np.linalg.norm([-0.35, -0.85, 0.40])
_AMBIENT, _DIFFUSE = 0.42, 0.58
_FILTER = 1.5  # texture filter width in pixel footprints (sharpness vs. resampling error)
_NOISE_SIZE = 512
_NEAR = 1e-3  # near plane (m) for the screen-space culling of boxes
# Noise octaves: (spacing along the coordinate that foreshortens most (world z for road and
# facades), spacing along the other coordinate, amplitude). Elongated octaves keep texture
# detail on the road and facades at grazing angles, where the footprint is long in z.
_OCTAVES = tuple(
    [(0.03 * 2**i, 0.03 * 2**i, min(1.0, (0.5 / (0.03 * 2**i)) ** 0.5)) for i in range(8)]
    + [(0.12 * 2**i, 0.03 * 2**i, 0.7) for i in range(6)]
)
# Standard deviation of one value-noise octave (smoothstep-interpolated uniform lattice).
_OCTAVE_STD = 0.17
_WALL_COLOURS = np.array(
    [
        [0.78, 0.72, 0.62],
        [0.62, 0.60, 0.62],
        [0.85, 0.84, 0.80],
        [0.70, 0.62, 0.45],
        [0.45, 0.50, 0.56],
        [0.74, 0.66, 0.58],
    ]
)
_BRICK_COLOURS = np.array([[0.62, 0.33, 0.25], [0.52, 0.40, 0.32], [0.70, 0.42, 0.30]])
_CAR_COLOURS = np.array(
    [
        [0.75, 0.08, 0.07],
        [0.10, 0.20, 0.55],
        [0.85, 0.85, 0.85],
        [0.12, 0.12, 0.13],
        [0.55, 0.56, 0.58],
        [0.15, 0.40, 0.20],
        [0.85, 0.65, 0.10],
        [0.35, 0.22, 0.15],
    ]
)


# ----------------------------------------------------------------------------------------
# The in-memory scene
# ----------------------------------------------------------------------------------------


@dataclass
class SyntheticScene:
    """A rendered sequence with exact ground truth.

    Attributes:
        images: [F, H, W, 3] float32 RGB in [0, 1].
        depths: [F, H, W] float64 z-depth in metres; 0 = sky / beyond ``max_depth``.
        labels: [F, H, W] uint8 label ids (``LABEL_NAMES``: 0 sky ... 6 moving car).
        dynamic_masks: [F, H, W] bool, True on moving cars (== labels == MOVING_CAR).
        instances: [F, H, W] int32 primitive ids (0 sky, 1 road, 2 sidewalk top, 3/4 left/
            right curb face, 5 + b box b).
        poses: [F, 4, 4] float64 camera-to-world matrices T_world_cam (world frame: x right,
            y down, z along the road, road plane y = 0, origin below the frame-0 camera).
        K: [3, 3] float64 intrinsics in pixels (pixel centres at integer coordinates).
        normal: (3,) road normal of the nominal mount in the camera frame,
            (cos p sin r, cos p cos r, sin p); equals every ``normals[k]`` unless the
            pitch/roll oscillation is on.
        normals: [F, 3] road normal in each frame's camera frame (N . X = height on the road).
        height: camera height above the road in metres (the same in every frame).
        pitch_deg: nominal camera pitch in degrees (positive = looking down).
        roll_deg: nominal camera roll in degrees.
        speeds: [F-1] forward progress along the road (world dz, metres) between frames k and
            k+1.
        motion_states: [F-1] int8, CRUISE (0), STANDSTILL (1, zero motion) or CREEP (2) per
            frame step.
        cruise_speed: the cruise speed drawn for this sequence (m per frame).
        brightness: [F] global brightness gain of each frame (all 1 unless jittered).
        curb_x: (left, right) world x of the curb faces; the road is curb_x[0] < x < curb_x[1].
        box_centres: [F, B, 3] world centres of every box in every frame.
        box_half_sizes: [B, 3] half extents along the box's own x, y, z axes.
        box_yaws: [B] yaw of each box about the world y axis (radians, R_y as for poses).
        box_labels: [B] label id of each box.
        lead_car_instances: instance ids of the car driving ahead at the ego speed (body,
            cabin); empty when there is none.
        max_depth: surfaces farther than this z-depth are not rendered (sky).
    """

    images: np.ndarray
    depths: np.ndarray
    labels: np.ndarray
    dynamic_masks: np.ndarray
    instances: np.ndarray
    poses: np.ndarray
    K: np.ndarray
    normal: np.ndarray
    normals: np.ndarray
    height: float
    pitch_deg: float
    roll_deg: float
    speeds: np.ndarray
    motion_states: np.ndarray
    cruise_speed: float
    brightness: np.ndarray
    curb_x: tuple[float, float]
    box_centres: np.ndarray
    box_half_sizes: np.ndarray
    box_yaws: np.ndarray
    box_labels: np.ndarray
    lead_car_instances: tuple[int, ...]
    max_depth: float

    @property
    def num_frames(self) -> int:
        """Number of frames F."""
        return int(self.images.shape[0])

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) of the frames."""
        return int(self.images.shape[1]), int(self.images.shape[2])

    def relative_pose(self, src: int, tgt: int) -> np.ndarray:
        """T_src_tgt: maps target-frame points into the source frame (X_s = R X_t + t).

        Args:
            src: Index of the source frame.
            tgt: Index of the target frame.

        Returns:
            [4, 4] float64. Exactly the identity (zero translation) when both frames have the
            same pose, e.g. during a standstill.
        """
        return _relative_pose(self.poses[src], self.poses[tgt])

    def observed_source_pixels(self, tgt: int, src: int) -> tuple[np.ndarray, np.ndarray]:
        """Where each target pixel's surface point is in the source image, motion included.

        Static points follow the camera; points on a moving car follow the car too (cars only
        translate between frames; checked). The exact correspondence a perfect flow would give.

        Returns:
            q [H, W, 2] source pixel (u, v), float64, and front [H, W] bool (in front of the
            source camera; q is meaningless elsewhere, e.g. on the sky).
        """
        if not np.allclose(self.box_yaws[tgt], self.box_yaws[src]):
            raise ValueError("observed_source_pixels: a car turned between the two frames")
        h, w = self.depths.shape[1:]
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(self.K).T
        pose_t, pose_s = self.poses[tgt], self.poses[src]
        world = (self.depths[tgt][..., None] * rays) @ pose_t[:3, :3].T + pose_t[:3, 3]
        for b in range(self.box_centres.shape[1]):
            on_box = self.instances[tgt] == 5 + b
            if on_box.any():
                world[on_box] += self.box_centres[src, b] - self.box_centres[tgt, b]
        in_source = (world - pose_s[:3, 3]) @ pose_s[:3, :3]
        z = in_source[..., 2]
        front = z > 1e-6
        q = (in_source @ self.K.T)[..., :2] / np.where(front, z, 1.0)[..., None]
        return q, front

    def source_centre(self, src: int, tgt: int) -> np.ndarray:
        """T_st: the source camera centre in the target frame (GEOMETRY.md), shape (3,)."""
        pose_s, pose_t = self.poses[src], self.poses[tgt]
        return pose_t[:3, :3].T @ (pose_s[:3, 3] - pose_t[:3, 3])


def _relative_pose(pose_src: np.ndarray, pose_tgt: np.ndarray) -> np.ndarray:
    rot_s, rot_t = pose_src[:3, :3], pose_tgt[:3, :3]
    out = np.eye(4)
    out[:3, :3] = rot_s.T @ rot_t
    out[:3, 3] = rot_s.T @ (pose_tgt[:3, 3] - pose_src[:3, 3])
    return out


# ----------------------------------------------------------------------------------------
# Scene parameters and the world
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Params:
    num_frames: int = 3
    camera_height: float = 1.65
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    moving_objects: int = 0
    lead_car: bool = False
    speed_range: tuple[float, float] = (0.6, 1.4)
    standstill_fraction: float = 0.0
    creep_fraction: float = 0.0
    oscillation_deg: float = 0.0
    brightness_jitter: float = 0.0
    max_depth: float = 100.0


def _check_params(p: _Params) -> None:
    problems = []
    if p.num_frames < 1:
        problems.append(f"num_frames must be >= 1, got {p.num_frames}")
    if not 0.3 < p.camera_height <= 10.0:
        problems.append(f"camera_height must be in (0.3, 10] m, got {p.camera_height}")
    if not -30.0 < p.pitch_deg < 30.0:
        problems.append(f"pitch_deg must be in (-30, 30), got {p.pitch_deg}")
    if not -30.0 < p.roll_deg < 30.0:
        problems.append(f"roll_deg must be in (-30, 30), got {p.roll_deg}")
    if not 0 <= p.moving_objects <= 100:
        problems.append(f"moving_objects must be in [0, 100], got {p.moving_objects}")
    lo, hi = p.speed_range
    if not 0.0 <= lo <= hi <= 5.0:
        problems.append(f"speed_range must satisfy 0 <= min <= max <= 5, got {p.speed_range}")
    for name in ("standstill_fraction", "creep_fraction"):
        value = getattr(p, name)
        if not 0.0 <= value <= 1.0:
            problems.append(f"{name} must be in [0, 1], got {value}")
    if p.standstill_fraction + p.creep_fraction > 1.0:
        problems.append("standstill_fraction + creep_fraction must be <= 1")
    if not 0.0 <= p.oscillation_deg <= 5.0:
        problems.append(f"oscillation_deg must be in [0, 5], got {p.oscillation_deg}")
    if not 0.0 <= p.brightness_jitter < 1.0:
        problems.append(f"brightness_jitter must be in [0, 1), got {p.brightness_jitter}")
    if not 5.0 <= p.max_depth <= 250.0:
        problems.append(f"max_depth must be in [5, 250] m, got {p.max_depth}")
    if problems:
        raise ValueError("; ".join(problems))


@dataclass
class _World:
    params: _Params
    rotations: np.ndarray  # [F, 3, 3] camera-to-world
    centres: np.ndarray  # [F, 3] camera centres (world)
    normals: np.ndarray  # [F, 3]
    speeds: np.ndarray
    states: np.ndarray
    cruise_speed: float
    gains: np.ndarray
    curb_left: float
    curb_right: float
    markings: np.ndarray  # [M, 6]: x, half width, dashed, period, dash length, phase
    prim_static_centres: np.ndarray  # [P, 3] (frame 0 for moving primitives)
    moving_ids: np.ndarray  # [M] ids of the moving primitives
    moving_centres: np.ndarray  # [F, M, 3]
    prim_half: np.ndarray  # [P, 3]
    prim_cos: np.ndarray  # [P]
    prim_sin: np.ndarray  # [P]
    prim_label: np.ndarray  # [P] uint8
    prim_material: np.ndarray  # [P] int8
    prim_colour: np.ndarray  # [P, 3]
    prim_params: np.ndarray  # [P, 8]
    prim_moving: np.ndarray  # [P] bool
    prim_shade: np.ndarray  # [P, 6] Lambertian factor per face code
    prim_offset: np.ndarray  # [P, 2] noise offsets
    prim_reflectance: np.ndarray  # [P]
    noise: np.ndarray  # [NOISE_SIZE**2]
    octave_offsets: np.ndarray  # [len(_OCTAVES), 2]
    lead_instances: tuple[int, ...]

    @property
    def num_boxes(self) -> int:
        return self.prim_half.shape[0] - FIRST_BOX_INSTANCE

    def centres_at(self, k: int) -> np.ndarray:
        """World centres of every primitive in frame k, [P, 3]."""
        if not len(self.moving_ids):
            return self.prim_static_centres
        out = self.prim_static_centres.copy()
        out[self.moving_ids] = self.moving_centres[k]
        return out


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class _PrimitiveList:
    """Collects primitives (planes first, then boxes) while the world is built."""

    def __init__(self) -> None:
        self.centres: list[np.ndarray] = []  # each [F, 3]
        self.half: list[tuple[float, float, float]] = []
        self.yaw: list[float] = []
        self.label: list[int] = []
        self.material: list[int] = []
        self.colour: list[np.ndarray] = []
        self.params: list[np.ndarray] = []
        self.moving: list[bool] = []

    def add(self, centres, half, yaw, label, material, colour, params=None, moving=False):
        self.centres.append(np.asarray(centres, dtype=np.float64))
        self.half.append(tuple(float(h) for h in half))
        self.yaw.append(float(yaw))
        self.label.append(int(label))
        self.material.append(int(material))
        self.colour.append(np.asarray(colour, dtype=np.float64))
        p = np.zeros(8)
        if params is not None:
            p[: len(params)] = params
        self.params.append(p)
        self.moving.append(bool(moving))
        return len(self.label) - 1


def _trajectory(rng: np.random.Generator, p: _Params):
    n_steps = p.num_frames - 1
    cruise = float(rng.uniform(*p.speed_range))
    creep = float(rng.uniform(0.02, 0.1))
    n_stand = int(round(p.standstill_fraction * n_steps))
    n_creep = int(round(p.creep_fraction * n_steps))
    creep_before = int(rng.integers(0, n_creep + 1))
    block = [CREEP] * creep_before + [STANDSTILL] * n_stand + [CREEP] * (n_creep - creep_before)
    length = min(len(block), n_steps)
    start = int(rng.integers(0, n_steps - length + 1))
    states = np.zeros(n_steps, dtype=np.int8)
    states[start : start + length] = block[:length]
    speeds = np.where(states == CRUISE, cruise, np.where(states == CREEP, creep, 0.0))
    dist = np.concatenate([[0.0], np.cumsum(speeds)])
    amp = float(rng.uniform(0.0, 0.35))
    wavelength = float(rng.uniform(60.0, 160.0))
    phase = float(rng.uniform(0.0, 2.0 * math.pi))
    osc_len = rng.uniform(6.0, 14.0, size=2)
    osc_phase = rng.uniform(0.0, 2.0 * math.pi, size=2)

    arg = 2.0 * math.pi * dist / wavelength + phase
    lateral = amp * (np.sin(arg) - math.sin(phase))
    yaw = np.arctan(amp * 2.0 * math.pi / wavelength * np.cos(arg))
    pitch = np.full(p.num_frames, p.pitch_deg)
    roll = np.full(p.num_frames, p.roll_deg)
    if p.oscillation_deg > 0:
        pitch = pitch + p.oscillation_deg * np.sin(2 * math.pi * dist / osc_len[0] + osc_phase[0])
        roll = roll + 0.5 * p.oscillation_deg * np.sin(
            2 * math.pi * dist / osc_len[1] + osc_phase[1]
        )
    rotations = np.stack(
        [
            _rot_y(yaw[k]) @ _rot_x(-math.radians(pitch[k])) @ _rot_z(math.radians(roll[k]))
            for k in range(p.num_frames)
        ]
    )
    centres = np.stack([lateral, np.full(p.num_frames, -p.camera_height), dist], axis=1)
    lane_centre = -amp * math.sin(phase)
    return rotations, centres, speeds, states, cruise, dist, lane_centre


def _add_car(prims, rng, centre_frames, length, width, yaw, label, moving):
    """A car = a body box on the road + a cabin box on top; centre_frames: [F, 3] body base."""
    body_h = rng.uniform(0.75, 0.95)
    cabin_h = rng.uniform(0.45, 0.58)
    colour = _CAR_COLOURS[rng.integers(len(_CAR_COLOURS))] * rng.uniform(0.9, 1.1)
    colour = np.clip(colour, 0.02, 0.95)
    body = centre_frames.copy()
    body[:, 1] = -body_h / 2.0
    shift = -0.08 * length
    cabin = centre_frames.copy()
    cabin[:, 0] += math.sin(yaw) * shift
    cabin[:, 2] += math.cos(yaw) * shift
    cabin[:, 1] = -body_h - cabin_h / 2.0
    ids = (
        prims.add(body, (width / 2, body_h / 2, length / 2), yaw, label, _M_BODY, colour,
                  moving=moving),
        prims.add(cabin, (0.44 * width, cabin_h / 2, 0.27 * length), yaw, label, _M_CABIN,
                  colour, moving=moving),
    )
    return ids


def _build_world(seed_key, p: _Params) -> _World:
    _check_params(p)
    children = np.random.SeedSequence(seed_key).spawn(6)
    rngs = [np.random.default_rng(c) for c in children]
    r_traj, r_road, r_static, r_moving, r_tex, r_light = rngs
    num_frames = p.num_frames
    rotations, centres, speeds, states, cruise, dist, lane_centre = _trajectory(r_traj, p)
    normals = rotations[:, 1, :].copy()

    # Road layout across x.
    lane_w = float(r_road.uniform(3.2, 3.6))
    n_right = int(r_road.integers(1, 3))
    n_left = int(r_road.integers(1, 3))
    ego_lane = int(r_road.integers(0, n_right))
    park_r = 2.2 if r_road.random() < 0.75 else 0.0
    park_l = 2.2 if r_road.random() < 0.75 else 0.0
    walk_r = float(r_road.uniform(2.0, 4.5))
    walk_l = float(r_road.uniform(2.0, 4.5))
    x_mid = lane_centre - (ego_lane + 0.5) * lane_w
    curb_r = x_mid + n_right * lane_w + park_r
    curb_l = x_mid - n_left * lane_w - park_l
    marks = []
    centre_dashed = float(r_road.random() < 0.5)
    marks.append((x_mid, 0.075, centre_dashed, 6.0, 3.0, r_road.uniform(0, 6)))
    for i in range(1, n_right):
        marks.append((x_mid + i * lane_w, 0.065, 1.0, 9.0, 3.0, r_road.uniform(0, 9)))
    for i in range(1, n_left):
        marks.append((x_mid - i * lane_w, 0.065, 1.0, 9.0, 3.0, r_road.uniform(0, 9)))
    marks.append((x_mid + n_right * lane_w - 0.1, 0.075, 0.0, 1.0, 1.0, 0.0))
    marks.append((x_mid - n_left * lane_w + 0.1, 0.075, 0.0, 1.0, 1.0, 0.0))
    markings = np.array(marks, dtype=np.float64)

    prims = _PrimitiveList()
    zero = np.zeros((num_frames, 3))
    big = (1e9, 1e9, 1e9)
    prims.add(zero, big, 0.0, SKY, _M_NONE, (0, 0, 0))
    prims.add(zero, big, 0.0, ROAD, _M_ROAD, (0.30, 0.30, 0.31))
    prims.add(zero, big, 0.0, SIDEWALK, _M_SIDEWALK, (0.56, 0.54, 0.51))
    prims.add(zero, big, 0.0, SIDEWALK, _M_CURB, (0.64, 0.64, 0.62))
    prims.add(zero, big, 0.0, SIDEWALK, _M_CURB, (0.64, 0.64, 0.62))

    z_lo = -45.0
    z_hi = float(dist[-1]) + p.max_depth + 10.0
    r = r_static

    def static(c):
        return np.asarray(c, dtype=np.float64)[None, :].copy()  # one row: not moving

    for side in (1.0, -1.0):
        curb = curb_r if side > 0 else curb_l
        walk = walk_r if side > 0 else walk_l
        park = park_r if side > 0 else park_l
        front = curb + side * walk
        # Front row of buildings.
        z = z_lo - r.uniform(0.0, 10.0)
        while z < z_hi:
            length = r.uniform(8.0, 30.0)
            setback = r.uniform(0.0, 3.5)
            bh = r.uniform(6.0, 22.0)
            depth = 12.0
            x_near = front + side * setback
            cx = x_near + side * depth / 2
            brick = r.random() < 0.35
            palette = _BRICK_COLOURS if brick else _WALL_COLOURS
            colour = np.clip(palette[r.integers(len(palette))] * r.uniform(0.9, 1.1, 3), 0, 1)
            bay = r.uniform(2.4, 3.6)
            params = (bay, r.uniform(1.0, min(1.7, bay - 0.6)), r.uniform(3.0, 3.6),
                      r.uniform(1.2, 1.7), r.uniform(0.8, 1.0), float(brick), r.uniform(0, bay))
            prims.add(static((cx, -SIDEWALK_HEIGHT - bh / 2, z + length / 2)),
                      (depth / 2, bh / 2, length / 2), 0.0, BUILDING, _M_WALL, colour, params)
            z += length + (r.uniform(3.0, 14.0) if r.random() < 0.3 else 0.0)
        # Back row, seen through the gaps.
        z = z_lo - r.uniform(0.0, 10.0)
        while z < z_hi:
            length = r.uniform(15.0, 40.0)
            bh = r.uniform(10.0, 30.0)
            depth = 15.0
            cx = front + side * (r.uniform(18.0, 28.0) + depth / 2)
            colour = np.clip(_WALL_COLOURS[r.integers(len(_WALL_COLOURS))]
                             * r.uniform(0.85, 1.05, 3), 0, 1)
            bay = r.uniform(2.6, 3.6)
            params = (bay, r.uniform(1.0, min(1.7, bay - 0.6)), r.uniform(3.0, 3.6),
                      r.uniform(1.2, 1.7), r.uniform(0.8, 1.0), 0.0, r.uniform(0, bay))
            prims.add(static((cx, -SIDEWALK_HEIGHT - bh / 2, z + length / 2)),
                      (depth / 2, bh / 2, length / 2), 0.0, BUILDING, _M_WALL, colour, params)
            z += length + r.uniform(0.0, 6.0)
        # Parked cars.
        if park > 0:
            z = z_lo + r.uniform(0.0, 5.0)
            while z < z_hi:
                if r.random() < 0.3:
                    z += r.uniform(3.0, 12.0)
                    continue
                length = r.uniform(3.8, 4.8)
                width = r.uniform(1.7, 1.9)
                yaw = math.radians(r.uniform(-2.0, 2.0))
                xc = curb - side * park / 2 + r.uniform(-0.1, 0.1)
                _add_car(prims, r, static((xc, 0.0, z + length / 2)), length, width, yaw,
                         PARKED_CAR, False)
                z += length + r.uniform(0.6, 3.0)
        # Poles on the sidewalk.
        z = z_lo + r.uniform(0.0, 20.0)
        while z < z_hi:
            ph = r.uniform(5.0, 8.0)
            xc = curb + side * r.uniform(0.4, 0.7)
            grey = np.clip(np.array([0.45, 0.46, 0.48]) * r.uniform(0.8, 1.2), 0, 1)
            prims.add(static((xc, -SIDEWALK_HEIGHT - ph / 2, z)), (0.11, ph / 2, 0.11), 0.0,
                      POLE, _M_POLE, grey)
            z += r.uniform(18.0, 40.0)

    # Moving cars: one velocity per lane (so cars of a lane never collide), none in the ego
    # lane except the optional lead car, which keeps a fixed gap at exactly the ego speed.
    rm = r_moving
    lanes = []
    for i in range(n_right):
        v = rm.uniform(0.4, 1.6)
        if i != ego_lane:
            lanes.append((x_mid + (i + 0.5) * lane_w, v))
    for i in range(n_left):
        v = -rm.uniform(0.6, 1.6)
        lanes.append((x_mid - (i + 0.5) * lane_w, v))
    frames = np.arange(num_frames, dtype=np.float64)
    lead_gap = rm.uniform(10.0, 22.0)
    lead_len = rm.uniform(3.8, 4.6)
    lead_width = rm.uniform(1.7, 1.85)
    lead_seed = int(rm.integers(2**31))
    lead_instances: tuple[int, ...] = ()
    if p.lead_car:
        c = np.zeros((num_frames, 3))
        c[:, 0] = lane_centre
        c[:, 2] = dist + lead_gap + lead_len / 2
        ids = _add_car(prims, np.random.default_rng(lead_seed), c, lead_len, lead_width, 0.0,
                       MOVING_CAR, True)
        lead_instances = tuple(ids)
    placed: list[tuple[int, float, float]] = []  # (lane, z0, length)
    for _ in range(p.moving_objects):
        length = rm.uniform(3.8, 4.8)
        width = rm.uniform(1.7, 1.9)
        car_seed = int(rm.integers(2**31))
        for _attempt in range(20):
            if not lanes:
                break
            lane = int(rm.integers(len(lanes)))
            k_star = int(rm.integers(num_frames))
            rel = rm.uniform(-5.0, 60.0)
            x_lane, v = lanes[lane]
            z0 = dist[k_star] + rel - v * k_star
            if all(abs(z0 - zo) > (length + lo) / 2 + 4.0 for la, zo, lo in placed if la == lane):
                placed.append((lane, z0, length))
                c = np.zeros((num_frames, 3))
                c[:, 0] = x_lane
                c[:, 2] = z0 + v * frames
                _add_car(prims, np.random.default_rng(car_seed), c, length, width, 0.0,
                         MOVING_CAR, True)
                break

    num_prims = len(prims.label)
    prim_static = np.stack([c[0] for c in prims.centres])  # [P, 3]
    moving_ids = np.flatnonzero(prims.moving)
    moving_centres = np.stack([prims.centres[i] for i in moving_ids], axis=1) if len(
        moving_ids) else np.zeros((num_frames, 0, 3))
    prim_yaw = np.array(prims.yaw)
    prim_cos, prim_sin = np.cos(prim_yaw), np.sin(prim_yaw)
    # Lambertian factor per face code (axis * 2 + (outward normal along +axis)).
    shade = np.empty((num_prims, 6))
    for axis in range(3):
        for positive in (0, 1):
            n_local = np.zeros((num_prims, 3))
            n_local[:, axis] = 1.0 if positive else -1.0
            n_world = np.stack(
                [prim_cos * n_local[:, 0] + prim_sin * n_local[:, 2], n_local[:, 1],
                 -prim_sin * n_local[:, 0] + prim_cos * n_local[:, 2]], axis=1)
            shade[:, axis * 2 + positive] = _AMBIENT + _DIFFUSE * np.maximum(n_world @ _SUN, 0)
    colour = np.array(prims.colour)
    reflectance = np.clip(colour @ np.array([0.3, 0.59, 0.11]), 0.0, 1.0)
    reflectance[0] = 0.0
    noise = r_tex.random(_NOISE_SIZE * _NOISE_SIZE)
    octave_offsets = r_tex.uniform(0, _NOISE_SIZE, size=(len(_OCTAVES), 2))
    prim_offset = r_tex.uniform(0, _NOISE_SIZE, size=(num_prims, 2))
    if p.brightness_jitter > 0:
        gains = 1.0 + r_light.uniform(-p.brightness_jitter, p.brightness_jitter, num_frames)
    else:
        gains = np.ones(num_frames)
    return _World(
        params=p,
        rotations=rotations,
        centres=centres,
        normals=normals,
        speeds=speeds,
        states=states,
        cruise_speed=cruise,
        gains=gains,
        curb_left=curb_l,
        curb_right=curb_r,
        markings=markings,
        prim_static_centres=prim_static,
        moving_ids=moving_ids,
        moving_centres=moving_centres,
        prim_half=np.array(prims.half),
        prim_cos=prim_cos,
        prim_sin=prim_sin,
        prim_label=np.array(prims.label, dtype=np.uint8),
        prim_material=np.array(prims.material, dtype=np.int8),
        prim_colour=colour,
        prim_params=np.array(prims.params),
        prim_moving=np.array(prims.moving, dtype=bool),
        prim_shade=shade,
        prim_offset=prim_offset,
        prim_reflectance=reflectance,
        noise=noise,
        octave_offsets=octave_offsets,
        lead_instances=lead_instances,
    )


# ----------------------------------------------------------------------------------------
# Ray casting
# ----------------------------------------------------------------------------------------


def _intrinsics(width: int, height: int, normalised) -> np.ndarray:
    fx, fy, cx, cy = normalised
    vals = [fx * width, fy * height, cx * width, cy * height]
    # Round to 7 significant digits: exactly what "%e" (KITTI calib) writes and parses back.
    fx, fy, cx, cy = (float(f"{v:.6e}") for v in vals)
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _box_corners(world: _World, k: int) -> np.ndarray:
    """World corners of every box in frame k, [B, 8, 3]."""
    first = FIRST_BOX_INSTANCE
    half = world.prim_half[first:]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    local = signs[None] * half[:, None, :]
    cos, sin = world.prim_cos[first:, None], world.prim_sin[first:, None]
    world_x = cos * local[..., 0] + sin * local[..., 2]
    world_z = -sin * local[..., 0] + cos * local[..., 2]
    corners = np.stack([world_x, local[..., 1], world_z], axis=-1)
    return corners + world.centres_at(k)[first:, None, :]


# The 12 edges of a box: corner pairs whose index differs in one bit (one axis).
_EDGES = np.array([[a, a | bit] for a in range(8) for bit in (1, 2, 4) if not a & bit])


def _screen_boxes(world, k, rot, centre, K, width, height, t_max, margin):
    """Image-space bounding rectangles of the boxes in front of the camera.

    Returns:
        (box index, v0, v1, u0, u1) tuples (half-open pixel ranges, clipped to the image).
    """
    if world.num_boxes == 0:
        return []
    cam = (_box_corners(world, k) - centre) @ rot  # [B, 8, 3] camera coordinates
    z = cam[..., 2]
    keep = (z.min(axis=1) < t_max) & (z.max(axis=1) > _NEAR)
    a, b = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]
    za, zb = a[..., 2], b[..., 2]
    cross = (za - _NEAR) * (zb - _NEAR) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(cross, (_NEAR - za) / (zb - za), 0.0)
    clipped = a + s[..., None] * (b - a)
    pts = np.concatenate([cam, clipped], axis=1)
    valid = np.concatenate([z >= _NEAR, cross], axis=1)
    zz = np.where(valid, pts[..., 2], 1.0)
    u = K[0, 0] * pts[..., 0] / zz + K[0, 2]
    v = K[1, 1] * pts[..., 1] / zz + K[1, 2]
    inf = np.inf
    u_lo = np.where(valid, u, inf).min(axis=1)
    u_hi = np.where(valid, u, -inf).max(axis=1)
    v_lo = np.where(valid, v, inf).min(axis=1)
    v_hi = np.where(valid, v, -inf).max(axis=1)
    keep &= valid.any(axis=1)
    out = []
    for i in np.flatnonzero(keep):
        u0 = int(np.clip(math.floor(u_lo[i] - margin), 0, width))
        u1 = int(np.clip(math.ceil(u_hi[i] + margin) + 1, 0, width))
        v0 = int(np.clip(math.floor(v_lo[i] - margin), 0, height))
        v1 = int(np.clip(math.ceil(v_hi[i] + margin) + 1, 0, height))
        if u1 > u0 and v1 > v0:
            out.append((int(i), v0, v1, u0, u1))
    return out


def _cast(world: _World, k: int, origin: np.ndarray, d: np.ndarray, t_max: float, selections):
    """Nearest hit along origin + t d for every ray.

    Args:
        world: The world.
        k: Frame index (positions of the moving boxes).
        origin: (3,) ray origin, world frame.
        d: [3, ...] ray directions, world frame (any trailing shape).
        t_max: Hits at t >= t_max are ignored.
        selections: (box index, index tuple into the trailing dims of d) pairs: which rays may
            hit which box (culling); boxes not listed are skipped.

    Returns:
        t (ray parameter of the hit, t_max where nothing is hit), instance ids (0 = sky),
        face codes (axis * 2 + (outward normal along +axis), in the primitive's frame).
    """
    shape = d.shape[1:]
    t_best = np.full(shape, float(t_max))
    inst = np.zeros(shape, dtype=np.int32)
    face = np.zeros(shape, dtype=np.int8)
    ox, oy, _ = origin
    dx, dy = d[0], d[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        down = dy > 0
        inv_dy = np.where(down, 1.0 / np.where(down, dy, 1.0), 0.0)
        # Road plane y = 0 between the curbs.
        t = -oy * inv_dy
        x = ox + t * dx
        hit = down & (x > world.curb_left) & (x < world.curb_right) & (t < t_best) & (t > 0)
        t_best[hit] = t[hit]
        inst[hit] = INSTANCE_ROAD
        face[hit] = 2
        # Sidewalk tops y = -SIDEWALK_HEIGHT outside the curbs.
        t = (-SIDEWALK_HEIGHT - oy) * inv_dy
        x = ox + t * dx
        hit = down & ((x <= world.curb_left) | (x >= world.curb_right)) & (t < t_best) & (t > 0)
        t_best[hit] = t[hit]
        inst[hit] = INSTANCE_SIDEWALK
        face[hit] = 2
        # Curb faces x = curb (vertical, from the road up to the sidewalk top).
        for curb, instance, code, toward in (
            (world.curb_right, INSTANCE_CURB_RIGHT, 0, dx > 0),
            (world.curb_left, INSTANCE_CURB_LEFT, 1, dx < 0),
        ):
            t = np.where(toward, (curb - ox) / np.where(toward, dx, 1.0), np.inf)
            y = oy + t * dy
            hit = toward & (y >= -SIDEWALK_HEIGHT) & (y <= 0.0) & (t < t_best) & (t > 0)
            t_best[hit] = t[hit]
            inst[hit] = instance
            face[hit] = code
        # Boxes (slab test in the box frame).
        all_rays = (slice(None),)
        centres = world.centres_at(k)
        for b, sel in selections:
            pid = FIRST_BOX_INSTANCE + b
            c = centres[pid]
            hx, hy, hz = world.prim_half[pid]
            cs, sn = world.prim_cos[pid], world.prim_sin[pid]
            rel = origin - c
            lx, ly, lz = cs * rel[0] - sn * rel[2], rel[1], sn * rel[0] + cs * rel[2]
            dd = d[all_rays + sel]
            if sn != 0.0:
                bx = cs * dd[0] - sn * dd[2]
                bz = sn * dd[0] + cs * dd[2]
            else:
                bx, bz = dd[0], dd[2]
            by = dd[1]
            ix, iy, iz = 1.0 / bx, 1.0 / by, 1.0 / bz
            t1, t2 = (-hx - lx) * ix, (hx - lx) * ix
            x0, x1 = np.fmin(t1, t2), np.fmax(t1, t2)
            t1, t2 = (-hy - ly) * iy, (hy - ly) * iy
            y0, y1 = np.fmin(t1, t2), np.fmax(t1, t2)
            t1, t2 = (-hz - lz) * iz, (hz - lz) * iz
            z0, z1 = np.fmin(t1, t2), np.fmax(t1, t2)
            t_near = np.fmax(np.fmax(x0, y0), z0)
            t_far = np.fmin(np.fmin(x1, y1), z1)
            tb = t_best[sel]
            hit = (t_near <= t_far) & (t_near > 0) & (t_near < tb)
            if not hit.any():
                continue
            axis = np.where(t_near == x0, 0, np.where(t_near == y0, 1, 2))
            d_axis = np.where(axis == 0, bx, np.where(axis == 1, by, bz))
            code = (2 * axis + (d_axis < 0)).astype(np.int8)
            t_best[sel] = np.where(hit, t_near, tb)
            inst[sel] = np.where(hit, pid, inst[sel])
            face[sel] = np.where(hit, code, face[sel])
    return t_best, inst, face


def _pixel_rays(rot, K, width, height, du=0.0, dv=0.0):
    """World ray directions [3, H, W] with unit camera z (ray parameter = depth)."""
    xs = (np.arange(width) + du - K[0, 2]) / K[0, 0]
    ys = (np.arange(height) + dv - K[1, 2]) / K[1, 1]
    return (
        rot[:, 0, None, None] * xs[None, None, :]
        + rot[:, 1, None, None] * ys[None, :, None]
        + rot[:, 2, None, None]
    )


# ----------------------------------------------------------------------------------------
# Textures and shading
# ----------------------------------------------------------------------------------------


@dataclass
class _Hits:
    """Per-hit quantities in the primitive's own frame (flat arrays)."""

    inst: np.ndarray
    axis: np.ndarray
    p: tuple[np.ndarray, np.ndarray, np.ndarray]  # local hit point
    fp: tuple[np.ndarray, np.ndarray, np.ndarray]  # filter width along the local axes
    world_y: np.ndarray

    def take(self, idx: np.ndarray) -> _Hits:
        return _Hits(
            self.inst[idx],
            self.axis[idx],
            tuple(a[idx] for a in self.p),
            tuple(a[idx] for a in self.fp),
            self.world_y[idx],
        )


def _value_noise(table: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    fa, fb = np.floor(a), np.floor(b)
    sa, sb = a - fa, b - fb
    sa = sa * sa * (3.0 - 2.0 * sa)
    sb = sb * sb * (3.0 - 2.0 * sb)
    mask = _NOISE_SIZE - 1
    ia = fa.astype(np.int64) & mask
    ib = fb.astype(np.int64) & mask
    ia1 = (ia + 1) & mask
    row0 = ib * _NOISE_SIZE
    row1 = ((ib + 1) & mask) * _NOISE_SIZE
    v00, v01 = table[row0 + ia], table[row0 + ia1]
    v10, v11 = table[row1 + ia], table[row1 + ia1]
    top = v00 + sa * (v01 - v00)
    bottom = v10 + sa * (v11 - v10)
    return top + sb * (bottom - top)


def _noise(world: _World, s, t, fs, ft, inst) -> np.ndarray:
    """Band-limited fractal value noise with unit std (all octaves on); s: foreshortened axis."""
    off = world.prim_offset[inst]
    total = np.zeros_like(s)
    norm = 0.0
    for (gs, gt, amp), (oa, ob) in zip(_OCTAVES, world.octave_offsets, strict=True):
        norm += amp * amp
        w = np.clip(gs / fs - 1.0, 0.0, 1.0) * np.clip(gt / ft - 1.0, 0.0, 1.0)
        if not w.any():
            continue
        val = _value_noise(world.noise, s / gs + (oa + off[:, 0]), t / gt + (ob + off[:, 1]))
        total += (amp * w) * (val - 0.5)
    return total / (_OCTAVE_STD * math.sqrt(norm))


def _interval(x, w, a, b):
    """Box-filtered indicator of [a, b] (filter width w)."""
    lo, hi = x - w / 2, x + w / 2
    return (np.clip(hi - a, 0.0, b - a) - np.clip(lo - a, 0.0, b - a)) / w


def _pulses(x, w, period, start, width):
    """Box-filtered indicator of the periodic intervals [start + n period, + width)."""

    def integral(y):
        q = np.floor((y - start) / period)
        return q * width + np.minimum(y - start - q * period, width)

    return (integral(x + w / 2) - integral(x - w / 2)) / w


def _mix(a, b, m):
    return a + (b - a) * m[:, None]


def _shade_road(world, h):
    x, z = h.p[0], h.p[2]
    fx, fz = h.fp[0], h.fp[2]
    n = _noise(world, z, x, fz, fx, h.inst)
    base = world.prim_colour[h.inst] * (1.0 + 0.25 * n)[:, None]
    paint = np.zeros_like(x)
    for xm, half, dashed, period, dash, phase in world.markings:
        m = _interval(x, fx, xm - half, xm + half)
        if dashed:
            m = m * _pulses(z, fz, period, phase, dash)
        paint = np.maximum(paint, m)
    white = np.array([0.86, 0.86, 0.82]) * (1.0 + 0.05 * n)[:, None]
    return _mix(base, white, paint)


def _shade_sidewalk(world, h):
    x, z = h.p[0], h.p[2]
    fx, fz = h.fp[0], h.fp[2]
    n = _noise(world, z, x, fz, fx, h.inst)
    gx = _pulses(x, fx, 0.6, 0.0, 0.03)
    gz = _pulses(z, fz, 0.6, 0.0, 0.03)
    groove = 1.0 - (1.0 - gx) * (1.0 - gz)
    return world.prim_colour[h.inst] * ((1.0 + 0.2 * n) * (1.0 - 0.35 * groove))[:, None]


def _shade_plain(world, h, contrast):
    s, t, fs, ft = _face_coords(h)
    n = _noise(world, s, t, fs, ft, h.inst)
    return world.prim_colour[h.inst] * (1.0 + contrast * n)[:, None]


def _face_coords(h):
    """(s, t, fs, ft): s horizontal along the face (z for x-faces, x for z-faces), t vertical."""
    px, py, pz = h.p
    fx, fy, fz = h.fp
    s = np.where(h.axis == 0, pz, px)
    fs = np.where(h.axis == 0, fz, fx)
    t = np.where(h.axis == 1, pz, py)
    ft = np.where(h.axis == 1, fz, fy)
    return s, t, fs, ft


def _shade_wall(world, h):
    s, t, fs, ft = _face_coords(h)
    inst = h.inst
    prm = world.prim_params[inst]
    half = world.prim_half[inst]
    n = _noise(world, s, t, fs, ft, inst)
    colour = world.prim_colour[inst]
    # Coordinates from the box's lower corner: horizontal along the face, height above base.
    hor = s + np.where(h.axis == 0, half[:, 2], half[:, 0])
    up = half[:, 1] - h.p[1]
    vertical = h.axis != 1
    bay, win_w, floor_h, win_h, sill, brick, bay_off = (prm[:, i] for i in range(7))
    wall = colour * (1.0 + 0.18 * n)[:, None]
    # Bricks: mortar lines every 7.5 cm, joints every 25 cm, offset on alternate courses.
    course = np.floor(up / 0.075)
    mortar_h = _pulses(up, ft, 0.075, 0.0, 0.012)
    mortar_v = _pulses(hor + 0.125 * (course % 2), fs, 0.25, 0.0, 0.012)
    mortar = 1.0 - (1.0 - mortar_h) * (1.0 - mortar_v)
    wall = _mix(wall, np.array([0.78, 0.76, 0.72]), 0.7 * mortar * (brick > 0))
    # Floor bands.
    band = _pulses(up, ft, floor_h, floor_h - 0.2, 0.2) * vertical
    wall = wall * (1.0 - 0.25 * band)[:, None]
    # Windows: one per bay and floor (the top 1.5 m of the facade stays blank).
    win = (
        _pulses(hor, fs, bay, bay_off, win_w)
        * _pulses(up, ft, floor_h, sill, win_h)
        * (up < 2.0 * half[:, 1] - 1.5)
        * vertical
    )
    glass = np.array([0.10, 0.13, 0.17]) * (1.0 + 0.4 * n)[:, None] + 0.08 * (
        np.sin(0.7 * hor + 0.3 * up) ** 2
    )[:, None]
    return _mix(wall, glass, win)


def _shade_body(world, h):
    s, t, fs, ft = _face_coords(h)
    inst = h.inst
    half = world.prim_half[inst]
    n = _noise(world, s, t, fs, ft, inst)
    paint = world.prim_colour[inst] * (1.0 + 0.12 * n)[:, None]
    up = half[:, 1] - h.p[1]
    hor = s + np.where(h.axis == 0, half[:, 2], half[:, 0])
    vertical = h.axis != 1
    # Tyres / shadow under the body: a dark band at the bottom.
    low = _interval(up, ft, -1.0, 0.3) * vertical
    out = _mix(paint, np.array([0.05, 0.05, 0.05]) * (1.0 + 0.3 * n)[:, None], low)
    # Front/back faces: lights near the sides and a number plate in the middle.
    ends = h.axis == 2
    width = 2.0 * half[:, 0]
    lights = (
        (_interval(hor, fs, 0.1, 0.35) + _interval(hor, fs, width - 0.35, width - 0.1))
        * _interval(up, ft, 0.5, 0.65) * ends
    )
    out = _mix(out, np.array([0.85, 0.12, 0.10]), lights)
    plate = _interval(hor, fs, width / 2 - 0.26, width / 2 + 0.26) * _interval(
        up, ft, 0.33, 0.45) * ends
    return _mix(out, np.array([0.9, 0.9, 0.85]), plate)


def _shade_cabin(world, h):
    s, t, fs, ft = _face_coords(h)
    inst = h.inst
    half = world.prim_half[inst]
    n = _noise(world, s, t, fs, ft, inst)
    paint = world.prim_colour[inst] * (1.0 + 0.12 * n)[:, None]
    up = half[:, 1] - h.p[1]
    hor = s + np.where(h.axis == 0, half[:, 2], half[:, 0])
    extent = 2.0 * np.where(h.axis == 0, half[:, 2], half[:, 0])
    glass = (
        _interval(hor, fs, 0.1, extent - 0.1)
        * _interval(up, ft, 0.05, 2.0 * half[:, 1] - 0.07)
        * (h.axis != 1)
    )
    dark = np.array([0.08, 0.10, 0.13]) * (1.0 + 0.4 * n)[:, None] + 0.06
    return _mix(paint, dark, glass)


_SHADERS = {
    _M_ROAD: _shade_road,
    _M_SIDEWALK: _shade_sidewalk,
    _M_CURB: lambda world, h: _shade_plain(world, h, 0.2),
    _M_WALL: _shade_wall,
    _M_BODY: _shade_body,
    _M_CABIN: _shade_cabin,
    _M_POLE: lambda world, h: _shade_plain(world, h, 0.2),
}


def _sky(d: np.ndarray) -> np.ndarray:
    """Sky colour from the ray direction [3, N] (world, y down): a smooth gradient."""
    up = -d[1] / np.sqrt((d * d).sum(axis=0))
    a = np.clip(2.5 * up + 0.15, 0.0, 1.0)[:, None]
    horizon = np.array([0.82, 0.86, 0.90])
    zenith = np.array([0.42, 0.58, 0.86])
    return horizon + (zenith - horizon) * a


def _shade(world, k, origin, d, t, inst, face, du, dv, filt):
    """Colour [N, 3] of hits (inst > 0) along flat rays d [3, N] at parameters t."""
    cs, sn = world.prim_cos[inst], world.prim_sin[inst]
    centre = world.centres_at(k)[inst]
    px_w = origin[0] + t * d[0] - centre[:, 0]
    py_w = origin[1] + t * d[1]
    pz_w = origin[2] + t * d[2] - centre[:, 2]
    p = (cs * px_w - sn * pz_w, py_w - centre[:, 1], sn * px_w + cs * pz_w)
    dl = (cs * d[0] - sn * d[2], d[1], sn * d[0] + cs * d[2])
    ul = (cs * du[0] - sn * du[2], np.full_like(t, du[1]), sn * du[0] + cs * du[2])
    vl = (cs * dv[0] - sn * dv[2], np.full_like(t, dv[1]), sn * dv[0] + cs * dv[2])
    axis = (face >> 1).astype(np.int64)
    dk = np.choose(axis, dl)
    ru = np.choose(axis, ul) / dk
    rv = np.choose(axis, vl) / dk
    scale = filt * t
    fp = tuple(
        np.maximum(scale * (np.abs(ul[i] - dl[i] * ru) + np.abs(vl[i] - dl[i] * rv)), 1e-6)
        for i in range(3)
    )
    hits = _Hits(inst, axis, p, fp, py_w)
    albedo = np.empty((t.shape[0], 3))
    material = world.prim_material[inst]
    for m, shader in _SHADERS.items():
        idx = np.flatnonzero(material == m)
        if idx.size:
            albedo[idx] = shader(world, hits.take(idx))
    return albedo * world.prim_shade[inst, face][:, None]


def _render(world: _World, k: int, K: np.ndarray, width: int, height: int, supersample: int):
    """Render frame k: (image [H, W, 3] float32, depth [H, W] float64, instance [H, W])."""
    rot, centre = world.rotations[k], world.centres[k]
    t_max = world.params.max_depth
    boxes = _screen_boxes(world, k, rot, centre, K, width, height, t_max, margin=1.0)
    selections = [(b, (slice(v0, v1), slice(u0, u1))) for b, v0, v1, u0, u1 in boxes]
    d = _pixel_rays(rot, K, width, height)
    t, inst, face = _cast(world, k, centre, d, t_max, selections)
    depth = np.where(inst > 0, t, 0.0)
    du, dv = rot[:, 0] / K[0, 0], rot[:, 1] / K[1, 1]
    n = width * height
    if supersample == 1:
        passes = [(d, t, inst, face)]
    else:
        offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
        passes = []
        for ov in offsets:
            for ou in offsets:
                ds = _pixel_rays(rot, K, width, height, ou, ov)
                passes.append((ds, *_cast(world, k, centre, ds, t_max, selections)))
    colour = np.zeros((n, 3))
    for ds, ts, insts, faces in passes:
        flat_d = ds.reshape(3, n)
        flat_inst = insts.reshape(n)
        hit = np.flatnonzero(flat_inst > 0)
        sky = np.flatnonzero(flat_inst == 0)
        rgb = np.empty((n, 3))
        rgb[sky] = _sky(flat_d[:, sky])
        rgb[hit] = _shade(world, k, centre, flat_d[:, hit], ts.reshape(n)[hit], flat_inst[hit],
                          faces.reshape(n)[hit], du, dv, _FILTER / supersample)
        colour += rgb
    colour *= world.gains[k] / len(passes)
    image = np.clip(colour, 0.0, 1.0).reshape(height, width, 3).astype(np.float32)
    return image, depth, inst


# ----------------------------------------------------------------------------------------
# Lidar
# ----------------------------------------------------------------------------------------


def _lidar_scan(world: _World, k: int, K: np.ndarray, width: int, height: int,
                azimuth_steps: int = LIDAR_AZIMUTH_STEPS) -> np.ndarray:
    """A 64-beam scan of frame k in the velodyne frame, [N, 4] float32 (x, y, z, reflectance)."""
    rot, centre = world.rotations[k], world.centres[k]
    t_max = world.params.max_depth
    lidar_cam = VELO_TO_CAM_T + CAM2_FROM_CAM0  # lidar centre in the cam-2 frame
    origin = centre + rot @ lidar_cam
    elev = np.radians(LIDAR_ELEVATIONS_DEG)[:, None]
    step = 2.0 * math.pi / azimuth_steps
    azim = -math.pi + (np.arange(azimuth_steps) + 0.5) * step
    dir_velo = np.stack(
        [np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim),
         np.sin(elev) * np.ones_like(azim)]
    )  # [3, beams, az]
    dir_world = np.einsum("ij,jk,k...->i...", rot, VELO_TO_CAM_R, dir_velo)
    # Cull boxes by range and by azimuth sector (as seen from the lidar).
    selections = []
    if world.num_boxes:
        corners = _box_corners(world, k)  # [B, 8, 3]
        velo = (((corners - origin) @ rot) @ VELO_TO_CAM_R)  # velodyne axes
        az = np.arctan2(velo[..., 1], velo[..., 0])
        mid = np.arctan2(velo[..., 1].mean(1), velo[..., 0].mean(1))
        rel = (az - mid[:, None] + math.pi) % (2 * math.pi) - math.pi
        lo, hi = mid + rel.min(1), mid + rel.max(1)
        near = np.linalg.norm(velo, axis=2).min(1) - np.linalg.norm(
            2 * world.prim_half[FIRST_BOX_INSTANCE:], axis=1)
        for b in np.flatnonzero(near < t_max):
            c0 = math.floor((lo[b] + math.pi) / step - 0.5) - 1
            c1 = math.ceil((hi[b] + math.pi) / step - 0.5) + 1
            cols = np.arange(c0, c1 + 1) % azimuth_steps
            selections.append((int(b), (slice(None), cols)))
    t, inst, _ = _cast(world, k, origin, dir_world, t_max, selections)
    hit = inst > 0
    points_w = origin[:, None] + t[hit] * dir_world[:, hit]
    inst_hit = inst[hit]
    cam = rot.T @ (points_w - centre[:, None])  # cam-2 coordinates
    z = cam[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * cam[0] / z + K[0, 2]
        v = K[1, 1] * cam[1] / z + K[1, 2]
    in_view = (z > _NEAR) & (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)
    keep = ~in_view
    idx = np.flatnonzero(in_view)
    if idx.size:
        # Keep in-view points only where the camera sees the same surface point.
        ray = rot @ (cam[:, idx] / z[idx])  # unit camera z: ray parameter = depth
        boxes = _screen_boxes(world, k, rot, centre, K, width, height, t_max, margin=1.0)
        sel = []
        for b, v0, v1, u0, u1 in boxes:
            m = np.flatnonzero((u[idx] >= u0 - 1) & (u[idx] <= u1) & (v[idx] >= v0 - 1)
                               & (v[idx] <= v1))
            if m.size:
                sel.append((b, (m,)))
        t_cam, _, _ = _cast(world, k, centre, ray, t_max, sel)
        visible = (t_cam >= z[idx] * (1.0 - 1e-9)) & (z[idx] < t_max)
        keep[idx[visible]] = True
    velo = VELO_TO_CAM_R.T @ (cam[:, keep] - lidar_cam[:, None])
    refl = world.prim_reflectance[inst_hit[keep]]
    return np.concatenate([velo, refl[None]], axis=0).T.astype(np.float32)


# ----------------------------------------------------------------------------------------
# make_scene
# ----------------------------------------------------------------------------------------


def make_scene(
    width: int = 128,
    height: int = 64,
    num_frames: int = 3,
    seed: int = 0,
    camera_height: float = 1.65,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
    moving_objects: int = 0,
    lead_car: bool = False,
    intrinsics: tuple[float, float, float, float] = KITTI_INTRINSICS,
    speed_range: tuple[float, float] = (0.6, 1.4),
    standstill_fraction: float = 0.0,
    creep_fraction: float = 0.0,
    oscillation_deg: float = 0.0,
    brightness_jitter: float = 0.0,
    supersample: int = 1,
    max_depth: float = 100.0,
) -> SyntheticScene:
    """Render a short synthetic driving sequence in memory, with exact ground truth.

    The defaults give a clean static scene (no moving objects, no standstill, rigid mount,
    constant brightness): warping any frame into another with the GT depth and pose
    reproduces it on co-visible pixels. The world depends only on ``seed`` and the scene
    settings, not on the image size, so the same scene can be rendered at several sizes.

    Args:
        width: Image width in pixels (>= 8).
        height: Image height in pixels (>= 8).
        num_frames: Number of consecutive frames F (>= 1).
        seed: Random seed; the scene is sequence 0 of the CLI with this seed.
        camera_height: Camera height above the road in metres, in (0.3, 10].
        pitch_deg: Camera pitch in degrees (positive = looking down), e.g. 2.18 for
            Cityscapes-like data (with ``camera_height=1.22``).
        roll_deg: Camera roll in degrees.
        moving_objects: Number of cars driving in the other lanes (0 = static world).
        lead_car: Add a car ahead in the ego lane moving at exactly the ego speed (it stays
            near the epipole).
        intrinsics: Normalised (fx, fy, cx, cy): row 0 times the width, row 1 times the
            height.
        speed_range: (min, max) cruise speed drawn per sequence, metres per frame.
        standstill_fraction: Fraction of frame steps standing still (exactly zero motion),
            as one block.
        creep_fraction: Fraction of frame steps creeping (0.02-0.1 m per frame) next to it.
        oscillation_deg: Amplitude of a small pitch oscillation (roll: half of it) of the
            camera about its centre, driven by the distance travelled.
        brightness_jitter: Each frame gets a global brightness gain in 1 +- this value.
        supersample: s x s colour rays per pixel (1 = one ray through the pixel centre).
        max_depth: Surfaces farther than this z-depth (metres) are not rendered (sky).

    Returns:
        The rendered ``SyntheticScene``.

    Raises:
        ValueError: For out-of-range settings (all problems in one message).
    """
    if width < 8 or height < 8:
        raise ValueError(f"width and height must be >= 8, got {width} x {height}")
    if not 1 <= supersample <= 4:
        raise ValueError(f"supersample must be in [1, 4], got {supersample}")
    if len(intrinsics) != 4 or intrinsics[0] <= 0 or intrinsics[1] <= 0:
        raise ValueError(f"intrinsics must be (fx, fy, cx, cy) with fx, fy > 0, got {intrinsics}")
    params = _Params(
        num_frames=num_frames,
        camera_height=float(camera_height),
        pitch_deg=float(pitch_deg),
        roll_deg=float(roll_deg),
        moving_objects=int(moving_objects),
        lead_car=bool(lead_car),
        speed_range=(float(speed_range[0]), float(speed_range[1])),
        standstill_fraction=float(standstill_fraction),
        creep_fraction=float(creep_fraction),
        oscillation_deg=float(oscillation_deg),
        brightness_jitter=float(brightness_jitter),
        max_depth=float(max_depth),
    )
    world = _build_world([int(seed), 0], params)
    K = _intrinsics(width, height, intrinsics)
    return _scene_from_world(world, K, width, height, supersample)


def _scene_from_world(world: _World, K, width, height, supersample) -> SyntheticScene:
    p = world.params
    frames = [_render(world, k, K, width, height, supersample) for k in range(p.num_frames)]
    images = np.stack([f[0] for f in frames])
    depths = np.stack([f[1] for f in frames])
    instances = np.stack([f[2] for f in frames])
    poses = np.tile(np.eye(4), (p.num_frames, 1, 1))
    poses[:, :3, :3] = world.rotations
    poses[:, :3, 3] = world.centres
    pitch, roll = math.radians(p.pitch_deg), math.radians(p.roll_deg)
    normal = np.array([math.cos(pitch) * math.sin(roll), math.cos(pitch) * math.cos(roll),
                       math.sin(pitch)])
    first = FIRST_BOX_INSTANCE
    return SyntheticScene(
        images=images,
        depths=depths,
        labels=world.prim_label[instances],
        dynamic_masks=world.prim_moving[instances],
        instances=instances,
        poses=poses,
        K=K,
        normal=normal,
        normals=world.normals.copy(),
        height=p.camera_height,
        pitch_deg=p.pitch_deg,
        roll_deg=p.roll_deg,
        speeds=world.speeds.copy(),
        motion_states=world.states.copy(),
        cruise_speed=world.cruise_speed,
        brightness=world.gains.copy(),
        curb_x=(world.curb_left, world.curb_right),
        box_centres=np.stack([world.centres_at(k)[first:] for k in range(p.num_frames)]),
        box_half_sizes=world.prim_half[first:].copy(),
        box_yaws=np.arctan2(world.prim_sin[first:], world.prim_cos[first:]),
        box_labels=world.prim_label[first:].copy(),
        lead_car_instances=world.lead_instances,
        max_depth=p.max_depth,
    )



# ----------------------------------------------------------------------------------------
# Dataset writers
# ----------------------------------------------------------------------------------------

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


def _write_png(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if array.ndim == 3:
        array = np.ascontiguousarray(array[..., ::-1])  # RGB -> BGR for OpenCV
    if not cv2.imwrite(str(path), array):
        raise OSError(f"could not write {path}")


def _to_uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)


def _depth_png(depth: np.ndarray) -> np.ndarray:
    return np.clip(np.round(depth * 256.0), 0, 65535).astype(np.uint16)


def _write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def _write_json(path: Path, obj) -> None:
    _write_text(path, json.dumps(obj, indent=2) + "\n")


def kitti_drive_name(index: int) -> str:
    """Folder of sequence ``index`` in the KITTI layout, relative to the dataset root."""
    return f"{KITTI_DATE}/{KITTI_DATE}_drive_{index:04d}_sync"


def cityscapes_stem(sequence: int, frame: int) -> str:
    """Cityscapes-style file stem of frame ``frame`` of sequence ``sequence``."""
    return f"{CITY}_{sequence:06d}_{frame:06d}"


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


def _cityscapes_camera_json(world: _World, K: np.ndarray) -> dict:
    p = world.params
    return {
        "extrinsic": {
            "baseline": 0.22,
            "pitch": math.radians(p.pitch_deg),
            "roll": math.radians(p.roll_deg),
            "x": 1.7,
            "y": 0.0,
            "yaw": 0.0,
            "z": p.camera_height,
        },
        "intrinsic": {"fx": K[0, 0], "fy": K[1, 1], "u0": K[0, 2], "v0": K[1, 2]},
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


def _write_cityscapes_sequence(root: Path, world: _World, index: int, K, width, height,
                               supersample, role, test_offset, jpeg_quality, progress) -> None:
    num_frames = world.params.num_frames
    camera = _cityscapes_camera_json(world, K)
    if role == "test":
        full_height = math.ceil(4 * height / 3)
        for k in range(num_frames):
            image, depth, _ = _render(world, k, K, width, full_height, supersample)
            stem = cityscapes_stem(index, k)
            _write_png(root / "leftImg8bit" / "test" / CITY / f"{stem}_leftImg8bit.png",
                       _to_uint8(image))
            _write_json(root / "camera_trainvaltest" / "camera" / "test" / CITY
                        / f"{stem}_camera.json", camera)
            gt = root / "splits" / "synthetic" / "gt_depths" / f"{test_offset + k:03d}_depth.npy"
            gt.parent.mkdir(parents=True, exist_ok=True)
            np.save(gt, depth.astype(np.float32))
            progress(1)
        return
    frames = []
    for k in range(num_frames):
        frames.append(_to_uint8(_render(world, k, K, width, height, supersample)[0]))
        progress(1)
    cam_txt = ",".join(f"{v:f}" for v in K.ravel()) + "\n"
    for k in range(1, num_frames - 1):
        stem = cityscapes_stem(index, k)
        triplet = np.concatenate(frames[k - 1 : k + 2], axis=1)[..., ::-1]
        path = root / CITY / f"{stem}.jpg"
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), np.ascontiguousarray(triplet),
                           [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]):
            raise OSError(f"could not write {path}")
        _write_text(root / CITY / f"{stem}_cam.txt", cam_txt)
        _write_json(root / "camera_trainvaltest" / "camera" / "train" / CITY
                    / f"{stem}_camera.json", camera)


def _sequence_job(job: dict, progress=None) -> dict:
    """Render and write one sequence (top level so that worker processes can run it)."""
    progress = progress or (lambda n: None)
    params = _Params(**job["params"])
    world = _build_world([job["seed"], job["index"]], params)
    K = np.asarray(job["K"])
    root = Path(job["out"])
    if job["layout"] == "kitti":
        _write_kitti_sequence(root, world, job["index"], K, job["width"], job["height"],
                              job["supersample"], progress)
    else:
        _write_cityscapes_sequence(root, world, job["index"], K, job["width"], job["height"],
                                   job["supersample"], job["role"], job["test_offset"],
                                   job["jpeg_quality"], progress)
    return {
        "index": job["index"],
        "split": job["role"],
        "cruise_speed": world.cruise_speed,
        "lead_car": bool(world.lead_instances),
        "standstill_steps": int((world.states == STANDSTILL).sum()),
        "creep_steps": int((world.states == CREEP).sum()),
        "moving_cars": int(world.prim_moving.sum() // 2),
    }


def _split_lines(layout: str, index: int, num_frames: int, role: str) -> list[str]:
    frames = range(num_frames) if role == "test" else range(1, num_frames - 1)
    if layout == "kitti":
        return [f"{kitti_drive_name(index)} {k} l" for k in frames]
    return [f"{CITY} {cityscapes_stem(index, k)}" for k in frames]


# ----------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------

_LAYOUT_DEFAULTS = {
    "kitti": {"width": 640, "height": 192, "camera_height": 1.65, "pitch": 0.0,
              "intrinsics": KITTI_INTRINSICS},
    "cityscapes": {"width": 1024, "height": 384, "camera_height": 1.22, "pitch": 2.18,
                   "intrinsics": CITYSCAPES_INTRINSICS},
}


def _int_range(lo: int, hi: int | None = None):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < lo or (hi is not None and value > hi):
            bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
            raise argparse.ArgumentTypeError(f"must be an integer {bound}, got {text!r}")
        return value

    return parse


def _float_range(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and (
            value < hi if hi_open else value <= hi)
        if not ok:
            left, right = "(" if lo_open else "[", ")" if hi_open else "]"
            raise argparse.ArgumentTypeError(
                f"must be a number in {left}{lo:g}, {hi:g}{right}, got {text!r}")
        return value

    return parse


def _float_list(count: int, what: str):
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            values = ()
        if len(values) != count or not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return values

    return parse


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m monopp.data.synthetic``."""
    parser = OneLineParser(
        prog="python -m monopp.data.synthetic",
        description="Write a synthetic driving dataset with exact ground truth (depth, poses, "
        "dynamic masks, lidar) in the KITTI raw or the preprocessed Cityscapes layout. Layout-"
        "dependent defaults: kitti 640x192, 1.65 m, pitch 0, K (0.58, 1.92, 0.5, 0.5); "
        "cityscapes 1024x384, 1.22 m, pitch 2.18 deg, K (1.10475, 2.94961, 0.53563, 0.66815).",
    )
    add = parser.add_argument
    add("--out", required=True, metavar="DIR", help="output directory (must be absent or empty)")
    add("--layout", choices=("kitti", "cityscapes"), default="kitti", help="dataset layout")
    add("--sequences", type=_int_range(1, 10000), default=4, metavar="N",
        help="number of sequences")
    add("--frames", type=_int_range(3, 100000), default=50, metavar="F",
        help="frames per sequence (>= 3)")
    add("--width", type=_int_range(8, 8192), default=None, metavar="W",
        help="image width in pixels")
    add("--height", type=_int_range(8, 8192), default=None, metavar="H",
        help="image height in pixels")
    add("--camera-height", type=_float_range(0.3, 10.0, lo_open=True), default=None,
        metavar="M", help="camera height above the road (m)")
    add("--pitch", type=_float_range(-30.0, 30.0, True, True), default=None,
        metavar="DEG", help="camera pitch in degrees, positive = looking down")
    add("--roll", type=_float_range(-30.0, 30.0, True, True), default=0.0,
        metavar="DEG", help="camera roll in degrees")
    add("--intrinsics", type=_float_list(4, "4 comma-separated numbers fx,fy,cx,cy"),
        default=None, metavar="FX,FY,CX,CY",
        help="normalised fx,fy,cx,cy (row 0 x width, row 1 x height)")
    add("--seed", type=_int_range(0), default=0, metavar="S", help="random seed")
    add("--moving-objects", type=_int_range(0, 100), default=4, metavar="K",
        help="moving cars per sequence (other lanes)")
    add("--lead-car-fraction", type=_float_range(0.0, 1.0), default=0.5,
        help="fraction of sequences with a car ahead at exactly the ego speed")
    add("--standstill-fraction", type=_float_range(0.0, 1.0), default=0.05,
        help="fraction of frame steps standing still (|T| = 0)")
    add("--creep-fraction", type=_float_range(0.0, 1.0), default=0.05,
        help="fraction of frame steps creeping (0.02-0.1 m per frame)")
    add("--speed-range", type=_float_list(2, "MIN,MAX metres per frame"), default=(0.6, 1.4),
        metavar="MIN,MAX", help="cruise speed range, metres per frame")
    add("--oscillation", type=_float_range(0.0, 5.0), default=0.0,
        help="pitch oscillation amplitude in degrees (roll: half)")
    add("--brightness-jitter", type=_float_range(0.0, 1.0, hi_open=True), default=0.0,
        help="per-frame global brightness gain in 1 +- this")
    add("--supersample", type=_int_range(1, 4), default=1, help="s x s colour rays per pixel")
    add("--max-depth", type=_float_range(5.0, 250.0), default=100.0,
        help="render distance (z-depth, m); farther surfaces are sky")
    add("--val-sequences", type=_int_range(0), default=None,
        help="held-out validation sequences (default: 10%%, at least 1 if >= 2 sequences)")
    add("--test-sequences", type=_int_range(0), default=None,
        help="held-out test sequences (default: 10%%, at least 1 if >= 3 sequences)")
    add("--jpeg-quality", type=_int_range(1, 100), default=95,
        help="JPEG quality of the cityscapes triplets")
    add("--workers", type=_int_range(1, 256), default=1, help="processes (one sequence each)")
    add("--overwrite", action="store_true",
        help="replace an existing output directory written by this generator")
    add("--quiet", action="store_true", help="no progress bar")
    return parser


def _resolve(args, parser) -> None:
    defaults = _LAYOUT_DEFAULTS[args.layout]
    for name in ("width", "height", "camera_height", "pitch", "intrinsics"):
        if getattr(args, name) is None:
            setattr(args, name, defaults[name])
    n = args.sequences
    if args.val_sequences is None:
        args.val_sequences = max(1, round(0.1 * n)) if n >= 2 else 0
    if args.test_sequences is None:
        args.test_sequences = max(1, round(0.1 * n)) if n >= 3 else 0
    if args.val_sequences + args.test_sequences > n:
        parser.error(f"argument --val-sequences: {args.val_sequences} val + "
                     f"{args.test_sequences} test sequences exceed --sequences {n}")
    lo, hi = args.speed_range
    if not 0.0 <= lo <= hi <= 5.0:
        parser.error(f"argument --speed-range: must satisfy 0 <= MIN <= MAX <= 5, got "
                     f"{lo:g},{hi:g}")
    if args.standstill_fraction + args.creep_fraction > 1.0:
        parser.error("argument --standstill-fraction: standstill + creep fractions exceed 1")
    fx, fy, _, _ = args.intrinsics
    if fx <= 0 or fy <= 0:
        parser.error("argument --intrinsics: fx and fy must be > 0")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        parser.error(f"argument --out: {str(out)!r} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not args.overwrite:
            parser.error(f"argument --out: {str(out)!r} exists and is not empty "
                         "(pass --overwrite to replace it)")
        if not (out / "synthetic_info.json").is_file():
            parser.error(f"argument --out: refusing to replace {str(out)!r}: it was not "
                         "written by this generator (no synthetic_info.json)")


def _roles(args) -> list[str]:
    n_train = args.sequences - args.val_sequences - args.test_sequences
    return ["train"] * n_train + ["val"] * args.val_sequences + ["test"] * args.test_sequences


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit status.

    Args:
        argv: Arguments (default: ``sys.argv[1:]``).

    Returns:
        0 on success (argument errors exit with status 2).
    """
    from tqdm import tqdm

    parser = build_parser()
    args = parser.parse_args(argv)
    _resolve(args, parser)
    out = Path(args.out)
    if out.is_dir() and any(out.iterdir()):
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {
        "layout": args.layout,
        "sequences": args.sequences,
        "frames": args.frames,
        "width": args.width,
        "height": args.height,
        "camera_height": args.camera_height,
        "pitch_deg": args.pitch,
        "roll_deg": args.roll,
        "intrinsics": list(args.intrinsics),
        "seed": args.seed,
        "moving_objects": args.moving_objects,
        "lead_car_fraction": args.lead_car_fraction,
        "standstill_fraction": args.standstill_fraction,
        "creep_fraction": args.creep_fraction,
        "speed_range": list(args.speed_range),
        "oscillation_deg": args.oscillation,
        "brightness_jitter": args.brightness_jitter,
        "supersample": args.supersample,
        "max_depth": args.max_depth,
        "val_sequences": args.val_sequences,
        "test_sequences": args.test_sequences,
        "jpeg_quality": args.jpeg_quality,
    }
    info = {"generator": "monopp.data.synthetic", "layout": args.layout, "complete": False,
            "settings": settings}
    _write_json(out / "synthetic_info.json", info)  # marks the folder as ours (--overwrite)

    K = _intrinsics(args.width, args.height, args.intrinsics)
    roles = _roles(args)
    # The lead car is drawn per sequence from (seed, index) only, like the rest of the scene.
    jobs, test_offset = [], 0
    for index, role in enumerate(roles):
        lead = np.random.default_rng([args.seed, index, 7]).random() < args.lead_car_fraction
        params = dict(
            num_frames=args.frames, camera_height=args.camera_height, pitch_deg=args.pitch,
            roll_deg=args.roll, moving_objects=args.moving_objects, lead_car=bool(lead),
            speed_range=tuple(args.speed_range), standstill_fraction=args.standstill_fraction,
            creep_fraction=args.creep_fraction, oscillation_deg=args.oscillation,
            brightness_jitter=args.brightness_jitter, max_depth=args.max_depth,
        )
        jobs.append(dict(
            index=index, role=role, seed=args.seed, params=params, K=K.tolist(),
            out=str(out), layout=args.layout, width=args.width, height=args.height,
            supersample=args.supersample, test_offset=test_offset,
            jpeg_quality=args.jpeg_quality,
        ))
        if role == "test":
            test_offset += args.frames

    total = args.sequences * args.frames
    with tqdm(total=total, desc=f"synthetic {args.layout}", unit="frame",
              disable=args.quiet) as bar:
        if args.workers == 1:
            summaries = [_sequence_job(job, bar.update) for job in jobs]
        else:
            import multiprocessing

            summaries = []
            with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
                for summary in pool.imap(_sequence_job, jobs):
                    summaries.append(summary)
                    bar.update(args.frames)

    if args.layout == "kitti":
        cam_to_cam, velo_to_cam, imu_to_velo = kitti_calib_text(K, args.width, args.height)
        _write_text(out / KITTI_DATE / "calib_cam_to_cam.txt", cam_to_cam)
        _write_text(out / KITTI_DATE / "calib_velo_to_cam.txt", velo_to_cam)
        _write_text(out / KITTI_DATE / "calib_imu_to_velo.txt", imu_to_velo)
    split_dir = out / "splits" / "synthetic"
    for split in ("train", "val", "test"):
        lines = []
        for index, role in enumerate(roles):
            if role == split:
                lines += _split_lines(args.layout, index, args.frames, role)
        _write_text(split_dir / f"{split}_files.txt", "".join(line + "\n" for line in lines))
    info["complete"] = True
    info["K"] = K.tolist()
    info["sequences"] = summaries
    _write_json(out / "synthetic_info.json", info)
    return 0


def ensure_dataset(cfg, quiet: bool = False) -> Path:
    """Generate the synthetic dataset a config trains on, unless it is already there.

    Writes the KITTI raw layout to ``cfg.data_path`` at the training size (``cfg.width`` x
    ``cfg.height``) with the config's camera height, pitch and roll and the generation
    settings of ``cfg.synthetic``. A complete dataset written by this generator with the same
    settings is reused; an incomplete one (an interrupted run) is regenerated; anything else
    at that path is an error, never overwritten.

    Args:
        cfg: a :class:`monopp.config.DataConfig` with ``dataset`` "synthetic".
        quiet: no progress bar.

    Returns:
        The dataset folder.

    Raises:
        ValueError: ``cfg.data_path`` holds something that is not a matching synthetic dataset.
    """
    root = Path(cfg.data_path)
    sy = cfg.synthetic
    wanted = _wanted_settings(cfg)
    info_path = root / "synthetic_info.json"
    overwrite = False
    if info_path.is_file():
        info = json.loads(info_path.read_text())
        settings = info.get("settings", {})
        same = all(settings.get(k) == v for k, v in wanted.items())
        if info.get("complete") and same:
            return root
        if info.get("complete") and not same:
            raise _other_settings(root, settings, wanted)
        overwrite = True  # an interrupted generation: ours, incomplete
    elif root.exists() and any(root.iterdir()):
        raise ValueError(
            f"data.data_path: '{root}' exists and is not a synthetic dataset "
            "(no synthetic_info.json); refusing to write into it"
        )
    argv = [
        "--out", str(root), "--layout", "kitti",
        "--sequences", str(sy.sequences), "--frames", str(sy.frames),
        "--width", str(cfg.width), "--height", str(cfg.height),
        "--camera-height", repr(cfg.camera_height), "--pitch", repr(cfg.camera_pitch_deg),
        "--roll", repr(cfg.camera_roll_deg), "--seed", str(sy.seed),
        "--moving-objects", str(sy.moving_objects),
        "--lead-car-fraction", repr(sy.lead_car_fraction),
        "--standstill-fraction", repr(sy.standstill_fraction),
        "--creep-fraction", repr(sy.creep_fraction),
        "--val-sequences", str(sy.val_sequences), "--test-sequences", str(sy.test_sequences),
    ]  # fmt: skip
    if overwrite:
        argv.append("--overwrite")
    if quiet:
        argv.append("--quiet")
    main(argv)
    return root


def _wanted_settings(cfg) -> dict:
    """The generation settings a DataConfig asks for (as synthetic_info.json records them)."""
    sy = cfg.synthetic
    return {
        "layout": "kitti",
        "sequences": sy.sequences,
        "frames": sy.frames,
        "width": cfg.width,
        "height": cfg.height,
        "camera_height": cfg.camera_height,
        "pitch_deg": cfg.camera_pitch_deg,
        "roll_deg": cfg.camera_roll_deg,
        "seed": sy.seed,
        "moving_objects": sy.moving_objects,
        "lead_car_fraction": sy.lead_car_fraction,
        "standstill_fraction": sy.standstill_fraction,
        "creep_fraction": sy.creep_fraction,
        "val_sequences": sy.val_sequences,
        "test_sequences": sy.test_sequences,
    }


def _other_settings(root: Path, settings: dict, wanted: dict) -> ValueError:
    differ = sorted(k for k, v in wanted.items() if settings.get(k) != v)
    return ValueError(
        f"data.data_path: '{root}' holds a synthetic dataset made with other settings "
        f"({', '.join(differ)}); delete it or point data.data_path elsewhere"
    )


def wait_for_dataset(cfg, timeout_s: float = 600.0, poll_s: float = 0.5) -> Path:
    """Wait until another process has finished :func:`ensure_dataset` for ``cfg``.

    Under torchrun only rank 0 generates the dataset; the other ranks wait here, so that no
    two processes write the same folder.

    Args:
        cfg: a :class:`monopp.config.DataConfig` with ``dataset`` "synthetic".
        timeout_s: How long to wait for a complete dataset with ``cfg``'s settings.
        poll_s: Seconds between looks at ``synthetic_info.json``.

    Returns:
        The dataset folder.

    Raises:
        ValueError: The folder holds a complete dataset made with other settings, or no
            complete dataset appeared within ``timeout_s``.
    """
    root = Path(cfg.data_path)
    info_path = root / "synthetic_info.json"
    wanted = _wanted_settings(cfg)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            info = json.loads(info_path.read_text())
        except (OSError, ValueError):  # not there yet, or being written
            info = {}
        if info.get("complete"):
            settings = info.get("settings", {})
            if all(settings.get(k) == v for k, v in wanted.items()):
                return root
            raise _other_settings(root, settings, wanted)
        if time.monotonic() >= deadline:
            raise ValueError(
                f"data.data_path: no complete synthetic dataset appeared in '{root}' within "
                f"{timeout_s:g} s (the first process generates it; did it fail?)"
            )
        time.sleep(poll_s)


if __name__ == "__main__":
    sys.exit(main())
