"""Temporary KITTI raw folders for the data tests (never copies of ../shared into the repo)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

DRIVE = "2011_09_26/2011_09_26_drive_0001_sync"
SEQ40 = Path("data/kitti_raw_2011_09_26_image02_seq40/input")
CALIB = Path("data/kitti_2011_09_26_calib/test_data/kitti/2011_09_26_calib/2011_09_26")

# P_rect_02 of 2011_09_26 (PROTOCOL A.1)
FX, CX, CY = 721.5377, 609.5593, 172.854


def real_kitti(root: Path, shared: Path, frames=range(40), drive: str = DRIVE) -> Path:
    """Symlink the real seq40 frames into root/<drive>/image_02/data and the calib into the
    date folder. Returns the image folder."""
    data = root / drive / "image_02" / "data"
    data.mkdir(parents=True)
    for k in frames:
        (data / f"{k:010d}.png").symlink_to(shared / SEQ40 / f"{k:010d}.png")
    date = root / drive.split("/")[0]
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt"):
        if not (date / name).exists():
            (date / name).symlink_to(shared / CALIB / name)
    return data


def write_split(path: Path, lines) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{line}\n" for line in lines))
    return path


def write_calib(
    date_dir: Path, K: np.ndarray, size: tuple[int, int], K_right: np.ndarray | None = None
) -> None:
    """A minimal calib_cam_to_cam.txt with P_rect_02 = [K | 0] and S_rect_0x = size (W, H).

    P_rect_03 = [K | 0] too, or with ``K_right`` a distinct right camera [K_right | t], t the
    0.54 m stereo baseline times fx as in KITTI (the loaders read the 3 x 3 part only).
    """
    date_dir.mkdir(parents=True, exist_ok=True)
    right = np.hstack([K, np.zeros((3, 1))])
    if K_right is not None:
        right = np.hstack([K_right, [[-0.54 * K_right[0, 0]], [0.0], [0.0]]])
    P = {"02": np.hstack([K, np.zeros((3, 1))]), "03": right}
    rows = ["calib_time: 01-Jan-2011 00:00:00", "R_rect_00: 1 0 0 0 1 0 0 0 1"]
    for cam in ("02", "03"):
        rows.append(f"S_rect_{cam}: {size[0]:e} {size[1]:e}")
        rows.append(f"P_rect_{cam}: " + " ".join(f"{v:e}" for v in P[cam].ravel()))
    (date_dir / "calib_cam_to_cam.txt").write_text("\n".join(rows) + "\n")


def tiny_kitti(
    root: Path, frames: int = 5, size=(40, 24), seed: int = 0, drive: str = DRIVE, ext: str = "png"
) -> list[np.ndarray]:
    """A small drive of random RGB frames (W x H = size) with a calib file. Returns the frames."""
    rng = np.random.default_rng(seed)
    data = root / drive / "image_02" / "data"
    data.mkdir(parents=True, exist_ok=True)
    images = []
    for k in range(frames):
        array = rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
        Image.fromarray(array).save(data / f"{k:010d}.{ext}", quality=95)
        images.append(array)
    K = np.array([[30.0, 0, 19.5], [0, 30.0, 11.5], [0, 0, 1]])
    write_calib(root / drive.split("/")[0], K, size)
    return images


def write_extras(
    root: Path, poses: np.ndarray, size=(40, 24), drive: str = DRIVE, camera: dict | None = None
) -> None:
    """poses.txt (camera-to-world, one 3x4 per line), a dynamic mask and GT depth per frame,
    and optionally camera.json."""
    folder = root / drive
    (folder / "poses.txt").write_text(
        "".join(" ".join(f"{v:.10e}" for v in T[:3].ravel()) + "\n" for T in poses)
    )
    (folder / "dynamic_mask").mkdir(exist_ok=True)
    depth_dir = folder / "proj_depth" / "groundtruth" / "image_02"
    depth_dir.mkdir(parents=True, exist_ok=True)
    for k in range(len(poses)):
        mask = np.zeros((size[1], size[0]), np.uint8)
        mask[:, : size[0] // 4] = 255  # the left quarter moves
        Image.fromarray(mask).save(folder / "dynamic_mask" / f"{k:010d}.png")
        depth = np.tile(np.arange(size[0], dtype=np.uint16) * 256 + 256 * (k + 1), (size[1], 1))
        depth[0] = 0  # top row invalid
        Image.fromarray(depth).save(depth_dir / f"{k:010d}.png")
    if camera is not None:
        (folder / "camera.json").write_text(json.dumps(camera))


def tiny_kitti_config(tmp_path: Path, modes=("train", "val", "test"), **overrides):
    """A DataConfig over an 8-frame :func:`tiny_kitti` drive at 32x16, split 'mine'.

    The split lists frames 1-6 for each of ``modes``; ``overrides`` replace DataConfig fields.
    """
    from monopp.config import DataConfig

    tiny_kitti(tmp_path / "kitti", frames=8)
    lines = [f"{DRIVE} {k} l" for k in range(1, 7)]
    for mode in modes:
        write_split(tmp_path / "splits" / "mine" / f"{mode}_files.txt", lines)
    fields = dict(
        data_path=str(tmp_path / "kitti"),
        splits_dir=str(tmp_path / "splits"),
        split="mine",
        height=16,
        width=32,
        num_workers=0,
    )
    return DataConfig(**{**fields, **overrides})
