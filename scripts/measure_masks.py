"""Measure the teacher's masks on lead-car scenes of the synthetic world (docs/masks.md).

    python scripts/measure_masks.py [--seeds 0 1 2 3 4 5] [--width 640] [--height 192]
        [--moving-objects 3] [--noise-px 0.5] [--cert-flow-px 0.5] [--cert-delta 0.2]
        [--near-px 20] [--sweep-noise 0.25 0.5 1] [--sweep-cert 0 0.25 0.5 1]

No network is trained or run. Each seed renders a three-frame lead-car scene
(``make_scene(..., lead_car=True, moving_objects=N)``: target frame 1, sources 0 and 2) with
exact depth, pose, road plane and motion, and builds what a teacher would output from it:

* **static-world flow**: the exact signed flow m of every pixel as if the scene were rigid
  (GEOMETRY.md: gamma from the GT depth, u_res, m = u_res . v / |v|), plus i.i.d. Gaussian
  noise of ``--noise-px`` pixels at 640 px width (scaled with W / 640), standing for a
  network's sub-pixel flow error. D_pp errors then come only from the geometry's
  conditioning, which is what M_cert has to catch.
* **observed flow** (for the auto-mask part): the component along v / |v| of where each
  pixel really is in the homography-warped source, moving cars followed through their own
  motion (the best a flow network matching along the epipolar line can output), plus the
  same noise. On a moving car this gives the depth that explains its motion, not its true
  depth; on the lead car (moving with the camera) no depth in front of the camera explains
  it, so D_pp is invalid or clamped there.

D_pp and its validity are computed as ``MonoPP._teacher`` does (v-form gamma, eq. 5 depth,
clamp to [model.min_depth, model.max_depth], moving pairs only); M_cert is
:func:`monopp.losses.certainty_mask` with the config's ``cert_eps_px`` and, for the new
criterion, ``cert_flow_px`` / ``cert_delta``. Depth is evaluated where the GT depth is in
(0, 80] m; "near" is within ``--near-px`` pixels (at 640 px width) of the pair's epipole.

Tables (markdown, to stdout):

1. M_cert: D_pp AbsRel near the epipole and elsewhere with no M_cert, with the agreement test
   alone (GEOMETRY.md's M_cert) and with the agreement + parallax test; the fraction of valid
   pixels each keeps, and the AbsRel of the pixels it removes.
2. The same for a grid of flow noise x ``cert_flow_px`` (0 = agreement test only).
3. M_auto for L_pp: which pixels the student's auto-mask and the teacher's own auto-mask
   (D_pp_j's reprojection of every source against the unwarped sources) keep, among the
   pixels L_pp's other masks leave: static pixels, the lead car, the other moving cars, and
   the D_pp error on what is kept. The student is an oracle (GT depth) or a motion-fitting
   one (GT depth on static pixels, the observed-flow depth on moving cars: what a
   self-supervised student learns there).
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from monopp.config import LossConfig, ModelConfig
from monopp.data.synthetic import make_scene
from monopp.geometry import (
    depth_to_gamma,
    epipole,
    gamma_to_depth,
    gamma_to_residual_flow,
    homography,
    match_to_residual_flow,
    pixel_grid,
    residual_flow_to_signed_flow,
    signed_flow_to_gamma,
    signed_flow_to_residual_flow,
    warp_with_depth,
)
from monopp.losses import automask, certainty_mask, photometric_error

PROG = "measure_masks"
EVAL_MAX_DEPTH = 80.0
INVALID_ERROR = 1e3  # as monopp.losses.terms: an invalid reprojection never wins the minimum


@dataclass
class Scene:
    """One target frame with its two sources and exact truth, as float32 tensors."""

    target: Tensor  # [1,3,H,W]
    sources: dict[int, Tensor]  # offset -> [1,3,H,W]
    depth: Tensor  # [1,1,H,W], 0 = sky
    poses: dict[int, Tensor]  # offset -> T_src_tgt [1,4,4]
    observed: dict[int, Tensor]  # offset -> [1,2,H,W] each pixel's true source pixel
    seen: dict[int, Tensor]  # offset -> [1,1,H,W] in front of the source camera
    K: Tensor  # [1,3,3]
    normal: Tensor  # [1,3]
    height: float
    pixels: Tensor  # [1,2,H,W]
    static: Tensor  # [1,1,H,W] bool: not a moving car, GT depth > 0
    lead: Tensor  # [1,1,H,W] bool: the lead car
    moving: Tensor  # [1,1,H,W] bool: the other moving cars


def load_scene(seed: int, width: int, height: int, moving_objects: int) -> Scene:
    """Render the lead-car scene of ``seed`` and its exact truth."""
    s = make_scene(width, height, 3, seed=seed, lead_car=True, moving_objects=moving_objects)
    if not np.allclose(s.box_yaws[None].repeat(3, 0), s.box_yaws):
        raise RuntimeError("the synthetic world turned a box: the observed flow assumes none")

    def t(x) -> Tensor:
        return torch.as_tensor(np.ascontiguousarray(x), dtype=torch.float32)

    def image(k: int) -> Tensor:
        return t(s.images[k]).permute(2, 0, 1)[None]

    depth = t(s.depths[1])[None, None]
    dynamic = torch.as_tensor(s.dynamic_masks[1])[None, None]
    lead = torch.as_tensor(np.isin(s.instances[1], s.lead_car_instances))[None, None]
    observed, seen = {}, {}
    for o in (-1, 1):
        q, front = s.observed_source_pixels(1, 1 + o)
        observed[o] = t(np.moveaxis(q, -1, 0))[None]
        seen[o] = torch.as_tensor(front)[None, None]
    return Scene(
        target=image(1),
        sources={o: image(1 + o) for o in (-1, 1)},
        depth=depth,
        poses={o: t(s.relative_pose(1 + o, 1))[None] for o in (-1, 1)},
        observed=observed,
        seen=seen,
        K=t(s.K)[None],
        normal=t(s.normals[1])[None],
        height=float(s.height),
        pixels=pixel_grid(height, width, dtype=torch.float32),
        static=~dynamic & (depth > 0),
        lead=lead & (depth > 0),
        moving=dynamic & ~lead & (depth > 0),
    )


def static_world_flow(scene: Scene, o: int) -> Tensor:
    """The exact signed flow of pair ``o`` if nothing in the scene moved."""
    gamma = depth_to_gamma(scene.depth, scene.pixels, scene.K, scene.normal, scene.height)
    u_res = gamma_to_residual_flow(
        gamma, scene.pixels, scene.K, scene.poses[o], scene.normal, scene.height
    )
    return residual_flow_to_signed_flow(u_res, scene.pixels, scene.K, scene.poses[o])


def observed_flow(scene: Scene, o: int) -> Tensor:
    """The signed flow a perfect epipolar matcher outputs: the true motion's component on v."""
    T = scene.poses[o]
    H = homography(scene.K, T, scene.normal, scene.height)
    u, ok = match_to_residual_flow(scene.observed[o], scene.pixels, H)
    m = residual_flow_to_signed_flow(u, scene.pixels, scene.K, T)
    ok = ok & scene.seen[o]
    return torch.where(ok & torch.isfinite(m), m, torch.zeros_like(m))


