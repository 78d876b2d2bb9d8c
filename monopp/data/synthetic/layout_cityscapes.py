"""The preprocessed Cityscapes layout: triplet JPEGs, camera files, test frames and GT depths.

Cityscapes layout (``--layout cityscapes``, PROTOCOL.md E.2-E.5)
----------------------------------------------------------------
City ``synth``, stems ``synth_%06d_%06d`` (sequence, frame); the triplet neighbours are the
adjacent rendered frames (t-1, t, t+1)::

    DIR/synth/<stem>.jpg                    train/val targets: frames t-1 | t | t+1 side by side
                                            (3W x H, JPEG quality 95 by default).
    DIR/synth/<stem>_cam.txt                "fx,0,cx,0,fy,cy,0,0,1" (%f) for one W x H frame.
    DIR/camera_trainvaltest/camera/{train,test}/synth/<stem>_camera.json
                                            Cityscapes camera json: extrinsic {baseline 0.22,
                                            pitch (rad), roll (rad), x 1.7, y 0, yaw 0,
                                            z = camera height}, intrinsic {fx, fy, u0, v0} (pixels
                                            of the full test image / of a W x H frame; the
                                            bottom crop leaves them unchanged). train holds the
                                            train and val stems.
    DIR/leftImg8bit/test/synth/<stem>_leftImg8bit.png
                                            test frames rendered at W x Hf with Hf = ceil(4H/3),
                                            the bottom quarter included, so the Cityscapes eval
                                            crop to the top rows [0, Hf * 3 // 4) = [0, H) gives a
                                            W x H frame with the training geometry.
    DIR/splits/synthetic/gt_depths/%03d_depth.npy
                                            float32 Hf x W GT depth (metres, 0 = invalid) of
                                            test line i.
    DIR/splits/synthetic/{train,val,test}_files.txt
                                            "synth <stem>" lines (PROTOCOL section 1 format):
                                            train/val targets skip each sequence's first and
                                            last frame; test lists every frame.
    DIR/synthetic_info.json

The frames are W x H (default 1024 x 384, the preprocessed Cityscapes size, with the
Cityscapes normalised K (1.10475, 2.94961, 0.53563, 0.66815), 1.22 m, pitch 2.18 deg). A
loader should normalise ``_cam.txt`` by the actual frame size (image width / 3, height);
manydepth's hard-coded 1024 / 384 is only right at the default size.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from monopp.data.synthetic.render import _render
from monopp.data.synthetic.world import _World
from monopp.data.synthetic.writers import _to_uint8, _write_json, _write_png, _write_text

CITY = "synth"


def cityscapes_stem(sequence: int, frame: int) -> str:
    """Cityscapes-style file stem of frame ``frame`` of sequence ``sequence``."""
    return f"{CITY}_{sequence:06d}_{frame:06d}"


def _cityscapes_camera_json(world: _World, K: np.ndarray) -> dict:
    p = world.params
    return {
        "extrinsic": {
            "baseline": 0.22,
            "pitch": math.radians(p.pitch_deg),
            "roll": math.radians(p.roll_deg),
            "x": 1.7,
            "y": 0.0,
            "yaw": 0.0,
            "z": p.camera_height,
        },
        "intrinsic": {"fx": K[0, 0], "fy": K[1, 1], "u0": K[0, 2], "v0": K[1, 2]},
    }


def _write_cityscapes_sequence(root: Path, world: _World, index: int, K, width, height,
                               supersample, role, test_offset, jpeg_quality, progress) -> None:
    num_frames = world.params.num_frames
    camera = _cityscapes_camera_json(world, K)
    if role == "test":
        full_height = math.ceil(4 * height / 3)
        for k in range(num_frames):
            image, depth, _ = _render(world, k, K, width, full_height, supersample)
            stem = cityscapes_stem(index, k)
            _write_png(root / "leftImg8bit" / "test" / CITY / f"{stem}_leftImg8bit.png",
                       _to_uint8(image))
            _write_json(root / "camera_trainvaltest" / "camera" / "test" / CITY
                        / f"{stem}_camera.json", camera)
            gt = root / "splits" / "synthetic" / "gt_depths" / f"{test_offset + k:03d}_depth.npy"
            gt.parent.mkdir(parents=True, exist_ok=True)
            np.save(gt, depth.astype(np.float32))
            progress(1)
        return
    frames = []
    for k in range(num_frames):
        frames.append(_to_uint8(_render(world, k, K, width, height, supersample)[0]))
        progress(1)
    cam_txt = ",".join(f"{v:f}" for v in K.ravel()) + "\n"
    for k in range(1, num_frames - 1):
        stem = cityscapes_stem(index, k)
        triplet = np.concatenate(frames[k - 1 : k + 2], axis=1)[..., ::-1]
        path = root / CITY / f"{stem}.jpg"
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), np.ascontiguousarray(triplet),
                           [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]):
            raise OSError(f"could not write {path}")
        _write_text(root / CITY / f"{stem}_cam.txt", cam_txt)
        _write_json(root / "camera_trainvaltest" / "camera" / "train" / CITY
                    / f"{stem}_camera.json", camera)
