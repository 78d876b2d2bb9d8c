"""torchrun's other ranks wait for rank 0's synthetic dataset instead of writing it too."""

import threading
import time

import pytest

from monopp.config import load_config
from monopp.data.synthetic import ensure_dataset, wait_for_dataset


def tiny(path, *overrides):
    return load_config(["configs/synthetic_tiny.yaml"], [f"data.data_path={path}", *overrides]).data


def test_a_waiting_rank_returns_once_the_generating_rank_has_finished(tmp_path):
    cfg = tiny(tmp_path / "world")

    def rank0():
        time.sleep(0.3)  # the waiting rank starts first and finds nothing
        ensure_dataset(cfg, quiet=True)

    worker = threading.Thread(target=rank0)
    worker.start()
    root = wait_for_dataset(cfg, timeout_s=120, poll_s=0.05)
    # counted before rank 0 is joined: the wait ended only once every frame was written
    frames = sorted((root / "2011_01_01").glob("*/image_02/data/*.png"))
    depths = sorted((root / "2011_01_01").glob("*/proj_depth/groundtruth/image_02/*.png"))
    worker.join()
    assert root == tmp_path / "world"
    assert len(frames) == len(depths) == 4 * 6  # every frame of the 4 sequences
    assert wait_for_dataset(cfg, timeout_s=0) == root  # complete: no wait at all


def test_waiting_names_the_folder_when_nothing_appears(tmp_path):
    start = time.monotonic()
    with pytest.raises(
        ValueError, match=r"no complete synthetic dataset appeared in .*within 0.2 s"
    ):
        wait_for_dataset(tiny(tmp_path / "never"), timeout_s=0.2, poll_s=0.05)
    assert time.monotonic() - start < 5


def test_a_dataset_with_other_settings_is_an_error_not_a_wait(tmp_path):
    ensure_dataset(tiny(tmp_path / "world"), quiet=True)
    other = tiny(tmp_path / "world", "data.synthetic.seed=3")
    with pytest.raises(ValueError, match=r"other settings \(seed\)"):
        wait_for_dataset(other, timeout_s=60)
