"""Depth maps to coloured 3D point clouds, PLY files of them, and a point-splat renderer.

Points follow the geometry conventions of :mod:`monopp.geometry`: camera frame (x right,
y down, z forward), metres, pixel centres at integer coordinates, X = D K^-1 (u, v, 1).
:func:`render_points` draws a cloud from another viewpoint (:func:`look_at`) with a z-buffer,
so a depth map can be looked at from above and behind the camera that took it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from monopp.geometry import Intrinsics, backproject

__all__ = ["PointCloud", "depth_to_points", "look_at", "read_ply", "render_points", "write_ply"]

DEFAULT_MAX_RANGE = 80.0
"""Points farther than this from the camera centre (metres) are left out by default."""

_VERTEX = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
_COLOUR = [("red", "u1"), ("green", "u1"), ("blue", "u1")]
_PLY_TYPES = {"float": "<f4", "float32": "<f4", "uchar": "u1", "uint8": "u1", "double": "<f8"}


@dataclass(frozen=True)
class PointCloud:
    """Points of a depth map with their colours and the pixels they came from.

    Attributes:
        points: [N,3] float32 camera-frame points in metres.
        colors: [N,3] uint8 RGB, or None when no image was given.
        rows: [N] int64 pixel rows (i) of the points.
        cols: [N] int64 pixel columns (j) of the points.
    """

    points: np.ndarray
    colors: np.ndarray | None
    rows: np.ndarray
    cols: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])


def depth_to_points(
    depth: np.ndarray | torch.Tensor,
    K: np.ndarray | torch.Tensor,
    image: np.ndarray | None = None,
    max_range: float | None = DEFAULT_MAX_RANGE,
    stride: int = 1,
) -> PointCloud:
    """Back-project a depth map to camera-frame points, X = D K^-1 (u, v, 1).

    Args:
        depth: [H,W] z-depth in metres; pixels with depth <= 0 or non-finite are skipped.
        K: [3,3] intrinsics of the ``H`` x ``W`` depth map (pixels).
        image: optional [H,W,3] uint8 RGB image of the same size, the points' colours.
        max_range: skip points farther than this from the camera centre (Euclidean distance,
            metres); None = keep every point.
        stride: keep every ``stride``-th row and column (pixel (0, 0) is always a candidate).

    Returns:
        The :class:`PointCloud`, points in row-major pixel order.

    Raises:
        ValueError: For wrong shapes or arguments.
    """
    depth_t = torch.as_tensor(np.asarray(depth) if not torch.is_tensor(depth) else depth)
    depth_t = depth_t.detach().cpu().to(torch.float64)
    if depth_t.dim() != 2:
        raise ValueError(f"depth must be [H,W], got shape {tuple(depth_t.shape)}")
    K_t = torch.as_tensor(np.asarray(K) if not torch.is_tensor(K) else K)
    K_t = K_t.detach().cpu().to(torch.float64)
    if K_t.shape != (3, 3):
        raise ValueError(f"K must be 3x3, got shape {tuple(K_t.shape)}")
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise ValueError(f"stride must be a positive int, got {stride!r}")
    if max_range is not None and not max_range > 0:
        raise ValueError(f"max_range must be > 0 (or None), got {max_range!r}")
    height, width = depth_t.shape
    if image is not None:
        image = np.asarray(image)
        if image.shape != (height, width, 3):
            raise ValueError(f"image must be [{height},{width},3], got shape {image.shape}")

    finite = torch.isfinite(depth_t)
    safe = torch.where(finite, depth_t, torch.zeros_like(depth_t))
    inverse = Intrinsics(K_t[None], height, width).inverse
    points = backproject(safe[None, None], inverse)[0].permute(1, 2, 0)  # [H,W,3]
    keep = finite & (safe > 0)
    if max_range is not None:
        keep &= points.norm(dim=-1) <= max_range
    if stride > 1:
        grid = torch.zeros_like(keep)
        grid[::stride, ::stride] = True
        keep &= grid
    rows, cols = torch.nonzero(keep, as_tuple=True)
    colors = None if image is None else np.ascontiguousarray(image[rows.numpy(), cols.numpy()])
    if colors is not None and colors.dtype != np.uint8:
        colors = np.clip(np.rint(colors), 0, 255).astype(np.uint8)
    return PointCloud(
        points=points[rows, cols].numpy().astype(np.float32),
        colors=colors,
        rows=rows.numpy(),
        cols=cols.numpy(),
    )


def write_ply(
    path: str | Path,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    binary: bool = True,
) -> Path:
    """Write points (and RGB colours) as a PLY file.

    Args:
        path: The file to write.
        points: [N,3] coordinates (written as float32).
        colors: optional [N,3] uint8 RGB.
        binary: binary little-endian (compact) or ascii (readable).

    Returns:
        The path written.
    """
    path = Path(path)
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    fields = list(_VERTEX)
    if colors is not None:
        colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        if len(colors) != len(points):
            raise ValueError(f"{len(colors)} colours for {len(points)} points")
        fields += _COLOUR
    vertices = np.empty(len(points), dtype=fields)
    for k, name in enumerate(("x", "y", "z")):
        vertices[name] = points[:, k]
    if colors is not None:
        for k, name in enumerate(("red", "green", "blue")):
            vertices[name] = colors[:, k]
    header = [
        "ply",
        f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
        "comment monopp: camera frame (x right, y down, z forward), metres",
        f"element vertex {len(points)}",
        *(f"property float {name}" for name, _ in _VERTEX),
        *((f"property uchar {name}" for name, _ in _COLOUR) if colors is not None else ()),
        "end_header",
    ]
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        if binary:
            f.write(vertices.tobytes())
        else:
            fmt = "%.7g %.7g %.7g" + (" %d %d %d" if colors is not None else "")
            np.savetxt(f, vertices.tolist(), fmt=fmt)
    return path


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read the vertices of a PLY file written by :func:`write_ply`.

    Reads binary little-endian and ascii files with one vertex element of float / uchar
    properties (other tools' files of that shape work too).

    Args:
        path: The PLY file.

    Returns:
        points [N,3] float32 and colours [N,3] uint8 (None when the file has none).

    Raises:
        ValueError: The file is not a PLY of that shape.
    """
    data = Path(path).read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path} is not a PLY file")
    lines = data[:end].decode("ascii").splitlines()
    body = data[end + len(b"end_header\n") :]
    fmt, count, fields = None, 0, []
    for line in lines[1:]:
        words = line.split()
        if words[:1] == ["format"]:
            fmt = words[1]
        elif words[:2] == ["element", "vertex"]:
            count = int(words[2])
        elif words[:1] == ["element"]:
            raise ValueError(f"{path}: only a vertex element is supported, got {line!r}")
        elif words[:1] == ["property"]:
            if words[1] not in _PLY_TYPES:
                raise ValueError(f"{path}: unsupported property {line!r}")
            fields.append((words[2], _PLY_TYPES[words[1]]))
    if fmt == "binary_little_endian":
        vertices = np.frombuffer(body, dtype=fields, count=count)
    elif fmt == "ascii":
        rows = body.decode("ascii").split()
        table = np.asarray(rows[: count * len(fields)], dtype=np.float64)
        if table.size != count * len(fields):
            raise ValueError(f"{path}: {count} vertices announced, fewer stored")
        table = table.reshape(count, len(fields))
        vertices = np.empty(count, dtype=fields)
        for k, (name, _) in enumerate(fields):
            vertices[name] = table[:, k]
    else:
        raise ValueError(f"{path}: unsupported PLY format {fmt!r}")
    points = np.stack([vertices[n] for n in ("x", "y", "z")], axis=-1).astype(np.float32)
    names = {name for name, _ in fields}
    colors = None
    if {"red", "green", "blue"} <= names:
        colors = np.stack([vertices[n] for n in ("red", "green", "blue")], axis=-1)
        colors = colors.astype(np.uint8)
    return points, colors