@dataclass
class Teacher:
    """D_pp and masks of one pair, as MonoPP._teacher computes them."""

    depth: Tensor
    valid: Tensor
    cert_agree: Tensor  # agreement test only (GEOMETRY.md's M_cert)
    cert: Tensor  # agreement + parallax test


def teacher(
    scene: Scene,
    o: int,
    m: Tensor,
    model: ModelConfig,
    loss: LossConfig,
    cert_flow_px: float,
    cert_delta: float,
) -> Teacher:
    """D_pp, its validity and M_cert of pair ``o`` from the signed flow ``m``."""
    T, K, N, h, P = scene.poses[o], scene.K, scene.normal, scene.height, scene.pixels
    scale = P.shape[-1] / 640.0
    moving = bool(T[:, :3, 3].norm(dim=-1) >= loss.min_translation)
    u_res = signed_flow_to_residual_flow(m, P, K, T)
    gamma, valid = signed_flow_to_gamma(m, P, K, T, N, h)
    depth, positive = gamma_to_depth(gamma, P, K, N, h, return_valid=True)
    ok = valid & positive & moving
    depth = torch.where(ok, depth.clamp(model.min_depth, model.max_depth), 0)
    H = homography(K, T, N, h)
    eps = loss.cert_eps_px * scale
    agree = certainty_mask(u_res, depth, P, K, T, H, eps, valid=ok)
    cert = certainty_mask(
        u_res,
        depth,
        P,
        K,
        T,
        H,
        eps,
        valid=ok,
        normal=N,
        height=h,
        flow_px=cert_flow_px * scale,
        delta=cert_delta,
    )
    return Teacher(depth=depth, valid=ok, cert_agree=agree, cert=cert)


