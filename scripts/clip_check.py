"""Check a checkpoint trained on a short clip against the real-video depth targets.

    python scripts/clip_check.py --checkpoint RUN/checkpoints/last.pt --frames DIR \
        --camera DIR/camera.yaml [--json OUT.json]

For every frame of DIR (sorted), at the checkpoint's resolution with the clip's own K:
- the depth's spread: 95th / 5th percentile (a scene, not a constant: target >= 4);
- the road in front of the car (bottom 15% of the image, middle 30% of its width): median of
  predicted depth / the depth of the road plane ``camera_height`` below the camera with the
  given pitch and roll (target 1 +- 0.1);
- the camera height the predicted road implies (the same pixels: h_pred = h * median ratio);
- with ``--checkpoint``'s pose net: the predicted speed, metres per frame.

Prints one summary line per quantity (median and range over frames) and writes the per-frame
values to ``--json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch


def road_plane_depth(K: np.ndarray, height: int, width: int, camera_height: float,
                     pitch_deg: float, roll_deg: float) -> np.ndarray:  # fmt: skip
    """Depth (camera z) of the road plane n . X = h at every pixel; inf above the horizon.

    n is the downward road normal in the OpenCV camera frame for the given pitch (positive =
    looking down) and roll (GEOMETRY.md): (-sin r cos p, cos r cos p, sin p).
    """
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    n = np.array([-math.sin(r) * math.cos(p), math.cos(r) * math.cos(p), math.sin(p)])
    u, v = np.meshgrid(np.arange(width) + 0.0, np.arange(height) + 0.0)
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    denom = (n @ rays).reshape(height, width)
    with np.errstate(divide="ignore"):
        return np.where(denom > 1e-6, camera_height / denom, np.inf)


def front_road_box(height: int, width: int) -> tuple[slice, slice]:
    """Rows of the bottom 15% and columns of the middle 30% of the image."""
    top = int(round(height * 0.85))
    left, right = int(round(width * 0.35)), int(round(width * 0.65))
    return slice(top, height), slice(left, right)


def _first(*values):
    return next(v for v in values if v is not None)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--frames", required=True, help="folder of the clip's frames")
    parser.add_argument("--camera", required=True, help="the clip's camera.yaml")
    parser.add_argument("--camera-height", type=float, help="default: the camera file's")
    parser.add_argument(
        "--pitch-deg", type=float, help="default: RUN/road_normal.json's, the camera file's, 0"
    )
    parser.add_argument(
        "--roll-deg", type=float, help="default: RUN/road_normal.json's, the camera file's, 0"
    )
    parser.add_argument("--json", help="write the per-frame values here")
    args = parser.parse_args(argv)

    from monopp.data.folder import list_frames, read_camera_file
    from monopp.data.images import load_rgb
    from monopp.data.transforms import resize, to_tensor
    from monopp.deploy.model import load_depth_model
    from monopp.evaluation.pose import load_pose_model, predict_relative_poses

    model, cfg = load_depth_model(args.checkpoint)
    H, W = cfg.data.height, cfg.data.width
    camera = read_camera_file(args.camera)
    frames = list_frames(Path(args.frames))
    if len(frames) < 2:
        print(f"clip_check: {args.frames} holds {len(frames)} frames, need >= 2", file=sys.stderr)
        return 2
    K = np.array(camera["K"], dtype=np.float64)
    if camera.get("normalized"):
        K = np.diag([W, H, 1.0]) @ K
    else:
        size = camera.get("size")
        if size is None:  # K in pixels of the frames themselves
            size = load_rgb(frames[0]).size
        K = np.diag([W / size[0], H / size[1], 1.0]) @ K
    h = args.camera_height if args.camera_height is not None else camera.get("camera_height")
    if h is None:
        h = cfg.data.camera_height
    # the pitch / roll the run estimated (model.road_normal learned or motion), else the file's
    estimated = Path(args.checkpoint).resolve().parent.parent / "road_normal.json"
    road = json.loads(estimated.read_text()) if estimated.is_file() else {}
    pitch = _first(args.pitch_deg, road.get("pitch_deg"), camera.get("pitch_deg"), 0.0)
    roll = _first(args.roll_deg, road.get("roll_deg"), camera.get("roll_deg"), 0.0)
    plane = road_plane_depth(K, H, W, h, pitch, roll)
    rows, cols = front_road_box(H, W)

    spread, road, heights = [], [], []
    with torch.no_grad():
        for path in frames:
            image = to_tensor(resize(load_rgb(path), H, W))[None]
            depth = model(image)[0, 0].numpy().astype(np.float64)
            p5, p95 = np.percentile(depth, [5, 95])
            spread.append(float(p95 / p5))
            ratio = float(np.median(depth[rows, cols] / plane[rows, cols]))
            road.append(ratio)
            heights.append(h * ratio)
    pose_net, pose_cfg = load_pose_model(args.checkpoint)
    T = predict_relative_poses(pose_net, frames, H, W)
    speed = np.linalg.norm(T[:, :3, 3], axis=1)
    yaw = np.degrees(np.arctan2(T[:, 0, 2], T[:, 2, 2]))

    def line(name, values, target=""):
        v = np.asarray(values)
        return (f"{name}: median {np.median(v):.3f} (min {v.min():.3f}, max {v.max():.3f})"
                f"{target}")  # fmt: skip

    print(
        f"{args.checkpoint}: {len(frames)} frames at {W}x{H}, camera {h} m, "
        f"pitch {pitch:.2f} deg, roll {roll:.2f} deg"
    )
    print(line("depth p95/p5", spread, f"; frames >= 4: {np.mean(np.array(spread) >= 4):.0%}"))
    print(line("front road depth / plane depth", road, " (target 1 +- 0.1)"))
    print(line("camera height implied by the road, m", heights))
    print(line("predicted speed, m/frame", speed))
    print(line("predicted yaw, deg/frame", yaw))
    if args.json:
        Path(args.json).write_text(json.dumps({
            "spread_p95_p5": spread, "road_ratio": road, "implied_height": heights,
            "speed": speed.tolist(), "yaw_deg": yaw.tolist(),
        }, indent=1) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
