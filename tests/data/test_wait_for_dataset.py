"""torchrun's other ranks wait for rank 0's synthetic dataset instead of writing it too."""

import threading
import time

import pytest
from conftest import TINY_CONFIG

from monopp.config import load_config
from monopp.data.synthetic import ensure_dataset, wait_for_dataset


def tiny(path, *overrides):
    return load_config([TINY_CONFIG], [f"data.data_path={path}", *overrides]).data


def test_a_waiting_rank_returns_once_the_generating_rank_has_finished(tmp_path):
    """The waiter starts on an empty folder and can only return once the dataset is whole.

    No sleep orders the two: the waiter is started first and is still waiting (it cannot
    return on an empty folder; its timeout is far away) when generation begins. What it
    counts right after returning is the whole dataset, whatever the machine's speed.
    """
    cfg = tiny(tmp_path / "world")
    seen = {}

    def waiting_rank():
        try:
            root = wait_for_dataset(cfg, timeout_s=600, poll_s=0.05)
        except Exception as error:  # reported by the main thread
            seen["error"] = error
            return
        # counted before the main thread goes on: the wait ended once every frame was written
        seen["root"] = root
        seen["frames"] = len(list((root / "2011_01_01").glob("*/image_02/data/*.png")))
        seen["depths"] = len(
            list((root / "2011_01_01").glob("*/proj_depth/groundtruth/image_02/*.png"))
        )

    waiter = threading.Thread(target=waiting_rank, daemon=True)
    waiter.start()
    waiter.join(timeout=0.2)
    assert waiter.is_alive() and not seen  # nothing there: it waits (no return, no error)
    ensure_dataset(cfg, quiet=True)  # rank 0
    waiter.join(timeout=600)  # a hang guard, not a speed bound
    assert not waiter.is_alive() and "error" not in seen, seen
    assert seen["root"] == tmp_path / "world"
    assert seen["frames"] == seen["depths"] == 4 * 6  # every frame of the 4 sequences
    assert wait_for_dataset(cfg, timeout_s=0) == seen["root"]  # complete: no wait at all


def test_waiting_names_the_folder_when_nothing_appears(tmp_path):
    start = time.monotonic()
    with pytest.raises(
        ValueError, match=r"no complete synthetic dataset appeared in .*within 0.2 s"
    ):
        wait_for_dataset(tiny(tmp_path / "never"), timeout_s=0.2, poll_s=0.05)
    # It did wait for its timeout (a lower bound holds however slow the machine is).
    assert time.monotonic() - start >= 0.2


def test_a_dataset_with_other_settings_is_an_error_not_a_wait(tmp_path):
    ensure_dataset(tiny(tmp_path / "world"), quiet=True)
    other = tiny(tmp_path / "world", "data.synthetic.seed=3")
    with pytest.raises(ValueError, match=r"other settings \(seed\)"):
        wait_for_dataset(other, timeout_s=60)


def test_supersampling_is_a_setting_of_the_world(tmp_path):
    import numpy as np
    from PIL import Image

    plain = ensure_dataset(tiny(tmp_path / "plain"), quiet=True)
    smooth = ensure_dataset(tiny(tmp_path / "smooth", "data.synthetic.supersample=3"), quiet=True)
    W, H = tiny(tmp_path).width, tiny(tmp_path).height
    fine = ensure_dataset(
        tiny(tmp_path / "fine", f"data.width={3 * W}", f"data.height={3 * H}"), quiet=True
    )
    name = "2011_01_01/2011_01_01_drive_0000_sync"
    frame = f"{name}/image_02/data/0000000002.png"
    a, b, c = (
        np.asarray(Image.open(root / frame)).astype(np.float64) for root in (plain, smooth, fine)
    )
    # the same world rendered 3x larger and box-filtered down is what anti-aliasing
    # approaches: 3 x 3 rays a pixel come closer to it than one (measured: 6.3 against 8.8
    # grey levels mean absolute difference)
    box = c.reshape(H, 3, W, 3, 3).mean(axis=(1, 3))
    assert np.abs(b - box).mean() < 0.85 * np.abs(a - box).mean()
    depth = f"{name}/proj_depth/groundtruth/image_02/0000000002.png"
    assert np.array_equal(
        np.asarray(Image.open(plain / depth)), np.asarray(Image.open(smooth / depth))
    )  # the depth is the pixel centre's either way
    # a world of another supersampling is never reused in its place
    with pytest.raises(ValueError, match=r"other settings \(supersample\)"):
        ensure_dataset(tiny(tmp_path / "smooth"), quiet=True)
    with pytest.raises(Exception, match="data.synthetic.supersample"):
        tiny(tmp_path / "x", "data.synthetic.supersample=5")
