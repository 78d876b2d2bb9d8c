"""The sensor rig: intrinsics presets, the camera matrix, the camera and lidar extrinsics.

``_intrinsics`` turns normalised (fx, fy, cx, cy) into K in pixels and rounds every entry to 7
significant digits, so the K written to disk (``%e`` / ``%f`` text, json) is exactly the K the
frames were rendered with. The extrinsics are KITTI-like: cam 2 is the rendered camera, cam 0
(the rectified reference) sits 6 cm to its right, and the velodyne 8 cm above and 27 cm behind
cam 0 (``X_cam2 = X_cam0 + CAM2_FROM_CAM0``, ``X_cam0 = VELO_TO_CAM_R X_velo + VELO_TO_CAM_T``).
``FPS`` is the frame rate the KITTI layout records.
"""

from __future__ import annotations

import numpy as np

KITTI_INTRINSICS = (0.58, 1.92, 0.5, 0.5)
CITYSCAPES_INTRINSICS = (1.10475, 2.94961, 0.53563, 0.66815)
FPS = 10
# The sensor rig (KITTI-like). X_cam2 = X_cam0 + CAM2_FROM_CAM0; X_cam0 = R X_velo + T.
VELO_TO_CAM_R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
VELO_TO_CAM_T = np.array([0.0, -0.08, -0.27])
CAM2_FROM_CAM0 = np.array([0.06, 0.0, 0.0])
CAM3_FROM_CAM0 = np.array([-0.48, 0.0, 0.0])


def _intrinsics(width: int, height: int, normalised) -> np.ndarray:
    fx, fy, cx, cy = normalised
    vals = [fx * width, fy * height, cx * width, cy * height]
    # Round to 7 significant digits: exactly what "%e" (KITTI calib) writes and parses back.
    fx, fy, cx, cy = (float(f"{v:.6e}") for v in vals)
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
