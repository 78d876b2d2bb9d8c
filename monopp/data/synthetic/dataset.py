"""Datasets for training configs: generate once (``ensure_dataset``), or wait for it.

``ensure_dataset(cfg)`` writes the KITTI-layout dataset a ``DataConfig`` trains on through the
command line (``monopp.data.synthetic.cli.main``), unless a complete one with the same settings
is already there; ``wait_for_dataset(cfg)`` is what the other ranks of a distributed run call
while rank 0 generates it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from monopp.data.synthetic.cli import main


def ensure_dataset(cfg, quiet: bool = False) -> Path:
    """Generate the synthetic dataset a config trains on, unless it is already there.

    Writes the KITTI raw layout to ``cfg.data_path`` at the training size (``cfg.width`` x
    ``cfg.height``) with the config's camera height, pitch and roll and the generation
    settings of ``cfg.synthetic``. A complete dataset written by this generator with the same
    settings is reused; an incomplete one (an interrupted run) is regenerated; anything else
    at that path is an error, never overwritten.

    Args:
        cfg: a :class:`monopp.config.DataConfig` with ``dataset`` "synthetic".
        quiet: no progress bar.

    Returns:
        The dataset folder.

    Raises:
        ValueError: ``cfg.data_path`` holds something that is not a matching synthetic dataset.
    """
    root = Path(cfg.data_path)
    sy = cfg.synthetic
    wanted = _wanted_settings(cfg)
    info_path = root / "synthetic_info.json"
    overwrite = False
    if info_path.is_file():
        info = json.loads(info_path.read_text())
        settings = info.get("settings", {})
        same = all(settings.get(k) == v for k, v in wanted.items())
        if info.get("complete") and same:
            return root
        if info.get("complete") and not same:
            raise _other_settings(root, settings, wanted)
        overwrite = True  # an interrupted generation: ours, incomplete
    elif root.exists() and any(root.iterdir()):
        raise ValueError(
            f"data.data_path: '{root}' exists and is not a synthetic dataset "
            "(no synthetic_info.json); refusing to write into it"
        )
    argv = [
        "--out", str(root), "--layout", "kitti",
        "--sequences", str(sy.sequences), "--frames", str(sy.frames),
        "--width", str(cfg.width), "--height", str(cfg.height),
        "--camera-height", repr(cfg.camera_height), "--pitch", repr(cfg.camera_pitch_deg),
        "--roll", repr(cfg.camera_roll_deg), "--seed", str(sy.seed),
        "--moving-objects", str(sy.moving_objects),
        "--lead-car-fraction", repr(sy.lead_car_fraction),
        "--standstill-fraction", repr(sy.standstill_fraction),
        "--creep-fraction", repr(sy.creep_fraction),
        "--val-sequences", str(sy.val_sequences), "--test-sequences", str(sy.test_sequences),
        "--supersample", str(sy.supersample),
    ]  # fmt: skip
    if overwrite:
        argv.append("--overwrite")
    if quiet:
        argv.append("--quiet")
    main(argv)
    return root


def _wanted_settings(cfg) -> dict:
    """The generation settings a DataConfig asks for (as synthetic_info.json records them)."""
    sy = cfg.synthetic
    return {
        "layout": "kitti",
        "sequences": sy.sequences,
        "frames": sy.frames,
        "width": cfg.width,
        "height": cfg.height,
        "camera_height": cfg.camera_height,
        "pitch_deg": cfg.camera_pitch_deg,
        "roll_deg": cfg.camera_roll_deg,
        "seed": sy.seed,
        "moving_objects": sy.moving_objects,
        "lead_car_fraction": sy.lead_car_fraction,
        "standstill_fraction": sy.standstill_fraction,
        "creep_fraction": sy.creep_fraction,
        "val_sequences": sy.val_sequences,
        "test_sequences": sy.test_sequences,
        "supersample": sy.supersample,
    }


def _other_settings(root: Path, settings: dict, wanted: dict) -> ValueError:
    differ = sorted(k for k, v in wanted.items() if settings.get(k) != v)
    return ValueError(
        f"data.data_path: '{root}' holds a synthetic dataset made with other settings "
        f"({', '.join(differ)}); delete it or point data.data_path elsewhere"
    )


def wait_for_dataset(cfg, timeout_s: float = 600.0, poll_s: float = 0.5) -> Path:
    """Wait until another process has finished :func:`ensure_dataset` for ``cfg``.

    Under torchrun only rank 0 generates the dataset; the other ranks wait here, so that no
    two processes write the same folder.

    Args:
        cfg: a :class:`monopp.config.DataConfig` with ``dataset`` "synthetic".
        timeout_s: How long to wait for a complete dataset with ``cfg``'s settings.
        poll_s: Seconds between looks at ``synthetic_info.json``.

    Returns:
        The dataset folder.

    Raises:
        ValueError: The folder holds a complete dataset made with other settings, or no
            complete dataset appeared within ``timeout_s``.
    """
    root = Path(cfg.data_path)
    info_path = root / "synthetic_info.json"
    wanted = _wanted_settings(cfg)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            info = json.loads(info_path.read_text())
        except (OSError, ValueError):  # not there yet, or being written
            info = {}
        if info.get("complete"):
            settings = info.get("settings", {})
            if all(settings.get(k) == v for k, v in wanted.items()):
                return root
            raise _other_settings(root, settings, wanted)
        if time.monotonic() >= deadline:
            raise ValueError(
                f"data.data_path: no complete synthetic dataset appeared in '{root}' within "
                f"{timeout_s:g} s (the first process generates it; did it fail?)"
            )
        time.sleep(poll_s)
