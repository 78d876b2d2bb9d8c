"""Planar-parallax geometry: the conventions every part of monopp follows.

Frames and units
    Camera frame: x right, y down, z forward (OpenCV/KITTI), metres, column vectors.
    Pixel p = (u, v) = (column, row); array pixel (i, j) sits at p = (j, i); pixel centres
    are at integers. Depth D is the z coordinate: X = D K^-1 p~ with p~ = (u, v, 1).
    Shapes: K [B,3,3]; T [B,4,4]; images [B,C,H,W]; depth, gamma, signed flow [B,1,H,W];
    pixels and flows [B,2,H,W] as (u, v); normal [B,3]; height [B]. The batch dimension is
    always there; float32 and float64 both work; new tensors follow the inputs' device/dtype.

Precision
    Every function computes in float32 (float64 stays float64) with autocast off, whatever
    the caller's autocast context: float16/bfloat16 arguments are cast up at entry. Small
    matrix products are explicit sums of elementwise products, so TF32 never reaches them
    (``monopp.geometry.precision``).

Poses
    T_a_b maps points of frame b into frame a: X_a = T_a_b X_b, so T_a_c = T_a_b T_b_c.
    T_src_tgt = (R_ts, t_ts): X_s = R_ts X_t + t_ts (what inverse warping needs).
    T_tgt_src = (R_st, T_st) is its inverse; T_st = -R_ts^T t_ts is the SOURCE camera centre
    in the TARGET frame (the paper's T_{s->t}); T_z = T_st[2] is < 0 for the previous frame
    and > 0 for the next frame when driving forward.

Road plane
    Target frame: N_t . X = h_t on the road, N_t a unit vector from the camera TOWARDS the
    road: (0, 1, 0) at zero pitch; camera pitched down by theta and rolled by r:
    N_t = (cos theta sin r, cos theta cos r, sin theta). h_t > 0 is the camera height.
    Height above road h_p = h_t - N_t . X_t (> 0 above the road); gamma = h_p / D_t
    (road 0, above the road > 0). Source frame: N_s = R_ts N_t, h_s = h_t - N_t . T_st.
    Epipole e_t = K T_st / T_z (focus of expansion, the same for t-1 and t+1).

Formulas (GEOMETRY.md numbering; paper equation numbers in brackets)
    1. Homography for inverse warping: H_ts = K (R_ts + t_ts N_t^T / h_t) K^-1 and
       I_w(p) = I_s(H_ts p) [eq. 1 prints the inverse].
    2. Residual flow u_res = p_w - p_t (the flow ADDED to p_t to sample I_w):
       u_res = k / (1 - k) (p_t - e_t), k = gamma T_z / h_s [eq. 2 without its minus].
    3. S = u_res / (p_t - e_t) = k / (1 - k), computed as u.(p - e) / |p - e|^2 [eq. 3].
    4. gamma = S / (1 + S) h_s / T_z [eq. 4 as printed].
    5. D_pp = h_t / (gamma + N_t . K^-1 p~) [eq. 5 as printed].
    6. T_z-free form: u_res = gamma (T_z p_t - (K T_st)_xy) / (h_s - gamma T_z).
    Check that fixes the sign: sampling I_w at p_t + u_res reproduces I_t on static pixels.

Teacher parametrisation (signed flow magnitude m, pixels)
    v = T_z p_t - (K T_st)_xy = T_z (p_t - e_t); u_res = m v / |v|;
    gamma = h_s m / (|v| + m T_z) (= eq. 4 with S = m T_z / |v|); m > 0 above the road for
    both sources. Valid only where |v| >= v_min, |v| + m T_z > 0 and D_pp > 0.

Degenerate cases
    No function computes inf or NaN, in values or gradients: divisions use clamped
    denominators and undefined pixels (T_z = 0 in the S-form, the epipole, depth <= 0, rays
    that miss the plane, points behind a camera) are returned as 0 and invalid.
"""

from monopp.geometry.camera import Intrinsics
from monopp.geometry.normals import (
    DEFAULT_TRAPEZOID,
    camera_height_from_depth,
    camera_height_ransac,
    flat_area_mask,
    in_trapezoid,
    surface_normals,
    trapezoid_mask,
)
from monopp.geometry.plane import (
    depth_to_gamma,
    epipolar_vector,
    epipole,
    gamma_to_depth,
    gamma_to_residual_flow,
    homography,
    match_to_residual_flow,
    residual_flow_to_scale,
    residual_flow_to_signed_flow,
    road_normal,
    scale_to_gamma,
    signed_flow_to_gamma,
    signed_flow_to_residual_flow,
    source_camera_centre,
    source_height,
    source_normal,
)
from monopp.geometry.pose import axis_angle_to_matrix, invert_pose, make_pose
from monopp.geometry.precision import inverse_3x3
from monopp.geometry.projection import (
    backproject,
    camera_rays,
    homogeneous,
    pixel_grid,
    project,
    transform_points,
)
from monopp.geometry.warp import sample, warp_with_depth, warp_with_homography

__all__ = [
    "DEFAULT_TRAPEZOID",
    "Intrinsics",
    "axis_angle_to_matrix",
    "backproject",
    "camera_height_from_depth",
    "camera_height_ransac",
    "camera_rays",
    "depth_to_gamma",
    "epipolar_vector",
    "epipole",
    "flat_area_mask",
    "gamma_to_depth",
    "gamma_to_residual_flow",
    "homogeneous",
    "homography",
    "in_trapezoid",
    "inverse_3x3",
    "invert_pose",
    "make_pose",
    "pixel_grid",
    "project",
    "residual_flow_to_scale",
    "match_to_residual_flow",
    "residual_flow_to_signed_flow",
    "road_normal",
    "sample",
    "scale_to_gamma",
    "signed_flow_to_gamma",
    "signed_flow_to_residual_flow",
    "source_camera_centre",
    "source_height",
    "source_normal",
    "surface_normals",
    "transform_points",
    "trapezoid_mask",
    "warp_with_depth",
    "warp_with_homography",
]