def noisy(m: Tensor, sigma_px: float, seed: int) -> Tensor:
    """m plus i.i.d. Gaussian noise of ``sigma_px`` pixels at 640 px width."""
    g = torch.Generator().manual_seed(seed)
    return m + sigma_px * (m.shape[-1] / 640.0) * torch.randn(m.shape, generator=g)


class Tally:
    """Pixel-weighted sums: count, kept, sum of relative error of kept and of removed, bad."""

    def __init__(self) -> None:
        self.sums: dict[tuple, list[float]] = defaultdict(lambda: [0.0] * 6)

    def add(self, key: tuple, base: Tensor, keep: Tensor, rel: Tensor, delta: float) -> None:
        """Add the pixels ``base``; ``keep`` among them are kept; rel = |D - D*| / D*."""
        kept, removed = base & keep, base & ~keep
        s = self.sums[key]
        s[0] += int(base.sum())
        s[1] += int(kept.sum())
        s[2] += float(rel[kept].sum())
        s[3] += float(rel[removed].sum())
        s[4] += int((rel[kept] > delta).sum())

    def get(self, key: tuple) -> dict[str, float]:
        """count, kept fraction, AbsRel of kept, AbsRel of removed, fraction of kept > delta."""
        n, k, rk, rr, bad, _ = self.sums[key]
        return {
            "n": n,
            "kept": k / n if n else float("nan"),
            "abs_rel": rk / k if k else float("nan"),
            "abs_rel_removed": rr / (n - k) if n - k else float("nan"),
            "bad": bad / k if k else float("nan"),
        }


def _pct(x: float) -> str:
    return "n/a" if x != x else f"{100 * x:.1f}%"


def _num(x: float) -> str:
    return "n/a" if x != x else f"{x:.3f}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def measure_cert(
    scenes: dict[int, Scene],
    noise: float,
    flow_px: float,
    delta: float,
    near_px: float,
    model: ModelConfig,
    loss: LossConfig,
) -> Tally:
    """D_pp errors near/away from the epipole under no M_cert, agreement, agreement + parallax."""
    tally = Tally()
    for seed, scene in scenes.items():
        eval_px = (scene.depth > 0) & (scene.depth <= EVAL_MAX_DEPTH)
        for o in (-1, 1):
            m = noisy(static_world_flow(scene, o), noise, 1000 * seed + 10 + o)
            tp = teacher(scene, o, m, model, loss, flow_px, delta)
            e, _ = epipole(scene.K, scene.poses[o])
            dist = (scene.pixels - e[:, :, None, None]).norm(dim=1, keepdim=True)
            near = dist < near_px * scene.pixels.shape[-1] / 640.0
            rel = (tp.depth - scene.depth).abs() / scene.depth.clamp(min=1e-6)
            for region, sel in (("near", near), ("far", ~near)):
                base = eval_px & sel & tp.valid
                for name, keep in (("none", tp.valid), ("agree", tp.cert_agree), ("cert", tp.cert)):
                    tally.add((name, region), base, keep, rel, delta)
    return tally


def reprojection_errors(scene: Scene, depth: Tensor, alpha: float) -> list[Tensor]:
    """pe(source warped with ``depth``, target) per source; invalid pixels get a large error."""
    errors = []
    for o, source in scene.sources.items():
        warped, valid = warp_with_depth(source, depth, scene.poses[o], scene.K)
        errors.append(
            torch.where(valid, photometric_error(warped, scene.target, alpha), INVALID_ERROR)
        )
    return errors


