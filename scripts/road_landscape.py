"""L_homo around the true pose of a clip with GT poses: where the road loss pulls the pose.

    python scripts/road_landscape.py --data-path DATA --splits-dir SPLITS --poses POSES.txt \
        [--height 64 --width 192] [--every 4] [--normal PITCH,ROLL ...]

DATA / SPLITS as for ``configs/clip_cpu.yaml`` (the ``folder`` dataset, split ``clip``);
POSES holds the clip's camera-to-world 3x4 matrices (KITTI odometry format), one line per
frame of the sorted frame folder. With the trapezoid prior as M_flat (what an untrained
student's L_homo reads) it prints L_homo, averaged over every ``--every``-th training target:

- over the translation length (x the GT length) with the GT rotation,
- over the rotation (fraction of the GT rotation) with the GT and with a zero translation,
- along the joint path (the same fraction of both) and without any rotation,
- over the camera pitch and roll at the GT pose;
- over the translation length at each ``--normal PITCH,ROLL`` (degrees);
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
    for pitch, roll in args.normals:
        name = f"length (GT rotation, pitch {pitch:+g} roll {roll:+g} deg)"
        show(name, wide, lambda a, p=pitch, r=roll: loss(1, a, pitch=p, roll=r))
    # with zero translation the homography is the rotation's alone, for any depth
    image = torch.ones_like(flat)
    fractions = (0, 0.25, 0.5, 0.75, 1.0, 1.25)
    show("rotation, whole image (zero translation)", fractions, lambda a: loss(a, 0, mask=image))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
