"""KITTI ground-truth depth for evaluation, exactly as PROTOCOL.md C.1-C.4 describes.

The community protocol (monodepth v1/2) is reproduced quirks included, because published
numbers depend on it:

* the projection is P_rect_0{cam} . R_rect_00 . T_velo_cam (R_rect_00 for every camera), the
  image size always S_rect_02;
* only points with LiDAR x >= 0 are kept (the LiDAR forward axis, not camera z);
* the pixel is (round(v) - 1, round(u) - 1) with NumPy's round-half-to-even;
* the value is the projective depth w, or the LiDAR x for ``vel_depth=True`` (the eigen GT);
* later points overwrite earlier ones, then every group of points sharing the linear index
  ``row * (W - 1) + col - 1`` (sic) sets the pixel of its FIRST point to the group's minimum;
* negative values become 0.

``gt_depths.npz`` holds one key ``data``: a 1-D object array of float32 (H, W) maps in split
order (ragged sizes: load with ``allow_pickle=True``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from monopp.data.images import DataError, load_depth_png
from monopp.data.kitti import read_calib_file
from monopp.data.splits import KittiItem, parse_kitti_split

__all__ = [
    "export_kitti_gt",
    "load_gt_npz",
    "load_velodyne",
    "project_to_depth_map",
    "save_gt_npz",
    "velodyne_depth_map",
    "velodyne_projection",
]


def load_velodyne(path: str | Path) -> np.ndarray:
    """A KITTI Velodyne scan: float32 [N,4] (x forward, y left, z up, reflectance).

    Args:
        path: The ``.bin`` file.

    Returns:
        The points.

    Raises:
        DataError: Missing file or a size that is not a multiple of 16 bytes.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"missing velodyne file {path}")
    data = np.fromfile(path, dtype=np.float32)
    if data.size % 4:
        raise DataError(f"velodyne file {path} holds {data.size} floats, not a multiple of 4")
    return data.reshape(-1, 4)


def velodyne_projection(calib_dir: str | Path, cam: int = 2) -> tuple[np.ndarray, tuple[int, int]]:
    """The 3x4 Velodyne -> image matrix and the image shape (H, W) of a date folder.

    Args:
        calib_dir: Folder with calib_cam_to_cam.txt and calib_velo_to_cam.txt.
        cam: Camera number (2 left colour, 3 right colour).

    Returns:
        (P_rect_0{cam} . R_rect_00 . T_velo_cam as float64 [3,4], (H, W) from S_rect_02).
    """
    calib_dir = Path(calib_dir)
    cam2cam = read_calib_file(calib_dir / "calib_cam_to_cam.txt")
    velo2cam = read_calib_file(calib_dir / "calib_velo_to_cam.txt")
    for name, calib, keys in (
        ("calib_cam_to_cam.txt", cam2cam, ("S_rect_02", "R_rect_00", f"P_rect_0{cam}")),
        ("calib_velo_to_cam.txt", velo2cam, ("R", "T")),
    ):
        for key in keys:
            if not isinstance(calib.get(key), np.ndarray):
                raise DataError(f"{calib_dir / name} has no numeric {key}")
    T_velo_cam = np.eye(4)
    T_velo_cam[:3, :3] = velo2cam["R"].reshape(3, 3)
    T_velo_cam[:3, 3] = velo2cam["T"]
    R_cam2rect = np.eye(4)
    R_cam2rect[:3, :3] = cam2cam["R_rect_00"].reshape(3, 3)
    P_rect = cam2cam[f"P_rect_0{cam}"].reshape(3, 4)
    width, height = cam2cam["S_rect_02"].astype(np.int32)
    return P_rect @ R_cam2rect @ T_velo_cam, (int(height), int(width))


