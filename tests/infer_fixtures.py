"""Checkpoints and input files for the inference and export tests (no pytest fixtures here)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image
from synthetic_samples import SceneSamples

from monopp.config import load_config
from monopp.data.synthetic import make_scene
from monopp.trainer import Trainer
from monopp.utils.checkpoint import load_checkpoint, save_checkpoint

TRAIN_HEIGHT, TRAIN_WIDTH = 64, 128  # configs/synthetic_tiny.yaml


def tiny_checkpoint(path: Path) -> Path:
    """An untrained student of configs/synthetic_tiny.yaml (64 x 128), via Trainer.save."""
    cfg = load_config(["configs/synthetic_tiny.yaml"], ["model.num_scales=1"])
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
