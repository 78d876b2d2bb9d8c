"""Measure a camera's pitch and roll against the road from a stretch of video, once.

    python scripts/camera_angles.py --frames DIR --camera CAMERA.yaml [--gap 1] [--every 1]
        [--detector sift|orb] [--poses POSES.txt] [--trapezoid Y0,XL0,XR0,Y1,XL1,XR1]
        [--out angles.json]

The scale of MonoPP's pose comes from the road homography under the camera height and the
road normal, and a pitch error of 1 deg moves the learned length by about 10% (README "The
scale's error budget"). A camera file (``camera.yaml``: ``pitch_deg``, ``roll_deg``) with
angles measured once on a flat, straight stretch of road fixes that for every clip of the
rig. This script gives two scale-free estimates from consecutive frame pairs, each pair's
relative pose from features and the essential matrix (:func:`monopp.geometry.two_view.
relative_pose`, no training):

- ``direction``: the direction of travel, which lies in the road plane when the car drives
  along a flat road: pitch = atan2(-d_y, d_z) (the pitch only);
- ``plane``: the plane that carries the pair's feature matches inside the road trapezoid
  from one frame to the other under that pose (:func:`monopp.geometry.two_view.road_plane`):
  pitch and roll.

With ``--poses`` (KITTI odometry format, one 3x4 camera-to-world row a frame, metric) the
plane is also fitted under the GT pose, which gives the camera height the features' road
implies. The two estimates agree on a flat road driven straight; where they do not (a ramp's
vertical curve, a cambered or sloped verge inside the trapezoid) the stretch is not one to
measure the camera on, and the script says so instead of printing camera-file values.

Prints the median, mean and standard error over the pairs of each estimate (a tqdm bar per
pair), then either a ``camera.yaml`` suggestion or the disagreement; ``--out`` writes every
pair's numbers and the summary as JSON. Exit status 0, or 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from monopp.geometry.normals import DEFAULT_TRAPEZOID  # noqa: E402
from monopp.geometry.two_view import (  # noqa: E402
    TwoViewSettings,
    match_features,
    relative_pose,
    road_plane,
)

# the estimates' medians must agree within this (degrees) for a camera-file suggestion
AGREEMENT_DEG = 0.3
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _summary(values: list[float]) -> dict | None:
    if not values:
        return None
    v = np.asarray(values, dtype=np.float64)
    se = float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else float("nan")
    return {"median": float(np.median(v)), "mean": float(v.mean()), "se": se, "pairs": len(v)}


def _read_camera(path: Path) -> np.ndarray:
    import yaml

    try:
        cam = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise SystemExit(f"camera_angles: cannot read --camera {path}: {err}") from None
    missing = [k for k in ("fx", "fy", "cx", "cy") if not isinstance(cam, dict) or k not in cam]
    if missing:
        raise SystemExit(f"camera_angles: --camera {path} lacks {', '.join(missing)}")
    return np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]], float)


def _read_poses(path: Path, count: int) -> np.ndarray:
    try:
        rows = np.loadtxt(path, ndmin=2)
    except (OSError, ValueError) as err:
        raise SystemExit(f"camera_angles: cannot read --poses {path}: {err}") from None
    if rows.shape[1] != 12 or len(rows) < count:
        raise SystemExit(
            f"camera_angles: --poses {path} has {len(rows)} rows of {rows.shape[1]} values; "
            f"expected at least {count} rows (one a frame) of 12 (a 3x4 camera-to-world pose)"
        )
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3] = rows.reshape(-1, 3, 4)
    return poses


def measure(
    frames: list[Path],
    K: np.ndarray,
    settings: TwoViewSettings,
    gap: int = 1,
    every: int = 1,
    poses: np.ndarray | None = None,
    trapezoid: tuple[float, ...] = DEFAULT_TRAPEZOID,
    progress: bool = True,
) -> dict:
    """Per-pair estimates and their summary; pairs are (target i, source i + gap)."""
    from PIL import Image
    from tqdm import tqdm

    pairs = []
    starts = range(0, len(frames) - gap, every)
    for i in tqdm(starts, desc="pairs", unit="pair", disable=not progress):
        target = np.asarray(Image.open(frames[i]).convert("L"))
        source = np.asarray(Image.open(frames[i + gap]).convert("L"))
        row: dict = {"target": frames[i].name, "source": frames[i + gap].name}
        matches = match_features(target, source, settings)  # detected once, used thrice
        T = None if matches is None else relative_pose(target, source, K, settings, matches)
        if T is not None:
            d = -T[:3, :3].T @ T[:3, 3]  # the source camera's centre in the target frame
            if d[2] < 0:  # the source is behind (a reversing car, or frames in reverse)
                d = -d
            row["direction_pitch_deg"] = math.degrees(math.atan2(-d[1], d[2]))
            plane = road_plane(target, source, K, T, settings, trapezoid, matches=matches)
            if plane is not None:
                row["plane_pitch_deg"], row["plane_roll_deg"] = plane.pitch_deg, plane.roll_deg
                row["plane_inliers"] = plane.inliers
        if poses is not None and matches is not None:
            G = np.linalg.inv(poses[i + gap]) @ poses[i]  # T_src_tgt: target i, source i + gap
            plane = road_plane(target, source, K, G, settings, trapezoid, matches=matches)
            if plane is not None:
                row["gt_plane_pitch_deg"], row["gt_plane_roll_deg"] = (
                    plane.pitch_deg,
                    plane.roll_deg,
                )
                row["gt_plane_height_m"] = 1.0 / plane.inverse_height
        pairs.append(row)

    def column(key: str) -> list[float]:
        return [p[key] for p in pairs if key in p]

    summary = {
        key: _summary(column(key))
        for key in (
            "direction_pitch_deg",
            "plane_pitch_deg",
            "plane_roll_deg",
            "gt_plane_pitch_deg",
            "gt_plane_roll_deg",
            "gt_plane_height_m",
        )
    }
    direction, plane = summary["direction_pitch_deg"], summary["plane_pitch_deg"]
    verdict = None
    if direction and plane:
        difference = plane["median"] - direction["median"]
        verdict = {
            "difference_deg": difference,
            "agree": abs(difference) <= AGREEMENT_DEG,
            "pitch_deg": 0.5 * (plane["median"] + direction["median"]),
            "roll_deg": summary["plane_roll_deg"]["median"],
        }
    return {"pairs": pairs, "summary": summary, "verdict": verdict}


def format_report(result: dict) -> str:
    names = {
        "direction_pitch_deg": "direction of travel: pitch",
        "plane_pitch_deg": "road plane (two-view pose): pitch",
        "plane_roll_deg": "road plane (two-view pose): roll",
        "gt_plane_pitch_deg": "road plane (GT pose): pitch",
        "gt_plane_roll_deg": "road plane (GT pose): roll",
        "gt_plane_height_m": "road plane (GT pose): camera height (m)",
    }
    lines = [f"{'estimate':42s} {'median':>8s} {'mean':>8s} {'+- se':>7s} {'pairs':>6s}"]
    for key, label in names.items():
        s = result["summary"][key]
        if s is not None:
            lines.append(
                f"{label:42s} {s['median']:8.3f} {s['mean']:8.3f} {s['se']:7.3f} {s['pairs']:6d}"
            )
    verdict = result["verdict"]
    if verdict is None:
        lines.append("no estimate: too few pairs with a two-view pose and road matches")
    elif verdict["agree"]:
        lines.append(
            f"the estimates agree within {AGREEMENT_DEG} deg: camera.yaml "
            f"pitch_deg: {verdict['pitch_deg']:.2f}  roll_deg: {verdict['roll_deg']:.2f}"
        )
    else:
        lines.append(
            f"the estimates disagree by {verdict['difference_deg']:+.2f} deg (more than "
            f"{AGREEMENT_DEG}): this stretch is not a flat road driven straight (a vertical "
            "curve, sloped verges in the trapezoid); measure the camera on another one"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", required=True, type=Path, help="folder of consecutive frames")
    parser.add_argument("--camera", required=True, type=Path, help="camera.yaml (fx fy cx cy)")
    parser.add_argument("--gap", type=int, default=1, help="frames between a pair (default 1)")
    parser.add_argument("--every", type=int, default=1, help="use every N-th pair (default 1)")
    parser.add_argument("--detector", choices=("sift", "orb"), default="sift")
    parser.add_argument("--poses", type=Path, help="metric GT poses, KITTI odometry format")
    parser.add_argument("--trapezoid", metavar="Y0,XL0,XR0,Y1,XL1,XR1", help="road region")
    parser.add_argument("--out", type=Path, help="write every pair and the summary as JSON")
    args = parser.parse_args(argv)
    if args.gap < 1 or args.every < 1:
        parser.error(f"--gap {args.gap} and --every {args.every} must be at least 1")
    if not args.frames.is_dir():
        parser.error(f"--frames {args.frames} is not a folder")
    frames = sorted(p for p in args.frames.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if len(frames) <= args.gap:
        parser.error(f"--frames {args.frames} has {len(frames)} images; need more than --gap")
    trapezoid = DEFAULT_TRAPEZOID
    if args.trapezoid:
        try:
            trapezoid = tuple(float(v) for v in args.trapezoid.split(","))
        except ValueError:
            trapezoid = ()
        if len(trapezoid) != 6:
            parser.error(f"--trapezoid {args.trapezoid!r}: expected six numbers")
    K = _read_camera(args.camera)
    poses = _read_poses(args.poses, len(frames)) if args.poses else None
    settings = (
        TwoViewSettings(detector="sift", ratio=0.7, ransac_px=0.3)
        if args.detector == "sift"
        else TwoViewSettings()
    )
    result = measure(frames, K, settings, args.gap, args.every, poses, trapezoid)
    print(format_report(result))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
