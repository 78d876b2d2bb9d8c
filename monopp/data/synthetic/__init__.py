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

Modules
-------
* ``world``: scene parameters, the ego trajectory, the road layout and the primitives
  (``_build_world``); the label, instance and motion-state ids.
* ``rig``: intrinsics presets, the camera matrix K, the camera and lidar extrinsics.
* ``raycast``: analytic nearest hits of rays (road, sidewalks, curbs, boxes), box culling.
* ``shading``: textures, the per-material shaders and the sky.
* ``render``: one camera frame (image, depth, instances), supersampling.
* ``lidar``: the 64-beam velodyne scan of a frame.
* ``scene``: ``make_scene`` and the in-memory ``SyntheticScene``.
* ``layout_kitti``, ``layout_cityscapes``: one sequence in each on-disk layout; ``writers``:
  the file writers they share.
* ``generate``: the driver that writes a whole dataset; ``cli``: the command line
  (``__main__`` runs it).
* ``dataset``: ``ensure_dataset`` / ``wait_for_dataset`` for training configs.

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

Reproducibility: sequence i of a run with seed S depends only on (S, i) and the scene
settings (not on the number of sequences, image size or layout); ``make_scene(seed=S)``
renders sequence 0 of seed S. Re-running the CLI with the same arguments writes the same
bytes.
"""

from monopp.data.synthetic.cli import build_parser, main
from monopp.data.synthetic.dataset import ensure_dataset, wait_for_dataset
from monopp.data.synthetic.layout_cityscapes import CITY, cityscapes_stem
from monopp.data.synthetic.layout_kitti import KITTI_DATE, kitti_calib_text, kitti_drive_name
from monopp.data.synthetic.lidar import LIDAR_AZIMUTH_STEPS, LIDAR_ELEVATIONS_DEG
from monopp.data.synthetic.rig import (
    CAM2_FROM_CAM0,
    CAM3_FROM_CAM0,
    CITYSCAPES_INTRINSICS,
    FPS,
    KITTI_INTRINSICS,
    VELO_TO_CAM_R,
    VELO_TO_CAM_T,
)
from monopp.data.synthetic.scene import SyntheticScene, make_scene
from monopp.data.synthetic.world import (
    BUILDING,
    CREEP,
    CRUISE,
    FIRST_BOX_INSTANCE,
    INSTANCE_CURB_LEFT,
    INSTANCE_CURB_RIGHT,
    INSTANCE_ROAD,
    INSTANCE_SIDEWALK,
    INSTANCE_SKY,
    LABEL_NAMES,
    MOVING_CAR,
    PARKED_CAR,
    POLE,
    ROAD,
    SIDEWALK,
    SIDEWALK_HEIGHT,
    SKY,
    STANDSTILL,
)

__all__ = [
    "BUILDING",
    "CAM2_FROM_CAM0",
    "CAM3_FROM_CAM0",
    "CITY",
    "CITYSCAPES_INTRINSICS",
    "CREEP",
    "CRUISE",
    "FIRST_BOX_INSTANCE",
    "FPS",
    "INSTANCE_CURB_LEFT",
    "INSTANCE_CURB_RIGHT",
    "INSTANCE_ROAD",
    "INSTANCE_SIDEWALK",
    "INSTANCE_SKY",
    "KITTI_DATE",
    "KITTI_INTRINSICS",
    "LABEL_NAMES",
    "LIDAR_AZIMUTH_STEPS",
    "LIDAR_ELEVATIONS_DEG",
    "MOVING_CAR",
    "PARKED_CAR",
    "POLE",
    "ROAD",
    "SIDEWALK",
    "SIDEWALK_HEIGHT",
    "SKY",
    "STANDSTILL",
    "SyntheticScene",
    "VELO_TO_CAM_R",
    "VELO_TO_CAM_T",
    "build_parser",
    "cityscapes_stem",
    "ensure_dataset",
    "kitti_calib_text",
    "kitti_drive_name",
    "main",
    "make_scene",
    "wait_for_dataset",
]
