"""The generation driver: renders every sequence of a dataset and writes the layout's files.

``write_dataset(args)`` runs one ``_sequence_job`` per sequence (in this process or in worker
processes; a job depends only on the seed and its index, so the bytes are the same either way)
and then writes the files that span sequences: the KITTI calibration, the split lists and
``synthetic_info.json``.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np

from monopp.data.synthetic.layout_cityscapes import (
    CITY,
    _write_cityscapes_sequence,
    cityscapes_stem,
)
from monopp.data.synthetic.layout_kitti import (
    KITTI_DATE,
    _write_kitti_sequence,
    kitti_calib_text,
    kitti_drive_name,
)
from monopp.data.synthetic.rig import _intrinsics
from monopp.data.synthetic.world import CREEP, STANDSTILL, _build_world, _Params
from monopp.data.synthetic.writers import _write_json, _write_text


def _sequence_job(job: dict, progress=None) -> dict:
    """Render and write one sequence (top level so that worker processes can run it)."""
    progress = progress or (lambda n: None)
    params = _Params(**job["params"])
    world = _build_world([job["seed"], job["index"]], params)
    K = np.asarray(job["K"])
    root = Path(job["out"])
    if job["layout"] == "kitti":
        _write_kitti_sequence(root, world, job["index"], K, job["width"], job["height"],
                              job["supersample"], progress)
    else:
        _write_cityscapes_sequence(root, world, job["index"], K, job["width"], job["height"],
                                   job["supersample"], job["role"], job["test_offset"],
                                   job["jpeg_quality"], progress)
    return {
        "index": job["index"],
        "split": job["role"],
        "cruise_speed": world.cruise_speed,
        "lead_car": bool(world.lead_instances),
        "standstill_steps": int((world.states == STANDSTILL).sum()),
        "creep_steps": int((world.states == CREEP).sum()),
        "moving_cars": int(world.prim_moving.sum() // 2),
    }


def _split_lines(layout: str, index: int, num_frames: int, role: str) -> list[str]:
    frames = range(num_frames) if role == "test" else range(1, num_frames - 1)
    if layout == "kitti":
        return [f"{kitti_drive_name(index)} {k} l" for k in frames]
    return [f"{CITY} {cityscapes_stem(index, k)}" for k in frames]


def _roles(args) -> list[str]:
    n_train = args.sequences - args.val_sequences - args.test_sequences
    return ["train"] * n_train + ["val"] * args.val_sequences + ["test"] * args.test_sequences


def write_dataset(args: argparse.Namespace) -> None:
    """Write the dataset that parsed and checked command-line arguments describe.

    Replaces a non-empty ``args.out`` (``monopp.data.synthetic.cli`` has checked that it was
    written by this generator), renders every sequence (in ``args.workers`` processes), then
    writes the calibration (KITTI layout), the split lists and ``synthetic_info.json``, which
    is marked complete last.

    Args:
        args: The namespace of ``build_parser()`` after ``cli._resolve`` filled in the layout
            defaults and the val/test sequence counts.
    """
    from tqdm import tqdm

    out = Path(args.out)
    if out.is_dir() and any(out.iterdir()):
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {
        "layout": args.layout,
        "sequences": args.sequences,
        "frames": args.frames,
        "width": args.width,
        "height": args.height,
        "camera_height": args.camera_height,
        "pitch_deg": args.pitch,
        "roll_deg": args.roll,
        "intrinsics": list(args.intrinsics),
        "seed": args.seed,
        "moving_objects": args.moving_objects,
        "lead_car_fraction": args.lead_car_fraction,
        "standstill_fraction": args.standstill_fraction,
        "creep_fraction": args.creep_fraction,
        "speed_range": list(args.speed_range),
        "oscillation_deg": args.oscillation,
        "brightness_jitter": args.brightness_jitter,
        "supersample": args.supersample,
        "max_depth": args.max_depth,
        "val_sequences": args.val_sequences,
        "test_sequences": args.test_sequences,
        "jpeg_quality": args.jpeg_quality,
    }
    info = {"generator": "monopp.data.synthetic", "layout": args.layout, "complete": False,
            "settings": settings}
    _write_json(out / "synthetic_info.json", info)  # marks the folder as ours (--overwrite)

    K = _intrinsics(args.width, args.height, args.intrinsics)
    roles = _roles(args)
    # The lead car is drawn per sequence from (seed, index) only, like the rest of the scene.
    jobs, test_offset = [], 0
    for index, role in enumerate(roles):
        lead = np.random.default_rng([args.seed, index, 7]).random() < args.lead_car_fraction
        params = dict(
            num_frames=args.frames, camera_height=args.camera_height, pitch_deg=args.pitch,
            roll_deg=args.roll, moving_objects=args.moving_objects, lead_car=bool(lead),
            speed_range=tuple(args.speed_range), standstill_fraction=args.standstill_fraction,
            creep_fraction=args.creep_fraction, oscillation_deg=args.oscillation,
            brightness_jitter=args.brightness_jitter, max_depth=args.max_depth,
        )
        jobs.append(dict(
            index=index, role=role, seed=args.seed, params=params, K=K.tolist(),
            out=str(out), layout=args.layout, width=args.width, height=args.height,
            supersample=args.supersample, test_offset=test_offset,
            jpeg_quality=args.jpeg_quality,
        ))
        if role == "test":
            test_offset += args.frames

    total = args.sequences * args.frames
    with tqdm(total=total, desc=f"synthetic {args.layout}", unit="frame",
              disable=args.quiet) as bar:
        if args.workers == 1:
            summaries = [_sequence_job(job, bar.update) for job in jobs]
        else:
            import multiprocessing

            summaries = []
            with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
                for summary in pool.imap(_sequence_job, jobs):
                    summaries.append(summary)
                    bar.update(args.frames)

    if args.layout == "kitti":
        cam_to_cam, velo_to_cam, imu_to_velo = kitti_calib_text(K, args.width, args.height)
        _write_text(out / KITTI_DATE / "calib_cam_to_cam.txt", cam_to_cam)
        _write_text(out / KITTI_DATE / "calib_velo_to_cam.txt", velo_to_cam)
        _write_text(out / KITTI_DATE / "calib_imu_to_velo.txt", imu_to_velo)
    split_dir = out / "splits" / "synthetic"
    for split in ("train", "val", "test"):
        lines = []
        for index, role in enumerate(roles):
            if role == split:
                lines += _split_lines(args.layout, index, args.frames, role)
        _write_text(split_dir / f"{split}_files.txt", "".join(line + "\n" for line in lines))
    info["complete"] = True
    info["K"] = K.tolist()
    info["sequences"] = summaries
    _write_json(out / "synthetic_info.json", info)
