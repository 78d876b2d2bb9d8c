"""The dense reference scenes of ../shared/reference (every quantity precomputed in float64)."""

import numpy as np
import pytest
import torch

from monopp.geometry import (
    depth_to_gamma,
    epipole,
    gamma_to_depth,
    gamma_to_residual_flow,
    homography,
    pixel_grid,
    residual_flow_to_scale,
    residual_flow_to_signed_flow,
    sample,
    signed_flow_to_gamma,
    signed_flow_to_residual_flow,
    source_height,
    warp_with_homography,
)

CASES = ["kitti_prev", "kitti_next", "cityscapes_prev_pitch2.18"]


def load(shared_dir, name, dtype):
    path = shared_dir / "reference" / f"{name}.npz"
    if not path.exists():
        pytest.skip(f"{path} is absent")
    raw = np.load(path)
    d = {k: torch.as_tensor(raw[k]) for k in raw.files}
    for k, v in d.items():
        if v.is_floating_point():
            d[k] = v.to(dtype)
    d["K_"] = d["K"][None]
    d["T_"] = d["T_src_tgt"][None]
    d["N_"] = d["normal"][None]
    d["h"] = float(raw["height"])
    d["pix"] = pixel_grid(*raw["depth_target"].shape, dtype=dtype)
    d["map"] = lambda key: d[key][None, None] if d[key].dim() == 2 else d[key][None]
    return d


@pytest.mark.parametrize("name", CASES)
def test_reference_homography_epipole_height(shared_dir, name):
    d = load(shared_dir, name, torch.float64)
    H = homography(d["K_"], d["T_"], d["N_"], d["h"])[0]
    assert torch.allclose(H, d["H_src_tgt"], rtol=1e-9, atol=1e-12)
    e, valid = epipole(d["K_"], d["T_"])
    assert valid.all() and torch.allclose(e[0], d["epipole"], atol=1e-9)
    h_s = source_height(d["N_"], d["h"], d["T_"])
    assert h_s.item() == pytest.approx(d["source_height"].item(), abs=1e-12)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("name", CASES)
def test_reference_gamma_flow_signed_flow_scale(shared_dir, name, dtype):
    d = load(shared_dir, name, dtype)
    K, T, N, h, pix = d["K_"], d["T_"], d["N_"], d["h"], d["pix"]
    depth = d["map"]("depth_target")
    known = (d["map"]("label") > 0) & (depth < 200)
    # The maps are stored as float32: compare at float32 precision.
    gamma = depth_to_gamma(depth, pix, K, N, h)
    assert (gamma - d["map"]("gamma"))[known].abs().max().item() < 2e-6
    u_res = gamma_to_residual_flow(d["map"]("gamma"), pix, K, T, N, h)
    flow_err = (u_res - d["map"]("residual_flow")).abs().amax(1, keepdim=True)[known]
    assert flow_err.max().item() < 1e-4  # pixels
    m = residual_flow_to_signed_flow(d["map"]("residual_flow"), pix, K, T)
    assert (m - d["map"]("signed_flow"))[known].abs().max().item() < 1e-4
    u_m = signed_flow_to_residual_flow(d["map"]("signed_flow"), pix, K, T)
    assert (u_m - d["map"]("residual_flow")).abs().amax(1, keepdim=True)[known].max().item() < 1e-4
    S, valid_s = residual_flow_to_scale(d["map"]("residual_flow"), pix, K, T)
    far = (
        valid_s & known & ((pix - epipole(K, T)[0][:, :, None, None]).norm(dim=1, keepdim=True) > 2)
    )
    assert (S - d["map"]("scale_S"))[far].abs().max().item() < 1e-6
    gamma_m, valid_m = signed_flow_to_gamma(d["map"]("signed_flow"), pix, K, T, N, h)
    ok = valid_m & known
    assert ok.sum() > 0.99 * known.sum()
    assert (gamma_m - d["map"]("gamma"))[ok].abs().max().item() < 5e-5
    depth_pp = gamma_to_depth(d["map"]("gamma"), pix, K, N, h)
    near = known & (depth < 80)
    assert ((depth_pp - depth) / depth)[near].abs().max().item() < 1e-4


@pytest.mark.parametrize("name", CASES)
def test_reference_homography_warp_and_residual_synthesis(shared_dir, name):
    d = load(shared_dir, name, torch.float64)
    H = homography(d["K_"], d["T_"], d["N_"], d["h"])
    warped, valid = warp_with_homography(d["map"]("image_source"), H)
    ref = d["map"]("image_source_warped_by_homography")
    assert torch.equal(valid, ref >= 0)
    assert (warped - ref)[valid].abs().max().item() < 1e-5
    # Sampling I_w at p + u_res reproduces I_t on co-visible pixels; with -u_res it does not.
    pix = d["pix"]
    u_res = d["map"]("residual_flow")
    good, v1 = sample(warped, pix + u_res)
    bad, v2 = sample(warped, pix - u_res)
    target = d["map"]("image_target")
    region = d["map"]("covisible") & v1 & v2 & (d["map"]("label") > 0)
    moving = region & (u_res.norm(dim=1, keepdim=True) > 1.0)
    err = (good - target).abs()
    err_bad = (bad - target).abs()
    # The renders' textures alias on the far road, so bilinear resampling errs there even
    # with exact geometry (a plain depth warp shows the same tail): compare medians.
    assert err[region].median().item() < 0.005
    assert err_bad[moving].median().item() > 10 * err[moving].median().item()
