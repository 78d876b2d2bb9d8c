"""L_homo around the true pose of a clip with GT poses: where the road loss pulls the pose.

    python scripts/road_landscape.py --data-path DATA --splits-dir SPLITS --poses POSES.txt \
        [--height 64 --width 192] [--every 4] [--normal PITCH,ROLL ...]
        [--trapezoid Y0,XL0,XR0,Y1,XL1,XR1 ...]

DATA / SPLITS as for ``configs/clip_cpu.yaml`` (the ``folder`` dataset, split ``clip``);
POSES holds the clip's camera-to-world 3x4 matrices (KITTI odometry format), one line per
frame of the sorted frame folder. With the trapezoid prior as M_flat (what an untrained
student's L_homo reads) it prints L_homo, averaged over every ``--every``-th training target:

- over the translation length (x the GT length) with the GT rotation,
- over the rotation (fraction of the GT rotation) with the GT and with a zero translation,
- along the joint path (the same fraction of both) and without any rotation,
- over the camera pitch and roll at the GT pose;
- over the translation length at each ``--normal PITCH,ROLL`` (degrees), and where its minimum
  lies (a*, a parabola through the three grid points around the lowest; the pose a trained
  model reaches is then a* x the GT, its depth ratio GT/pred 1 / a*), once per ``--trapezoid``
  (the M_flat region, normalised image coordinates as ``loss.flat.trapezoid``) when given;
- the rotation alone over the whole image (what L_mono sees of it, for any depth).

A minimum away from 1.0, or a path that is flat or rises from the zero pose, is where a pose
net trained by L_homo from scratch stops (README "Real video").
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch


def rotation_fraction(R: np.ndarray, a: float) -> np.ndarray:
    """R ** a: the rotation about the same axis by a times the angle (Rodrigues)."""
    angle = math.acos(float(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    if angle < 1e-12:
        return np.eye(3)
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    axis /= 2 * math.sin(angle)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    t = a * angle
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * k @ k


def _normal(text: str) -> tuple[float, float]:
    try:
        pitch, roll = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--normal wants PITCH,ROLL in degrees, got {text!r}"
        ) from None
    return pitch, roll


def _trapezoid(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 6 or not all(0.0 <= v <= 1.0 for v in values):
        raise argparse.ArgumentTypeError(
            f"--trapezoid wants 6 comma-separated numbers in [0, 1], got {text!r}"
        )
    return values


def fitted_minimum(xs, ys) -> float:
    """x of the parabola through the lowest grid point and its two neighbours."""
    i = int(np.argmin(ys))
    j = min(max(i, 1), len(xs) - 2)
    c = np.polyfit(xs[j - 1 : j + 2], ys[j - 1 : j + 2], 2)
    return float(-c[1] / (2 * c[0])) if c[0] > 0 else float(xs[i])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-path", required=True)
    parser.add_argument("--splits-dir", required=True)
    parser.add_argument("--poses", required=True)
    parser.add_argument("--height", type=int, default=64)
    parser.add_argument("--width", type=int, default=192)
    parser.add_argument("--every", type=int, default=4, help="use every n-th training target")
    parser.add_argument(
        "--normal",
        dest="normals",
        type=_normal,
        action="append",
        default=[],
        metavar="PITCH,ROLL",
        help="also the length at this road normal (degrees; repeatable)",
    )
    parser.add_argument(
        "--trapezoid",
        dest="trapezoids",
        type=_trapezoid,
        action="append",
        default=[],
        metavar="Y0,XL0,XR0,Y1,XL1,XR1",
        help="the --normal lengths also with this M_flat trapezoid (repeatable)",
    )
    args = parser.parse_args(argv)

    from monopp.batch import collate
    from monopp.config import load_config
    from monopp.data.loader import build_dataset
    from monopp.geometry import homography, road_normal, warp_with_homography
    from monopp.geometry.normals import trapezoid_mask
    from monopp.losses import homography_loss

    cfg = load_config(
        [Path(__file__).resolve().parents[1] / "configs" / "clip_cpu.yaml"],
        [
            f"data.data_path={args.data_path}",
            f"data.splits_dir={args.splits_dir}",
            f"data.height={args.height}",
            f"data.width={args.width}",
            "data.flip_prob=0",
            "data.color_jitter_prob=0",
        ],
    )
    dataset = build_dataset(cfg.data, mode="train")
    indices = list(range(0, len(dataset), args.every))
    batch = collate([dataset[i] for i in indices])
    frames = [dataset.items[i].frame for i in indices]
    rows = np.loadtxt(args.poses).reshape(-1, 3, 4)
    world = np.concatenate([rows, np.tile([0, 0, 0, 1.0], (len(rows), 1, 1))], axis=1)
    flat = trapezoid_mask(args.height, args.width, tuple(cfg.loss.flat.trapezoid))
    flat = flat.expand(len(frames), -1, -1, -1)
    height = float(batch.camera_height[0])

    def loss(rot=1.0, length=1.0, pitch=0.0, roll=0.0, mask=flat):
        angles = torch.full((len(frames),), 1.0)
        normal = road_normal(angles * math.radians(pitch), angles * math.radians(roll))
        warped, valid = [], []
        for o in batch.offsets:
            poses = []
            for f in frames:
                T = np.linalg.inv(world[f + o]) @ world[f]  # T_src_tgt
                T[:3, :3] = rotation_fraction(T[:3, :3], rot)
                T[:3, 3] *= length
                poses.append(T)
            T = torch.tensor(np.stack(poses)).float()
            H = homography(batch.intrinsics.K, T, normal, height)
            w, v = warp_with_homography(batch.sources[o], H)
            warped.append(w)
            valid.append(v)
        return float(homography_loss(batch.target, warped, valid, [mask], cfg.loss.ssim_alpha))

    def show(name, values, fn):
        print(f"{name}: " + ", ".join(f"{v:g}: {fn(v):.4f}" for v in values))

    print(f"L_homo on {len(frames)} targets at {args.width}x{args.height}, trapezoid prior")
    show("length (GT rotation)", (0, 0.5, 0.8, 0.9, 1.0, 1.1, 1.25, 1.5), lambda a: loss(1, a))
    show("rotation (GT translation)", (0, 0.25, 0.5, 0.75, 1.0), lambda a: loss(a, 1))
    show("rotation (zero translation)", (0, 0.5, 1.0), lambda a: loss(a, 0))
    show("no rotation, length", (0, 1.0), lambda a: loss(0, a))
    show("joint path (both x a)", (0, 0.1, 0.25, 0.5, 0.75, 1.0), lambda a: loss(a, a))
    show("pitch deg (GT pose)", (-2, -1, 0, 1, 2), lambda p: loss(pitch=p))
    show("roll deg (GT pose)", (-3, -1.5, 0, 1.5, 3), lambda r: loss(roll=r))
    lengths = (0.8, 0.9, 1.0, 1.1, 1.25)
    show("length (GT rotation, pitch +1 deg)", lengths, lambda a: loss(1, a, pitch=1))
    # where the length's minimum goes when the road normal is off (a learned normal drifts)
    wide = (0.6, 0.7, 0.77, 0.85, 0.9, 1.0, 1.1)
    fine = np.arange(0.8, 1.3001, 0.025)
    trapezoids = [tuple(cfg.loss.flat.trapezoid)] + args.trapezoids
    for pitch, roll in args.normals:
        name = f"length (GT rotation, pitch {pitch:+g} roll {roll:+g} deg)"
        show(name, wide, lambda a, p=pitch, r=roll: loss(1, a, pitch=p, roll=r))
        for trapezoid in trapezoids:
            region = trapezoid_mask(args.height, args.width, trapezoid)
            region = region.expand(len(frames), -1, -1, -1)
            ys = [loss(1, a, pitch=pitch, roll=roll, mask=region) for a in fine]
            best = fitted_minimum(fine, ys)
            print(
                f"  minimum at pitch {pitch:+g} roll {roll:+g}, trapezoid "
                + ",".join(f"{v:g}" for v in trapezoid)
                + f": a* = {best:.3f} (depth ratio GT/pred {1 / best:.3f}), L_homo {min(ys):.4f}"
            )
    # with zero translation the homography is the rotation's alone, for any depth
    image = torch.ones_like(flat)
    fractions = (0, 0.25, 0.5, 0.75, 1.0, 1.25)
    show("rotation, whole image (zero translation)", fractions, lambda a: loss(a, 0, mask=image))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
