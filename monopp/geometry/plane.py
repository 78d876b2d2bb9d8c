"""Planar parallax: the road plane, its homography, residual flow, gamma and depth.

Conventions and formula numbers follow the package docstring (``monopp.geometry``). The road
plane in the target frame is N . X = h, N a unit vector from the camera towards the road; the
pose T_src_tgt = (R_ts, t_ts) maps target points into the source frame; T_st = -R_ts^T t_ts is
the source camera centre in the target frame and T_z = T_st[2] (< 0 for the previous frame
when driving forward). gamma = (height above the road) / depth.

Every function keeps inf and NaN out of values and gradients: where a quantity is undefined
(T_z = 0 in the S-form, a pixel at the epipole, a ray that never meets the plane, depth <= 0)
it is set to 0 and reported invalid.
"""

from __future__ import annotations

import torch
from torch import Tensor

from monopp.geometry._checks import as_batch_vector, check_batch, check_tensor, safe_divide
from monopp.geometry.camera import Intrinsics
from monopp.geometry.precision import apply_matrix, float32_geometry, inverse_3x3, matmul
from monopp.geometry.projection import homogeneous

__all__ = [
    "road_normal",
    "source_camera_centre",
    "source_height",
    "source_normal",
    "homography",
    "epipole",
    "epipolar_vector",
    "gamma_to_residual_flow",
    "residual_flow_to_signed_flow",
    "match_to_residual_flow",
    "signed_flow_to_residual_flow",
    "signed_flow_to_gamma",
    "residual_flow_to_scale",
    "scale_to_gamma",
    "gamma_to_depth",
    "depth_to_gamma",
]

# Denominators at or below this are treated as zero (value 0, pixel invalid).
EPS = 1e-9
# Default minimum |v| = |T_z p - (K T_st)_xy| (pixel-metres) for the signed-flow inversion.
V_MIN = 1e-3


def _matrix(K: Tensor | Intrinsics) -> Tensor:
    return check_tensor("K", K.K if isinstance(K, Intrinsics) else K, ("B", 3, 3))


def _map(x: Tensor) -> Tensor:
    """[B] or [B,k] -> broadcastable against [B,*,H,W]."""
    return x.reshape(x.shape[0], -1, 1, 1)