def look_at(eye, target, down=(0.0, 1.0, 0.0)) -> np.ndarray:
    """The pose of a virtual camera at ``eye`` looking at ``target``: T_view_frame [4,4].

    ``eye``, ``target`` and ``down`` are given in some camera frame ("frame", e.g. the camera
    that took a depth map: x right, y down, z forward). The view camera follows the same
    convention: its z axis points from ``eye`` to ``target``, its y axis is ``down`` made
    orthogonal to z, so the image is upright when ``down`` is the frame's down direction.

    Args:
        eye: [3] position of the view camera, metres.
        target: [3] point the view camera looks at (it projects to the principal point).
        down: [3] the direction that should point down in the view (not parallel to
            ``target - eye``).

    Returns:
        T_view_frame, float64: maps frame points into the view camera's frame.

    Raises:
        ValueError: ``eye`` equals ``target`` or ``down`` is parallel to the viewing direction.
    """
    eye, target, down = (np.asarray(v, dtype=np.float64).reshape(3) for v in (eye, target, down))
    z = target - eye
    if not np.linalg.norm(z) > 0:
        raise ValueError("look_at: eye and target coincide")
    z = z / np.linalg.norm(z)
    x = np.cross(down, z)
    if not np.linalg.norm(x) > 1e-9:
        raise ValueError("look_at: down is parallel to the viewing direction")
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z])  # rows: the view axes in frame coordinates
    T[:3, 3] = -T[:3, :3] @ eye
    return T