def project_to_depth_map(
    points: np.ndarray, P_velo_image: np.ndarray, shape: tuple[int, int], vel_depth: bool = False
) -> np.ndarray:
    """Project LiDAR points into a sparse depth map with the protocol's rules (module docs).

    Args:
        points: [N,3] or [N,4] LiDAR points (x forward); the 4th column is ignored.
        P_velo_image: [3,4] Velodyne -> image projection.
        shape: (H, W) of the map.
        vel_depth: Store the LiDAR x instead of the projective depth w.

    Returns:
        [H, W] float64 depth, 0 where no point landed.
    """
    height, width = shape
    velo = np.asarray(points)
    velo = velo[velo[:, 0] >= 0]
    homogeneous = np.ones((len(velo), 4), dtype=np.float64)
    homogeneous[:, :3] = velo[:, :3]
    projected = np.dot(P_velo_image, homogeneous.T).T
    u = projected[:, 0] / projected[:, 2]
    v = projected[:, 1] / projected[:, 2]
    value = velo[:, 0].astype(np.float64) if vel_depth else projected[:, 2]
    col = np.round(u) - 1
    row = np.round(v) - 1
    keep = (col >= 0) & (row >= 0) & (col < width) & (row < height)
    col, row, value = col[keep].astype(np.int64), row[keep].astype(np.int64), value[keep]

    depth = np.zeros((height, width), dtype=np.float64)
    depth[row, col] = value  # repeated pixels: the last point wins (numpy assignment order)
    linear = row * (width - 1) + col - 1  # the reference's index formula, aliasing included
    _, first, inverse, counts = np.unique(
        linear, return_index=True, return_inverse=True, return_counts=True
    )
    duplicated = counts > 1
    if duplicated.any():
        group_min = np.full(len(counts), np.inf)
        np.minimum.at(group_min, inverse.reshape(-1), value)
        heads = first[duplicated]
        depth[row[heads], col[heads]] = group_min[duplicated]
    depth[depth < 0] = 0
    return depth


def velodyne_depth_map(
    calib_dir: str | Path, velo_file: str | Path, cam: int = 2, vel_depth: bool = False
) -> np.ndarray:
    """GT depth of one Velodyne scan in a camera (PROTOCOL C.1, ``generate_depth_map``).

    Args:
        calib_dir: The date folder with the calibration files.
        velo_file: The scan ``.bin``.
        cam: Camera number (2 or 3).
        vel_depth: LiDAR x as the depth (True for the eigen GT).

    Returns:
        [H, W] float64 depth at the S_rect_02 size, 0 = no point.
    """
    P, shape = velodyne_projection(calib_dir, cam)
    return project_to_depth_map(load_velodyne(velo_file), P, shape, vel_depth)


def _gt_of_item(data_path: Path, item: KittiItem, split: str) -> np.ndarray:
    drive = data_path / item.folder
    if split == "eigen":
        velo = drive / "velodyne_points" / "data" / f"{item.frame:010d}.bin"
        if not velo.is_file():
            raise DataError(f"missing velodyne file {velo} (needed by {item.line.where})")
        return velodyne_depth_map(data_path / item.date, velo, cam=2, vel_depth=True).astype(
            np.float32
        )
    png = drive / "proj_depth" / "groundtruth" / "image_02" / f"{item.frame:010d}.png"
    return load_depth_png(png, item.line.where)


def export_kitti_gt(
    data_path: str | Path, split_file: str | Path, split: str = "eigen", progress: bool = False
) -> list[np.ndarray]:
    """The GT depth maps of a KITTI test split (PROTOCOL C.2 / C.3), in split order.

    Args:
        data_path: KITTI raw root (date folders).
        split_file: The split's test_files.txt.
        split: "eigen" (Velodyne, LiDAR-x depth, camera 2 whatever the side) or
            "eigen_benchmark" (the annotated 16-bit maps of camera 2).
        progress: Show a progress bar.

    Returns:
        float32 (H, W) maps.

    Raises:
        DataError: A file is missing (named with its split line).
    """
    from tqdm import tqdm

    if split not in ("eigen", "eigen_benchmark"):
        raise ValueError(f"split must be 'eigen' or 'eigen_benchmark', got {split!r}")
    items = parse_kitti_split(split_file)
    root = Path(data_path)
    return [
        _gt_of_item(root, item, split)
        for item in tqdm(items, desc=f"{split} GT", unit="frame", disable=not progress)
    ]


def save_gt_npz(path: str | Path, maps: Sequence[np.ndarray]) -> Path:
    """Write maps as ``np.savez_compressed(path, data=<1-D object array>)``.

    Args:
        path: The ``.npz`` file (parent folders are created).
        maps: The depth maps in split order.

    Returns:
        The path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = np.empty(len(maps), dtype=object)
    for i, m in enumerate(maps):
        data[i] = np.asarray(m, dtype=np.float32)
    with path.open("wb") as f:
        np.savez_compressed(f, data=data)
    return path


def load_gt_npz(path: str | Path) -> list[np.ndarray]:
    """Read a ``gt_depths.npz`` (ours or monodepth2's) as a list of float32 maps."""
    with np.load(path, allow_pickle=True, fix_imports=True, encoding="latin1") as f:
        return [np.asarray(m, dtype=np.float32) for m in f["data"]]