def measure_automask(
    scenes: dict[int, Scene],
    noise: float,
    flow_px: float,
    delta: float,
    model: ModelConfig,
    loss: LossConfig,
) -> Tally:
    """Which pixels the student's and the teacher's own auto-mask keep for L_pp."""
    tally = Tally()
    alpha = loss.ssim_alpha
    for seed, scene in scenes.items():
        offsets = (-1, 1)
        target = scene.target
        identity = [photometric_error(scene.sources[o], target, alpha) for o in offsets]
        pairs = {
            j: teacher(
                scene,
                j,
                noisy(observed_flow(scene, j), noise, 1000 * seed + 20 + j),
                model,
                loss,
                flow_px,
                delta,
            )
            for j in offsets
        }
        # Students: the oracle (GT depth; sky at max_depth) and a motion-fitting one, whose
        # depth on moving cars is the noise-free observed-flow depth (max_depth where invalid).
        oracle = torch.where(
            scene.depth > 0, scene.depth, torch.full_like(scene.depth, model.max_depth)
        )
        fitted = teacher(scene, -1, observed_flow(scene, -1), model, loss, 0.0, delta)
        on_car = scene.lead | scene.moving
        fit_depth = torch.where(
            fitted.valid, fitted.depth, torch.full_like(oracle, model.max_depth)
        )
        fitting = torch.where(on_car, fit_depth, oracle)
        students = {}
        for name, depth in (("oracle", oracle), ("fitting", fitting)):
            students[name] = automask(reprojection_errors(scene, depth, alpha), identity)
        for tp in pairs.values():
            own = automask(reprojection_errors(scene, tp.depth, alpha), identity)
            rel = (tp.depth - scene.depth).abs() / scene.depth.clamp(min=1e-6)
            for base_name, base in (("cert", tp.cert), ("valid", tp.valid)):
                for mask_name, keep in (
                    ("student (oracle depth)", students["oracle"]),
                    ("student (motion-fitting depth)", students["fitting"]),
                    ("teacher (D_pp's own)", own),
                ):
                    for cat in ("static", "lead", "moving"):
                        sel = base & getattr(scene, cat)
                        tally.add((base_name, mask_name, cat), sel, keep, rel, delta)
    return tally


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """The command line."""
    loss = LossConfig()
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5])
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument(
        "--moving-objects", type=int, default=3, help="cars in the other lanes besides the lead car"
    )
    parser.add_argument(
        "--noise-px", type=float, default=0.5, help="flow noise (std, pixels at 640 px width)"
    )
    parser.add_argument("--cert-flow-px", type=float, default=loss.cert_flow_px)
    parser.add_argument("--cert-delta", type=float, default=loss.cert_delta)
    parser.add_argument(
        "--near-px",
        type=float,
        default=20.0,
        help="'near the epipole' radius, pixels at 640 px width",
    )
    parser.add_argument("--sweep-noise", type=float, nargs="*", default=[0.25, 0.5, 1.0])
    parser.add_argument("--sweep-cert", type=float, nargs="*", default=[0.0, 0.25, 0.5, 1.0])
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    problems = []
    if args.width < 8 or args.height < 8:
        problems.append(f"--width/--height must be >= 8, got {args.width} x {args.height}")
    if args.noise_px < 0 or any(x < 0 for x in args.sweep_noise):
        problems.append("--noise-px and --sweep-noise must be >= 0")
    if args.cert_flow_px < 0 or any(x < 0 for x in args.sweep_cert):
        problems.append("--cert-flow-px and --sweep-cert must be >= 0")
    if args.cert_delta <= 0:
        problems.append(f"--cert-delta must be > 0, got {args.cert_delta}")
    if args.near_px <= 0:
        problems.append(f"--near-px must be > 0, got {args.near_px}")
    if problems:
        parser.error("; ".join(problems))
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Render the scenes, measure, print the tables. Returns the exit status."""
    args = parse_args(argv)
    with torch.no_grad():  # scoped: a caller in the same process keeps its autograd
        return _measure(args)


def _measure(args: argparse.Namespace) -> int:
    model, loss = ModelConfig(), LossConfig()
    seeds = list(dict.fromkeys(args.seeds))
    from tqdm import tqdm

    scenes = {
        seed: load_scene(seed, args.width, args.height, args.moving_objects)
        for seed in tqdm(seeds, desc="scenes", unit="scene", disable=args.quiet, file=sys.stderr)
    }
    n_lead = sum(int(s.lead.sum()) for s in scenes.values())
    print(
        f"# {PROG}: seeds {seeds}, {args.width}x{args.height}, lead car + "
        f"{args.moving_objects} moving cars; flow noise {args.noise_px:g} px (at 640 px); "
        f"M_cert eps {loss.cert_eps_px:g} px, parallax flow {args.cert_flow_px:g} px, "
        f"delta {args.cert_delta:g}; near = within {args.near_px:g} px of the epipole; "
        f"{n_lead} lead-car pixels\n"
    )

    tally = measure_cert(
        scenes, args.noise_px, args.cert_flow_px, args.cert_delta, args.near_px, model, loss
    )
    labels = {
        "none": "no M_cert (D_pp valid)",
        "agree": f"M_cert agreement only (GEOMETRY.md, eps {loss.cert_eps_px:g} px)",
        "cert": f"M_cert agreement + parallax ({args.cert_flow_px:g} px, "
        f"delta {args.cert_delta:g})",
    }
    rows = []
    for name, label in labels.items():
        near, far = tally.get((name, "near")), tally.get((name, "far"))
        rows.append(
            [
                label,
                _pct(near["kept"]),
                _num(near["abs_rel"]),
                _num(near["abs_rel_removed"]),
                _pct(near["bad"]),
                _pct(far["kept"]),
                _num(far["abs_rel"]),
                _num(far["abs_rel_removed"]),
                _pct(far["bad"]),
            ]
        )
    n_near, n_far = tally.get(("none", "near"))["n"], tally.get(("none", "far"))["n"]
    print(
        f"## 1. M_cert: D_pp on static-world flow ({int(n_near)} valid pixels near the "
        f"epipole, {int(n_far)} elsewhere)\n"
    )
    print(
        _table(
            [
                "mask",
                "near: kept",
                "near: AbsRel kept",
                "near: AbsRel removed",
                f"near: kept with rel. error > {args.cert_delta:g}",
                "elsewhere: kept",
                "elsewhere: AbsRel kept",
                "elsewhere: AbsRel removed",
                f"elsewhere: kept with rel. error > {args.cert_delta:g}",
            ],
            rows,
        )
    )

    if args.sweep_noise and args.sweep_cert:
        rows = []
        bar = tqdm(
            total=len(args.sweep_noise) * len(args.sweep_cert),
            desc="sweep",
            disable=args.quiet,
            file=sys.stderr,
        )
        for noise in args.sweep_noise:
            for flow_px in args.sweep_cert:
                t = measure_cert(scenes, noise, flow_px, args.cert_delta, args.near_px, model, loss)
                near, far = t.get(("cert", "near")), t.get(("cert", "far"))
                rows.append(
                    [
                        f"{noise:g}",
                        f"{flow_px:g}",
                        _pct(near["kept"]),
                        _num(near["abs_rel"]),
                        _pct(far["kept"]),
                        _num(far["abs_rel"]),
                    ]
                )
                bar.update()
        bar.close()
        print(
            f"\n## 2. M_cert over flow noise x cert_flow_px (delta {args.cert_delta:g}; "
            "cert_flow_px 0 = agreement test only)\n"
        )
        print(
            _table(
                [
                    "flow noise px",
                    "cert_flow_px",
                    "near: kept",
                    "near: AbsRel kept",
                    "elsewhere: kept",
                    "elsewhere: AbsRel kept",
                ],
                rows,
            )
        )

    tally = measure_automask(scenes, args.noise_px, args.cert_flow_px, args.cert_delta, model, loss)
    print(
        "\n## 3. M_auto for L_pp: pixels kept among those L_pp's other masks leave "
        "(observed flow; pooled over both pairs)\n"
    )
    rows = []
    for base_name, base_label in (("cert", "valid & M_cert"), ("valid", "valid (no M_cert)")):
        for mask_name in (
            "student (oracle depth)",
            "student (motion-fitting depth)",
            "teacher (D_pp's own)",
        ):
            st, ld, mv = (
                tally.get((base_name, mask_name, c)) for c in ("static", "lead", "moving")
            )
            sums = [tally.sums[(base_name, mask_name, c)] for c in ("static", "lead", "moving")]
            kept_all = sum(s[1] for s in sums)
            precision = sums[0][1] / kept_all if kept_all else float("nan")
            abs_rel = sum(s[2] for s in sums) / kept_all if kept_all else float("nan")
            bad = sum(s[4] for s in sums) / kept_all if kept_all else float("nan")
            rows.append(
                [
                    base_label,
                    mask_name,
                    f"{_pct(st['kept'])} of {int(st['n'])}",
                    f"{_pct(ld['kept'])} of {int(ld['n'])}",
                    f"{_pct(mv['kept'])} of {int(mv['n'])}",
                    _pct(precision),
                    _num(abs_rel),
                    _pct(bad),
                ]
            )
    print(
        _table(
            [
                "base",
                "auto-mask",
                "static kept",
                "lead car kept",
                "other moving kept",
                "static among kept",
                "D_pp AbsRel of kept",
                f"kept with rel. error > {args.cert_delta:g}",
            ],
            rows,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