def render_points(
    points: np.ndarray,
    colors: np.ndarray | None,
    K: np.ndarray,
    pose: np.ndarray,
    size: tuple[int, int],
    radius: int = 0,
    background: tuple[int, int, int] = (0, 0, 0),
    near: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw points as squares into a virtual camera, the nearest point winning each pixel.

    Each point X is moved into the view, X_v = R X + t (``pose`` = T_view_points), projected
    with ``K`` to (u, v) = (K X_v)[:2] / z_v and drawn on the pixel whose centre is nearest
    (pixel centres at integer coordinates, so pixel (i, j) covers u in [j - 0.5, j + 0.5)) and
    on the pixels up to ``radius`` away in each direction (a (2 radius + 1)^2 square). A
    z-buffer keeps, per pixel, the point with the smallest z_v (the first listed on ties), so
    the result does not depend on the order of the points.

    Args:
        points: [N,3] points (metres).
        colors: [N,3] uint8 RGB, or None (white points).
        K: [3,3] intrinsics of the view, pixels.
        pose: [4,4] T_view_points.
        size: (height, width) of the view in pixels.
        radius: splat half-size in pixels (0 = one pixel per point).
        background: RGB of pixels no point covers.
        near: points with z_v <= near (behind or too close to the view) are not drawn.

    Returns:
        image [H,W,3] uint8 and depth [H,W] float32 (z_v of the drawn point, inf where empty).

    Raises:
        ValueError: For wrong shapes or arguments.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    K = np.asarray(K, dtype=np.float64)
    pose = np.asarray(pose, dtype=np.float64)
    if K.shape != (3, 3) or pose.shape != (4, 4):
        raise ValueError(f"K must be 3x3 and pose 4x4, got {K.shape} and {pose.shape}")
    height, width = (int(v) for v in size)
    if height < 1 or width < 1:
        raise ValueError(f"size must be positive (height, width), got {size}")
    if isinstance(radius, bool) or not isinstance(radius, int) or radius < 0:
        raise ValueError(f"radius must be an int >= 0, got {radius!r}")
    if colors is None:
        colors = np.full((len(points), 3), 255, dtype=np.uint8)
    colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
    if len(colors) != len(points):
        raise ValueError(f"{len(colors)} colours for {len(points)} points")

    image = np.empty((height, width, 3), dtype=np.uint8)
    image[:] = np.asarray(background, dtype=np.uint8)
    depth = np.full((height, width), np.inf, dtype=np.float32)
    view = points @ pose[:3, :3].T + pose[:3, 3]
    keep = np.isfinite(view).all(axis=1) & (view[:, 2] > near)
    index = np.nonzero(keep)[0]
    if not len(index):
        return image, depth
    pix = view[index] @ K.T
    z = view[index, 2]
    col = np.floor(pix[:, 0] / pix[:, 2] + 0.5)
    row = np.floor(pix[:, 1] / pix[:, 2] + 0.5)
    offsets = np.arange(-radius, radius + 1)
    dr, dc = (a.ravel() for a in np.meshgrid(offsets, offsets, indexing="ij"))
    rows = (row[:, None] + dr[None]).ravel()
    cols = (col[:, None] + dc[None]).ravel()
    owner = np.repeat(np.arange(len(index)), len(dr))
    inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
    rows, cols, owner = rows[inside].astype(np.int64), cols[inside].astype(np.int64), owner[inside]
    if not len(owner):
        return image, depth
    linear = rows * width + cols
    order = np.lexsort((owner, z[owner], linear))  # by pixel, then depth, then input order
    linear, owner = linear[order], owner[order]
    first = np.ones(len(linear), dtype=bool)
    first[1:] = linear[1:] != linear[:-1]
    linear, owner = linear[first], owner[first]
    image.reshape(-1, 3)[linear] = colors[index[owner]]
    depth.reshape(-1)[linear] = z[owner]
    return image, depth
