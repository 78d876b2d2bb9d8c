"""Surface normals from a depth map, the flat-road mask, and camera height from depth.

Implements the paper's appendix: per pixel, four normalised cross products of vectors to
neighbours at offset n are averaged. Pair 3 as printed, (i-n, j-n) x (i+n, j-n), has the
opposite handedness to the other three, so it is negated here: all four then point away from
the camera, which for the road is the direction of N (camera towards road).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from monopp.geometry._checks import as_batch_vector, check_batch, check_tensor
from monopp.geometry.camera import Intrinsics
from monopp.geometry.plane import depth_to_gamma
from monopp.geometry.precision import float32_geometry
from monopp.geometry.projection import backproject, pixel_grid

__all__ = [
    "DEFAULT_TRAPEZOID",
    "surface_normals",
    "in_trapezoid",
    "trapezoid_mask",
    "flat_area_mask",
    "camera_height_from_depth",
    "camera_height_ransac",
]

# (y_top, x_top_left, x_top_right, y_bottom, x_bottom_left, x_bottom_right), normalised
# image coordinates (0 = top/left edge, 1 = bottom/right edge). The paper gives no numbers.
DEFAULT_TRAPEZOID = (0.55, 0.35, 0.65, 1.0, 0.0, 1.0)


def _matrix(K: Tensor | Intrinsics) -> Tensor:
    return check_tensor("K", K.K if isinstance(K, Intrinsics) else K, ("B", 3, 3))


def _normalise(v: Tensor, dim: int = 1) -> Tensor:
    """Unit vectors along ``dim``; zero vectors stay zero (finite gradients)."""
    norm2 = (v * v).sum(dim=dim, keepdim=True)
    nonzero = norm2 > 0
    norm = torch.where(nonzero, norm2, torch.ones_like(norm2)).sqrt()
    return torch.where(nonzero, v / norm, torch.zeros_like(v))


@float32_geometry
def surface_normals(depth: Tensor, K: Tensor | Intrinsics, n: int = 1) -> Tensor:
    """Unit surface normals from depth, oriented away from the camera (paper appendix).

    Args:
        depth: [B,1,H,W] depth (any scale; <= 0 means unknown).
        K: [B,3,3] intrinsics.
        n: neighbour offset in pixels.

    Returns:
        [B,3,H,W] unit normals; zero where the pixel or one of its 8 neighbours at offset n
        has no depth or lies outside the image.
    """
    check_tensor("depth", depth, ("B", 1, "H", "W"))
    K = _matrix(K)
    check_batch(depth=depth, K=K)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"argument 'n' must be a positive int, got {n!r}")
    height, width = depth.shape[-2:]
    P = backproject(depth, Intrinsics(K, height, width).inverse)
    padded = F.pad(P, (n, n, n, n))
    known = F.pad((depth > 0).to(depth.dtype), (n, n, n, n))

    def at(di: int, dj: int, x: Tensor = padded) -> Tensor:
        return x[:, :, n + di : n + di + height, n + dj : n + dj + width]

    pairs = [
        ((0, -n), (-n, 0), 1.0),
        ((0, n), (n, 0), 1.0),
        ((-n, -n), (n, -n), -1.0),
        ((-n, n), (n, n), 1.0),
    ]
    total = torch.zeros_like(P)
    for a, b, sign in pairs:
        total = total + sign * _normalise(torch.cross(at(*a) - P, at(*b) - P, dim=1))
    neighbours = [(di, dj) for di in (-n, 0, n) for dj in (-n, 0, n)]
    complete = torch.stack([at(di, dj, known) for di, dj in neighbours]).amin(dim=0) > 0
    return torch.where(complete, _normalise(total), torch.zeros_like(total))


def in_trapezoid(x, y, trapezoid: tuple[float, ...] = DEFAULT_TRAPEZOID):
    """Bool of x's shape: normalised positions (x, y) inside the trapezoid.

    Works on numpy arrays and torch tensors alike (elementwise comparisons only).

    Args:
        x: horizontal positions, 0 = left image edge, 1 = right edge.
        y: vertical positions, 0 = top edge, 1 = bottom edge.
        trapezoid: (y_top, x_top_left, x_top_right, y_bottom, x_bottom_left, x_bottom_right),
            normalised as x and y.
    """
    if len(trapezoid) != 6:
        raise ValueError(f"argument 'trapezoid' must have 6 values, got {trapezoid!r}")
    y_top, xtl, xtr, y_bot, xbl, xbr = (float(v) for v in trapezoid)
    if not (y_top < y_bot and xtl < xtr and xbl < xbr):
        raise ValueError(
            f"argument 'trapezoid' = {trapezoid!r} is not a trapezoid "
            "(need y_top < y_bottom and left < right)"
        )
    t = (y - y_top) / (y_bot - y_top)
    left = xtl + t * (xbl - xtl)
    right = xtr + t * (xbr - xtr)
    return (t >= 0) & (t <= 1) & (x >= left) & (x <= right)


def trapezoid_mask(
    height: int,
    width: int,
    trapezoid: tuple[float, float, float, float, float, float] = DEFAULT_TRAPEZOID,
    device: torch.device | str | None = None,
) -> Tensor:
    """[1,1,H,W] bool: pixel centres inside the trapezoid given in normalised coordinates.

    Args:
        height: image height.
        width: image width.
        trapezoid: (y_top, x_top_left, x_top_right, y_bottom, x_bottom_left, x_bottom_right),
            0 = top/left image edge, 1 = bottom/right edge (see :func:`in_trapezoid`).
        device: device of the mask.
    """
    grid = pixel_grid(height, width, device=device, dtype=torch.float64)
    x = (grid[:, 0] + 0.5) / width
    y = (grid[:, 1] + 0.5) / height
    return in_trapezoid(x, y, trapezoid)[:, None]


def _masked_median(values: Tensor, mask: Tensor) -> Tensor:
    """Per-batch median [B] of values[mask], the lower one for even counts (as torch.median).

    NaN where the mask is empty or holds a NaN value (torch.median's answer there). Batched,
    without boolean indexing (which would synchronise with the GPU once per image): masked-out
    values become +inf, each image's values are sorted, and the median is read at rank
    (count - 1) // 2.
    """
    flat_v = values.flatten(1)
    flat_m = mask.flatten(1)
    count = flat_m.sum(dim=1)
    inf = torch.full((), float("inf"), dtype=flat_v.dtype, device=flat_v.device)
    ordered = torch.where(flat_m, flat_v, inf).sort(dim=1).values
    rank = ((count - 1).clamp(min=0) // 2)[:, None]
    median = ordered.gather(1, rank)[:, 0]
    undefined = (count == 0) | (torch.isnan(flat_v) & flat_m).any(dim=1)
    return torch.where(undefined, torch.full_like(median, float("nan")), median)


def _road_heights(depth: Tensor, K: Tensor, normal: Tensor) -> Tensor:
    """N . X per pixel [B,1,H,W]: the camera height each pixel implies if it lies on the road."""
    P = backproject(depth, Intrinsics(K, *depth.shape[-2:]).inverse)
    return (P * normal[:, :, None, None]).sum(dim=1, keepdim=True)


@float32_geometry
def camera_height_from_depth(
    depth: Tensor, K: Tensor | Intrinsics, normal: Tensor, mask: Tensor
) -> Tensor:
    """Camera height implied by a depth map: the median of N . X over the masked pixels.

    The paper's appendix scale recovery, method 2. Depth scaled by s gives s times the height,
    so known_height / estimate rescales a scale-less depth map to metres.

    Args:
        depth: [B,1,H,W] depth (any scale).
        K: [B,3,3] intrinsics.
        normal: [B,3] road normal (camera towards road).
        mask: [B,1,H,W] bool, the road pixels to use (e.g. :func:`flat_area_mask`).

    Returns:
        [B] height estimates in the unit of ``depth``; NaN where the mask holds no pixel with
        positive depth (no estimate exists).
    """
    check_tensor("depth", depth, ("B", 1, "H", "W"))
    K = _matrix(K)
    check_tensor("normal", normal, ("B", 3))
    if not isinstance(mask, Tensor) or mask.dtype != torch.bool or mask.shape != depth.shape:
        raise ValueError(f"argument 'mask' must be a bool tensor of shape {tuple(depth.shape)}")
    check_batch(depth=depth, K=K, normal=normal)
    return _masked_median(_road_heights(depth, K, normal), mask & (depth > 0))


@float32_geometry
def flat_area_mask(
    depth: Tensor,
    K: Tensor | Intrinsics,
    normal: Tensor,
    height: float | Tensor,
    n: int = 1,
    max_angle_deg: float = 3.0,
    max_gamma: float = 0.05,
    trapezoid: tuple[float, float, float, float, float, float] | None = DEFAULT_TRAPEZOID,
    rescale_to_height: bool = True,
    prior_fallback: float = 0.0,
    return_fallback: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """M_flat: road pixels by normal direction, image region and planar-parallax structure.

    A pixel is flat when its surface normal is within ``max_angle_deg`` of N, it lies inside
    the trapezoid, and |gamma| <= ``max_gamma``. Box tops pass the normal test but fail the
    gamma test. gamma needs metric depth: with ``rescale_to_height`` the depth is first scaled
    so that the median camera height over the normal-flat trapezoid pixels equals ``height``,
    which makes the mask independent of the depth's scale.

    The tests need a depth map with structure; an untrained network's (near-constant) depth
    passes almost no pixel. With ``prior_fallback`` > 0, an image in which fewer than that
    fraction of the trapezoid's pixels pass gets the whole trapezoid (the road prior) instead.

    Args:
        depth: [B,1,H,W] depth (metric, or any scale with ``rescale_to_height``).
        K: [B,3,3] intrinsics.
        normal: [B,3] road normal.
        height: camera height in metres, float or [B].
        n: neighbour offset for the normals.
        max_angle_deg: largest angle between the surface normal and N (paper: tau = cos 3 deg).
        max_gamma: largest |gamma| (paper: 0.05).
        trapezoid: normalised trapezoid corners (see :func:`trapezoid_mask`); None = whole image.
        rescale_to_height: compute gamma from the height-rescaled depth.
        prior_fallback: fraction in [0, 1] of the trapezoid below which an image's mask falls
            back to the trapezoid (0 = never; needs a trapezoid).
        return_fallback: also return which images fell back.

    Returns:
        [B,1,H,W] bool (no gradient); with ``return_fallback`` (mask, [B] bool: the image's
        mask is the trapezoid prior).
    """
    check_tensor("depth", depth, ("B", 1, "H", "W"))
    K = _matrix(K)
    check_tensor("normal", normal, ("B", 3))
    h = as_batch_vector("height", height, depth)
    check_batch(depth=depth, K=K, normal=normal, height=h)
    if not 0.0 <= prior_fallback <= 1.0:
        raise ValueError(f"argument 'prior_fallback' must be in [0, 1], got {prior_fallback!r}")
    if prior_fallback > 0 and trapezoid is None:
        raise ValueError("argument 'prior_fallback' needs a trapezoid (the prior it falls back to)")
    with torch.no_grad():
        height_px, width_px = depth.shape[-2:]
        normals = surface_normals(depth, K, n)
        cos = (normals * normal[:, :, None, None]).sum(dim=1, keepdim=True)
        candidate = (cos > math.cos(math.radians(max_angle_deg))) & (depth > 0)
        region = None
        if trapezoid is not None:
            region = trapezoid_mask(height_px, width_px, trapezoid, depth.device)
            candidate = candidate & region
        scaled = depth
        if rescale_to_height:
            implied = _masked_median(_road_heights(depth, K, normal), candidate)
            ok = torch.isfinite(implied) & (implied > 0)
            scale = torch.where(
                ok, h / torch.where(ok, implied, torch.ones_like(implied)), torch.ones_like(h)
            )
            scaled = depth * scale[:, None, None, None]
        pixels = pixel_grid(height_px, width_px, depth.device, depth.dtype)
        gamma = depth_to_gamma(scaled, pixels, K, normal, h)
        flat = candidate & (gamma.abs() <= max_gamma)
        too_few = torch.zeros(depth.shape[0], dtype=torch.bool, device=depth.device)
        if prior_fallback > 0:
            found = flat.flatten(1).sum(dim=1)
            too_few = found < prior_fallback * region.sum()
            flat = torch.where(too_few[:, None, None, None], region & (depth > 0), flat)
        return (flat, too_few) if return_fallback else flat


@float32_geometry
def camera_height_ransac(
    depth: Tensor,
    K: Tensor | Intrinsics,
    mask: Tensor,
    normal_prior: Tensor | None = None,
    iterations: int = 200,
    inlier_threshold: float = 0.02,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """Road plane by RANSAC over the masked 3D points (appendix scale recovery, method 1).

    Three-point planes are scored by the number of points within ``inlier_threshold`` times
    the median point depth (scale-free); the best one is refined by least squares (SVD) on
    its inliers.

    Args:
        depth: [B,1,H,W] depth (any scale).
        K: [B,3,3] intrinsics.
        mask: [B,1,H,W] bool candidate road pixels.
        normal_prior: optional [B,3] expected normal; the result is oriented to agree with it
            (else so that it points down the image, +y).
        iterations: number of three-point hypotheses.
        inlier_threshold: inlier distance as a fraction of the median masked depth.
        generator: random generator for reproducible sampling.

    Returns:
        height [B] (distance of the camera centre from the plane, in depth's unit) and normal
        [B,3] (unit, camera towards plane); NaN for items with fewer than 3 masked points.
    """
    check_tensor("depth", depth, ("B", 1, "H", "W"))
    K = _matrix(K)
    if not isinstance(mask, Tensor) or mask.dtype != torch.bool or mask.shape != depth.shape:
        raise ValueError(f"argument 'mask' must be a bool tensor of shape {tuple(depth.shape)}")
    P = backproject(depth, Intrinsics(K, *depth.shape[-2:]).inverse)
    heights, normals = [], []
    for b in range(depth.shape[0]):
        pts = P[b].flatten(1).T[(mask[b, 0] & (depth[b, 0] > 0)).flatten()]
        nan = torch.full((), float("nan"), dtype=depth.dtype, device=depth.device)
        if pts.shape[0] < 3:
            heights.append(nan)
            normals.append(torch.full((3,), float("nan"), dtype=depth.dtype, device=depth.device))
            continue
        tol = inlier_threshold * pts[:, 2].median()
        idx = torch.randint(
            0, pts.shape[0], (iterations, 3), generator=generator, device=pts.device
        )
        a, b_, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
        nrm = _normalise(torch.cross(b_ - a, c - a, dim=1), dim=1)
        dist = ((pts[None] - a[:, None]) * nrm[:, None]).sum(-1).abs()
        score = ((dist < tol) & (nrm.abs().sum(-1, keepdim=True) > 0)).sum(-1)
        best = int(score.argmax())
        inliers = pts[dist[best] < tol]
        centre = inliers.mean(dim=0)
        _, _, vh = torch.linalg.svd(inliers - centre, full_matrices=False)
        plane_n = vh[-1]
        ref = (
            normal_prior[b]
            if normal_prior is not None
            else torch.tensor([0.0, 1.0, 0.0], dtype=depth.dtype)
        )
        if (plane_n * ref.to(plane_n)).sum() < 0:
            plane_n = -plane_n
        heights.append((plane_n * centre).sum())
        normals.append(plane_n)
    return torch.stack(heights), torch.stack(normals)
