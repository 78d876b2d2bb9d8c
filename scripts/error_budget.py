"""The metric scale's error budget in the synthetic world: where L_homo puts the pose length.

    python scripts/error_budget.py [--scenes 12] [--out runs/error_budget.json]

MonoPP's scale comes from one place: the road homography H = K (R - t n^T / h) K^-1 is right
only for the metric translation t, given the camera height h and the road normal n, and L_homo
on M_flat pulls the pose net there; L_mono then carries that scale into the depth. So the
scale a trained model can reach is bounded by where L_homo's minimum over the translation
length lies when something it assumes is wrong. This script renders static synthetic triplets
(exact poses, normal, height, road labels), keeps the GT rotation, scales the GT translation
by ``a`` and finds the ``a*`` that minimises L_homo (grid, then a parabola through the best
three), summed over all scenes, for each perturbation:

- the exact model (true height and normal) on the GT road pixels, and on the trapezoid prior
  (what M_flat falls back to; the fraction of its pixels that are not road is printed);
- the camera height assumed 5% too high / too low;
- the pitch / roll assumed 1 deg off; a camera pitched 2 deg and rolled 1 deg taken as level;
- a lead car inside the trapezoid (moving at the ego speed);
- the resolution (192x64 against 320x96).

The pose (and through L_mono the depth) comes out ``a*`` times the truth: the depth ratio
GT/pred a model would reach is 1 / a*. Per-scene minima give the spread one triplet has.
Training dynamics (steps, the pose net's path from zero) are not in this table: README
"Real video" has them.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch

GRID = np.round(np.arange(0.70, 1.3001, 0.02), 4)


def _triplets(count, width, height, **scene_kw):
    from monopp.data.synthetic import make_scene

    return [
        make_scene(width=width, height=height, num_frames=3, seed=seed, **scene_kw)
        for seed in range(count)
    ]


def _batch(scenes):
    """Target (frame 1), sources (frames 0, 2) and T_src_tgt of each scene."""
    to_t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    target = torch.stack([to_t(s.images[1]).permute(2, 0, 1) for s in scenes])
    sources = {o: torch.stack([to_t(s.images[1 + o]).permute(2, 0, 1) for s in scenes])
               for o in (-1, 1)}  # fmt: skip
    poses = {o: np.stack([np.linalg.inv(s.poses[1 + o]) @ s.poses[1] for s in scenes])
             for o in (-1, 1)}  # fmt: skip
    K = torch.stack([to_t(s.K) for s in scenes])
    road = torch.stack([to_t(s.labels[1] == 1) for s in scenes])[:, None] > 0
    return target, sources, poses, K, road


def _landscape(scenes, mask_kind, height_factor=1.0, pitch_err=0.0, roll_err=0.0, alpha=0.85):
    """L_homo over GRID for every scene: [scenes, len(GRID)]; and the mask used."""
    from monopp.geometry import homography, road_normal, warp_with_homography
    from monopp.geometry.normals import trapezoid_mask
    from monopp.losses import homography_loss

    target, sources, poses, K, road = _batch(scenes)
    n, _, h, w = target.shape
    if mask_kind == "road":
        mask = road
    else:
        from monopp.config import LossConfig

        trapezoid = tuple(LossConfig().flat.trapezoid)  # the configs' default prior
        mask = trapezoid_mask(h, w, trapezoid).expand(n, -1, -1, -1).clone()
    pitch = torch.tensor([math.radians(s.pitch_deg + pitch_err) for s in scenes])
    roll = torch.tensor([math.radians(s.roll_deg + roll_err) for s in scenes])
    normal = road_normal(pitch, roll)
    cam_h = torch.tensor([s.height * height_factor for s in scenes])
    values = np.zeros((n, len(GRID)))
    for j, a in enumerate(GRID):
        warped, valid = {}, {}
        for o in (-1, 1):
            T = poses[o].copy()
            T[:, :3, 3] *= a
            H = homography(K, torch.as_tensor(T, dtype=torch.float32), normal, cam_h)
            warped[o], valid[o] = warp_with_homography(sources[o], H)
        for i in range(n):
            values[i, j] = float(
                homography_loss(
                    target[i : i + 1],
                    [warped[o][i : i + 1] for o in (-1, 1)],
                    [valid[o][i : i + 1] for o in (-1, 1)],
                    [mask[i : i + 1]],
                    alpha,
                )
            )
    return values, mask, road


def argmin(values: np.ndarray) -> float:
    """The minimiser of a sampled curve over GRID: a parabola through the best three."""
    j = int(np.argmin(values))
    if j == 0 or j == len(GRID) - 1:
        return float(GRID[j])
    y0, y1, y2 = values[j - 1 : j + 2]
    step = GRID[1] - GRID[0]
    denom = y0 - 2 * y1 + y2
    offset = 0.0 if denom <= 0 else 0.5 * (y0 - y2) / denom
    return float(GRID[j] + offset * step)


def budget_row(name, scenes, mask_kind, **kw) -> dict:
    values, mask, road = _landscape(scenes, mask_kind, **kw)
    per_scene = [argmin(v) for v in values]
    a_star = argmin(values.mean(axis=0))
    not_road = float((mask & ~road).sum() / mask.sum())
    return {
        "row": name,
        "a_star": a_star,
        "ratio_gt_pred": 1.0 / a_star,
        "per_scene_std": float(np.std(per_scene)),
        "per_scene_min": float(min(per_scene)),
        "per_scene_max": float(max(per_scene)),
        "mask": mask_kind,
        "mask_not_road": not_road,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=12, help="static triplets per row")
    parser.add_argument("--out", help="write the rows as JSON here")
    args = parser.parse_args(argv)
    if args.scenes < 1:
        parser.error("--scenes: at least 1")
    torch.set_grad_enabled(False)
    n = args.scenes
    small = _triplets(n, 192, 64)
    rows = [
        budget_row("exact, GT road pixels", small, "road"),
        budget_row("exact, trapezoid prior", small, "trapezoid"),
        budget_row("height assumed +5%", small, "road", height_factor=1.05),
        budget_row("height assumed -5%", small, "road", height_factor=0.95),
        budget_row("pitch assumed +1 deg", small, "road", pitch_err=1.0),
        budget_row("pitch assumed -1 deg", small, "road", pitch_err=-1.0),
        budget_row("roll assumed +1 deg", small, "road", roll_err=1.0),
        budget_row("pitch +1 deg, trapezoid", small, "trapezoid", pitch_err=1.0),
    ]
    tilted = _triplets(n, 192, 64, pitch_deg=2.0, roll_deg=1.0)
    rows.append(budget_row("camera pitch 2 / roll 1 deg, true normal", tilted, "road"))
    rows.append(
        budget_row(
            "camera pitch 2 / roll 1 deg, taken as level", tilted, "road", pitch_err=-2.0,
            roll_err=-1.0,
        )
    )
    lead = _triplets(n, 192, 64, lead_car=True)
    rows.append(budget_row("lead car, trapezoid prior", lead, "trapezoid"))
    large = _triplets(n, 320, 96)
    rows.append(budget_row("320x96, GT road pixels", large, "road"))
    rows.append(budget_row("320x96, trapezoid prior", large, "trapezoid"))
    rows.append(budget_row("320x96, pitch assumed +1 deg", large, "road", pitch_err=1.0))

    print(f"L_homo minimum over the translation length, {n} static triplets a row (192x64 "
          "unless named); GT rotation")  # fmt: skip
    print("| row | a* (pose length / true) | depth ratio GT/pred | per-scene a* std (min-max) "
          "| M_flat not road |")  # fmt: skip
    print("| --- | --- | --- | --- | --- |")
    for r in rows:
        print(
            f"| {r['row']} | {r['a_star']:.3f} | {r['ratio_gt_pred']:.3f} | "
            f"{r['per_scene_std']:.3f} ({r['per_scene_min']:.2f}-{r['per_scene_max']:.2f}) | "
            f"{100 * r['mask_not_road']:.1f}% |"
        )
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
