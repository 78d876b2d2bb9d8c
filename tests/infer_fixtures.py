"""Checkpoints and input files for the inference and export tests (no pytest fixtures here)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from conftest import TINY_CONFIG
from PIL import Image
from synthetic_samples import SceneSamples

from monopp.config import load_config
from monopp.data.synthetic import make_scene
from monopp.trainer import Trainer
from monopp.utils.checkpoint import load_checkpoint, save_checkpoint

TRAIN_HEIGHT, TRAIN_WIDTH = 64, 128  # configs/synthetic_tiny.yaml


def tiny_world(root: Path) -> Path:
    """A synthetic world at the tiny config's size: 3 sequences x 6 frames (1 train, 1 val,
    1 test), one moving car, in ``root / "synthetic"``."""
    from monopp.data import synthetic

    data = root / "synthetic"
    args = ["--out", str(data), "--sequences", "3", "--frames", "6", "--width", str(TRAIN_WIDTH),
            "--height", str(TRAIN_HEIGHT), "--moving-objects", "1", "--quiet"]  # fmt: skip
    if synthetic.main(args) != 0:
        raise RuntimeError(f"the synthetic generator failed for {data}")
    return data


def tiny_checkpoint(path: Path) -> Path:
    """An untrained student of configs/synthetic_tiny.yaml (64 x 128), via Trainer.save."""
    cfg = load_config([TINY_CONFIG], ["model.num_scales=1"])
    return Trainer(cfg, SceneSamples(n=2)).save(path)


def constant_depth_checkpoint(source: Path, path: Path, depth: float) -> Path:
    """A copy of ``source`` whose student predicts ``depth`` metres at every pixel.

    The full-resolution disparity head gets zero weights and the bias whose sigmoid is the
    disparity of ``depth`` (1/D = 1/max + (1/min - 1/max) disp).
    """
    state = load_checkpoint(source)
    m = state["config"]["model"]
    disp = (1 / depth - 1 / m["max_depth"]) / (1 / m["min_depth"] - 1 / m["max_depth"])
    state["model"]["depth_decoder.heads.0.weight"].zero_()
    state["model"]["depth_decoder.heads.0.bias"].fill_(math.log(disp / (1 - disp)))
    return save_checkpoint(state, path)


def write_frames(folder: Path, width: int, height: int, count: int, seed: int = 0):
    """Render a scene and write its frames as PNGs; returns (paths, scene)."""
    folder.mkdir(parents=True, exist_ok=True)
    scene = make_scene(width=width, height=height, num_frames=count, seed=seed)
    paths = []
    for k in range(count):
        path = folder / f"frame{k}.png"
        Image.fromarray((scene.images[k] * 255).round().astype(np.uint8)).save(path)
        paths.append(path)
    return paths, scene


def write_video(path: Path, width: int, height: int, count: int, seed: int = 0) -> Path:
    """An MJPG .avi of ``count`` rendered frames."""
    import cv2

    scene = make_scene(width=width, height=height, num_frames=count, seed=seed)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (width, height))
    assert writer.isOpened()
    for image in scene.images:
        writer.write(cv2.cvtColor((image * 255).round().astype(np.uint8), cv2.COLOR_RGB2BGR))
    writer.release()
    return path


FOLDER_CAMERA = dict(
    fx=230.4, fy=204.8, cx=127.5, cy=60.0, image_width=256, image_height=128,
    camera_height=1.3, pitch_deg=2.0, roll_deg=-1.0,
)  # fmt: skip
"""The camera file of :func:`folder_checkpoint`'s training data (256 x 128 frames)."""


def folder_checkpoint(root: Path, path: Path) -> Path:
    """An untrained student "trained" on the folder dataset with the camera FOLDER_CAMERA.

    Writes 3 frames of 256 x 128 into ``root/drive``, ``root/camera.yaml`` and a split, builds
    the training set as ``monopp.train`` does (data.dataset=folder) and saves via Trainer.save.
    """
    import yaml

    from monopp.data.loader import build_dataset

    write_frames(root / "drive", 256, 128, 3, seed=5)
    (root / "camera.yaml").write_text(yaml.safe_dump(FOLDER_CAMERA))
    split = root / "train_files.txt"
    split.write_text("drive 1\n")
    cfg = load_config(
        [TINY_CONFIG],
        ["model.num_scales=1", "data.dataset=folder", f"data.data_path={root}"],
    )
    return Trainer(cfg, build_dataset(cfg.data, split, mode="train")).save(path)


def spread_depth_checkpoint(source: Path, path: Path, scale: float = 1.0) -> Path:
    """A copy of ``source`` whose untrained depth spreads over ~2-40 m, times ``scale``.

    ``scale`` multiplies model.min_depth and model.max_depth, which multiplies every predicted
    depth by ``scale`` (exactly, in floating point, for a power of two).
    """
    state = load_checkpoint(source)
    state["model"]["depth_decoder.heads.0.bias"].fill_(-4.0)
    state["model"]["depth_decoder.heads.0.weight"].mul_(20.0)
    model = state["config"]["model"]
    model["min_depth"] *= scale
    model["max_depth"] *= scale
    return save_checkpoint(state, path)
