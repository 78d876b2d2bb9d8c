"""In-memory sequences: ``make_scene`` and the ``SyntheticScene`` it returns.

``make_scene(...)`` builds the world of sequence 0 of a seed, renders every frame and returns a
``SyntheticScene``: images, exact depths, labels, dynamic masks, instances, poses, K, road
normals and the boxes of the world (what unit tests and the training demo use).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from monopp.data.synthetic.render import _render
from monopp.data.synthetic.rig import KITTI_INTRINSICS, _intrinsics
from monopp.data.synthetic.world import FIRST_BOX_INSTANCE, _build_world, _Params, _World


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