@float32_geometry
def road_normal(
    pitch: float | Tensor,
    roll: float | Tensor = 0.0,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """Unit road normal in the camera frame, pointing from the camera towards the road.

    N = (cos(pitch) sin(roll), cos(pitch) cos(roll), sin(pitch)): zero pitch and roll give
    (0, 1, 0); a camera pitched down by ``pitch`` sees the road normal tilted towards +z.

    Args:
        pitch: radians, positive = camera looks down; a float or a [B] tensor.
        roll: radians about the optical axis; a float or a [B] tensor.
        dtype: dtype when both angles are floats (default: torch's default dtype).
        device: device when both angles are floats.

    Returns:
        [B,3] normals (B = 1 when both angles are floats).
    """
    like = next((x for x in (pitch, roll) if isinstance(x, Tensor)), None)
    if like is None:
        like = torch.zeros(1, dtype=dtype or torch.get_default_dtype(), device=device)
    elif not like.is_floating_point():
        raise ValueError(f"pitch/roll tensors must be floating point, got {like.dtype}")
    p = as_batch_vector("pitch", pitch, like)
    r = as_batch_vector("roll", roll, like)
    check_batch(pitch=p, roll=r)
    p, r = torch.broadcast_tensors(p, r)
    return torch.stack(
        [torch.cos(p) * torch.sin(r), torch.cos(p) * torch.cos(r), torch.sin(p)], dim=-1
    )


@float32_geometry
def source_camera_centre(T_src_tgt: Tensor) -> Tensor:
    """T_st = -R_ts^T t_ts [B,3]: the source camera centre expressed in the target frame."""
    check_tensor("T_src_tgt", T_src_tgt, ("B", 4, 4))
    R, t = T_src_tgt[:, :3, :3], T_src_tgt[:, :3, 3:4]
    return -matmul(R.transpose(1, 2), t)[..., 0]


@float32_geometry
def source_height(normal: Tensor, height: float | Tensor, T_src_tgt: Tensor) -> Tensor:
    """Camera height above the road in the source frame: h_s = h_t - N_t . T_st, [B]."""
    check_tensor("normal", normal, ("B", 3))
    h = as_batch_vector("height", height, normal)
    check_batch(normal=normal, height=h, T_src_tgt=T_src_tgt)
    return h - (normal * source_camera_centre(T_src_tgt)).sum(dim=-1)


@float32_geometry
def source_normal(normal: Tensor, T_src_tgt: Tensor) -> Tensor:
    """The road normal in the source frame, N_s = R_ts N_t, [B,3]."""
    check_tensor("normal", normal, ("B", 3))
    check_tensor("T_src_tgt", T_src_tgt, ("B", 4, 4))
    check_batch(normal=normal, T_src_tgt=T_src_tgt)
    return matmul(T_src_tgt[:, :3, :3], normal[..., None])[..., 0]


@float32_geometry
def homography(
    K: Tensor | Intrinsics, T_src_tgt: Tensor, normal: Tensor, height: float | Tensor
) -> Tensor:
    """Road homography H_ts = K (R_ts + t_ts N_t^T / h_t) K^-1 (GEOMETRY.md formula 1).

    It maps target pixels of road points to their source pixels, so the inverse warp
    I_w(p) = I_s(H_ts p) aligns the road. (Paper eq. 1 prints the inverse, which is exact only
    with the source-frame plane.)

    Args:
        K: [B,3,3] intrinsics shared by both frames.
        T_src_tgt: [B,4,4] target -> source transform.
        normal: [B,3] target-frame road normal (camera towards road).
        height: camera height h_t in metres, a float or [B].

    Returns:
        [B,3,3] H_src_tgt.
    """
    K = _matrix(K)
    check_tensor("T_src_tgt", T_src_tgt, ("B", 4, 4))
    check_tensor("normal", normal, ("B", 3))
    h = as_batch_vector("height", height, normal)
    check_batch(K=K, T_src_tgt=T_src_tgt, normal=normal, height=h)
    R, t = T_src_tgt[:, :3, :3], T_src_tgt[:, :3, 3:4]
    plane = R + matmul(t, normal[:, None, :]) / h[:, None, None]
    return matmul(matmul(K, plane), Intrinsics(K, 1, 1).inverse)


@float32_geometry
def epipole(K: Tensor | Intrinsics, T_src_tgt: Tensor) -> tuple[Tensor, Tensor]:
    """Epipole e_t = K T_st / T_z in the target image, [B,2], and valid [B] (T_z != 0).

    The source camera centre projected into the target image: the focus of expansion, the
    same point for the previous and the next frame under constant motion.
    """
    K = _matrix(K)
    c = matmul(K, source_camera_centre(T_src_tgt)[..., None])[..., 0]
    tz = c[:, 2:3]
    valid = tz.abs() > EPS
    den = torch.where(valid, tz, torch.ones_like(tz))
    e = torch.where(valid, c[:, :2] / den, torch.zeros_like(c[:, :2]))
    return e, valid[:, 0]


@float32_geometry
def epipolar_vector(pixels: Tensor, K: Tensor | Intrinsics, T_src_tgt: Tensor) -> Tensor:
    """v = T_z p - (K T_st)_xy = T_z (p - e_t), [B,2,H,W]: finite for every T, also T_z = 0.

    Residual flow lies along v; v / |v| is the direction of positive signed flow (m > 0 for
    points above the road, for the previous and the next frame alike).
    """
    check_tensor("pixels", pixels, ("B", 2, "H", "W"))
    K = _matrix(K)
    check_tensor("T_src_tgt", T_src_tgt, ("B", 4, 4))
    check_batch(pixels=pixels, K=K, T_src_tgt=T_src_tgt)
    T_st = source_camera_centre(T_src_tgt)
    c = matmul(K, T_st[..., None])[..., 0]
    return _map(T_st[:, 2]) * pixels - _map(c[:, :2])


@float32_geometry
def gamma_to_residual_flow(
    gamma: Tensor,
    pixels: Tensor,
    K: Tensor | Intrinsics,
    T_src_tgt: Tensor,
    normal: Tensor,
    height: float | Tensor,
    return_valid: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """Residual parallax flow from gamma (GEOMETRY.md formulas 2 and 6).

    u_res = gamma (T_z p - (K T_st)_xy) / (h_s - gamma T_z), the flow added to p_t to reach
    the point's position in the homography-warped source I_w. Equal to k/(1-k) (p_t - e_t)
    with k = gamma T_z / h_s (paper eq. 2 without its leading minus), and exact at T_z = 0.

    Args:
        gamma: [B,1,H,W] height above road / depth.
        pixels: [B,2,H,W] target pixels (usually :func:`pixel_grid`).
        K: [B,3,3] intrinsics.
        T_src_tgt: [B,4,4] target -> source transform.
        normal: [B,3] target-frame road normal.
        height: target camera height h_t, float or [B].
        return_valid: also return where h_s - gamma T_z > 0 (the point is in front of the
            source camera relative to the plane; elsewhere u_res is 0).

    Returns:
        u_res [B,2,H,W] (and valid [B,1,H,W] if asked).
    """
    check_tensor("gamma", gamma, ("B", 1, "H", "W"))
    check_batch(gamma=gamma, pixels=pixels, T_src_tgt=T_src_tgt, normal=normal)
    v = epipolar_vector(pixels, K, T_src_tgt)
    h_s = source_height(normal, height, T_src_tgt)
    tz = source_camera_centre(T_src_tgt)[:, 2]
    flow, valid = safe_divide(gamma * v, _map(h_s) - gamma * _map(tz), EPS)
    return (flow, valid) if return_valid else flow


def _unit(v: Tensor) -> tuple[Tensor, Tensor]:
    """v / |v| and |v| for a [B,2,H,W] map, 0 where |v| = 0 (no NaN gradient)."""
    norm2 = (v * v).sum(dim=1, keepdim=True)
    nonzero = norm2 > 0
    norm = torch.where(nonzero, norm2, torch.ones_like(norm2)).sqrt()
    return torch.where(nonzero, v / norm, torch.zeros_like(v)), torch.where(
        nonzero, norm, torch.zeros_like(norm)
    )


@float32_geometry
def signed_flow_to_residual_flow(
    m: Tensor, pixels: Tensor, K: Tensor | Intrinsics, T_src_tgt: Tensor
) -> Tensor:
    """u_res = m v / |v| from the signed flow magnitude m [B,1,H,W] (pixels); 0 where v = 0."""
    check_tensor("m", m, ("B", 1, "H", "W"))
    direction, _ = _unit(epipolar_vector(pixels, K, T_src_tgt))
    return m * direction


@float32_geometry
def residual_flow_to_signed_flow(
    u_res: Tensor, pixels: Tensor, K: Tensor | Intrinsics, T_src_tgt: Tensor
) -> Tensor:
    """m = u_res . v / |v| [B,1,H,W]: the component of the residual flow along v (0 where v = 0)."""
    check_tensor("u_res", u_res, ("B", 2, "H", "W"))
    direction, _ = _unit(epipolar_vector(pixels, K, T_src_tgt))
    return (u_res * direction).sum(dim=1, keepdim=True)


@float32_geometry
def match_to_residual_flow(
    match: Tensor, pixels: Tensor, H_src_tgt: Tensor
) -> tuple[Tensor, Tensor]:
    """The residual flow that reaches a known source match through the road homography.

    The homography-warped source is I_w(p) = I_s(H p), so a target pixel p whose point is
    seen at q in the source sits at H^-1 q in I_w: u_res = H^-1 q - p, the flow a perfect
    matcher of (I_t, I_w) outputs. Its component along v (:func:`residual_flow_to_signed_flow`)
    is the signed flow m; the component across v is what no planar-parallax flow can express
    (a pose whose rotation or direction is off).

    Args:
        match: [B,2,H,W] source pixel of each target pixel.
        pixels: [B,2,H,W] target pixels (usually :func:`pixel_grid`).
        H_src_tgt: [B,3,3] road homography (:func:`homography`).

    Returns:
        (u_res [B,2,H,W], valid [B,1,H,W]): 0 and invalid where H^-1 q has no positive third
        coordinate (at infinity or behind, as :func:`warp_with_homography` treats H p) or H
        is singular.
    """
    check_tensor("match", match, ("B", 2, "H", "W"))
    check_tensor("H_src_tgt", H_src_tgt, ("B", 3, 3))
    inverse, regular = inverse_3x3(H_src_tgt, return_valid=True)
    back = apply_matrix(inverse, homogeneous(match))
    xy, valid = safe_divide(back[:, :2], back[:, 2:3].expand_as(back[:, :2]), EPS)
    valid = valid[:, :1] & regular.view(-1, 1, 1, 1)
    return torch.where(valid, xy - pixels, torch.zeros_like(xy)), valid


@float32_geometry
def signed_flow_to_gamma(
    m: Tensor,
    pixels: Tensor,
    K: Tensor | Intrinsics,
    T_src_tgt: Tensor,
    normal: Tensor,
    height: float | Tensor,
    v_min: float = V_MIN,
) -> tuple[Tensor, Tensor]:
    """gamma = h_s m / (|v| + m T_z) from the teacher's signed flow (GEOMETRY.md, teacher output).

    Identical to paper eq. 4 with S = m T_z / |v|, but finite for T_z -> 0.

    Args:
        m: [B,1,H,W] signed residual-flow magnitude in pixels along v / |v|.
        pixels: [B,2,H,W] target pixels.
        K: [B,3,3] intrinsics.
        T_src_tgt: [B,4,4] target -> source transform.
        normal: [B,3] target-frame road normal.
        height: target camera height, float or [B].
        v_min: smallest |v| (pixel-metres) that carries parallax; below it (camera at rest,
            pixel at the epipole) the pixel is invalid.

    Returns:
        gamma [B,1,H,W] (0 where invalid) and valid [B,1,H,W]: |v| >= v_min and
        |v| + m T_z > 0 (equivalently 1 + S > 0).
    """
    check_tensor("m", m, ("B", 1, "H", "W"))
    check_batch(m=m, pixels=pixels, T_src_tgt=T_src_tgt, normal=normal)
    _, v_norm = _unit(epipolar_vector(pixels, K, T_src_tgt))
    h_s = source_height(normal, height, T_src_tgt)
    tz = source_camera_centre(T_src_tgt)[:, 2]
    gamma, positive = safe_divide(_map(h_s) * m, v_norm + m * _map(tz), EPS)
    valid = positive & (v_norm >= v_min)
    return torch.where(valid, gamma, torch.zeros_like(gamma)), valid


@float32_geometry
def residual_flow_to_scale(
    u_res: Tensor,
    pixels: Tensor,
    K: Tensor | Intrinsics,
    T_src_tgt: Tensor,
    min_distance: float = 1e-6,
) -> tuple[Tensor, Tensor]:
    """The paper's scale S = u_res / (p_t - e_t) (eq. 3), as u.(p - e) / |p - e|^2.

    Returns:
        S [B,1,H,W] and valid [B,1,H,W]: T_z != 0 and |p - e| > ``min_distance`` pixels.
    """
    check_tensor("u_res", u_res, ("B", 2, "H", "W"))
    check_tensor("pixels", pixels, ("B", 2, "H", "W"))
    e, has_epipole = epipole(K, T_src_tgt)
    d = pixels - _map(e)
    S, far = safe_divide(
        (u_res * d).sum(dim=1, keepdim=True), (d * d).sum(dim=1, keepdim=True), min_distance**2
    )
    valid = far & _map(has_epipole)
    return torch.where(valid, S, torch.zeros_like(S)), valid


@float32_geometry
def scale_to_gamma(
    S: Tensor,
    K: Tensor | Intrinsics,
    T_src_tgt: Tensor,
    normal: Tensor,
    height: float | Tensor,
    min_tz: float = 1e-6,
) -> tuple[Tensor, Tensor]:
    """gamma = S / (1 + S) h_s / T_z (paper eq. 4, valid with the sign of formula 2).

    Ill-conditioned for small T_z (an error in S is amplified by h_s / T_z); prefer
    :func:`signed_flow_to_gamma`. Kept for the paper's S-form and for checking it.

    Returns:
        gamma [B,1,H,W] and valid [B,1,H,W]: |T_z| > ``min_tz`` and 1 + S > 0.
    """
    check_tensor("S", S, ("B", 1, "H", "W"))
    del K  # the S-form needs no intrinsics; the argument keeps the signatures parallel
    h_s = source_height(normal, height, T_src_tgt)
    tz = source_camera_centre(T_src_tgt)[:, 2]
    moving = _map(tz.abs() > min_tz)
    tz_safe = torch.where(tz.abs() > min_tz, tz, torch.ones_like(tz))
    ratio, positive = safe_divide(S, 1 + S, EPS)
    valid = positive & moving
    gamma = ratio * _map(h_s / tz_safe)
    return torch.where(valid, gamma, torch.zeros_like(gamma)), valid


def _ray_dot_normal(pixels: Tensor, K: Tensor | Intrinsics, normal: Tensor) -> Tensor:
    """N . K^-1 p~ [B,1,H,W]: 1 / (road depth) times h; > 0 below the horizon."""
    check_tensor("pixels", pixels, ("B", 2, "H", "W"))
    K = _matrix(K)
    check_tensor("normal", normal, ("B", 3))
    check_batch(pixels=pixels, K=K, normal=normal)
    n_k = matmul(normal[:, None, :], Intrinsics(K, 1, 1).inverse)[:, 0]  # N^T K^-1, [B,3]
    return apply_matrix(n_k[:, None, :], homogeneous(pixels))


@float32_geometry
def gamma_to_depth(
    gamma: Tensor,
    pixels: Tensor,
    K: Tensor | Intrinsics,
    normal: Tensor,
    height: float | Tensor,
    return_valid: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """Depth from gamma: D = h_t / (gamma + N_t . K^-1 p~) (paper eq. 5).

    Returns:
        depth [B,1,H,W], 0 where the denominator is not positive (no such point in front of
        the camera), and valid [B,1,H,W] if ``return_valid``.
    """
    check_tensor("gamma", gamma, ("B", 1, "H", "W"))
    h = as_batch_vector("height", height, gamma)
    check_batch(gamma=gamma, height=h)
    depth, valid = safe_divide(
        _map(h).expand_as(gamma), gamma + _ray_dot_normal(pixels, K, normal), EPS
    )
    return (depth, valid) if return_valid else depth


@float32_geometry
def depth_to_gamma(
    depth: Tensor,
    pixels: Tensor,
    K: Tensor | Intrinsics,
    normal: Tensor,
    height: float | Tensor,
    return_valid: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """gamma = (h_t - N_t . X) / D = h_t / D - N_t . K^-1 p~ for X = D K^-1 p~.

    Returns:
        gamma [B,1,H,W], 0 where depth <= 0, and valid [B,1,H,W] if ``return_valid``.
    """
    check_tensor("depth", depth, ("B", 1, "H", "W"))
    h = as_batch_vector("height", height, depth)
    check_batch(depth=depth, height=h)
    inv, valid = safe_divide(_map(h).expand_as(depth), depth, 0.0)
    gamma = torch.where(valid, inv - _ray_dot_normal(pixels, K, normal), torch.zeros_like(depth))
    return (gamma, valid) if return_valid else gamma
