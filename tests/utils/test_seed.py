"""RNG seeding and state capture: per-item seeding never touches CUDA; checkpoints restore."""

from __future__ import annotations

import multiprocessing
import random

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, Dataset

from monopp.trainer import SeededItems
from monopp.utils.seed import (
    host_rng_state,
    item_seed,
    rng_state,
    seed_host,
    set_rng_state,
)

# Every torch.cuda entry point that reads, writes or seeds a GPU generator (or initialises
# CUDA). A data item that reaches any of them fails in a DataLoader worker forked after the
# parent initialised CUDA.
_CUDA_RNG_CALLS = (
    "get_rng_state",
    "get_rng_state_all",
    "set_rng_state",
    "set_rng_state_all",
    "manual_seed",
    "manual_seed_all",
    "seed",
    "seed_all",
    "initial_seed",
    "_lazy_init",
    "current_device",
)


class _Touched(RuntimeError):
    pass


def _forbid(name: str):
    def call(*args, **kwargs):
        raise _Touched(f"a data item called torch.cuda.{name}")

    return call


def _pretend_cuda(monkeypatch, in_forked_worker: bool) -> None:
    """Make torch believe CUDA is available and initialised; every CUDA RNG call raises."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: True)
    for name in _CUDA_RNG_CALLS:
        monkeypatch.setattr(torch.cuda, name, _forbid(name))
    if in_forked_worker:
        # What a DataLoader worker forked from a CUDA parent sees: torch's own worker setup
        # (torch.manual_seed) then skips CUDA, as it does for real.
        monkeypatch.setattr(torch.cuda, "_is_in_bad_fork", lambda: True)


class _RandomItems(Dataset):
    """Items drawn from the python, numpy and torch CPU generators, like augmentation does."""

    def __len__(self) -> int:
        return 6

    def __getitem__(self, index: int) -> torch.Tensor:
        return torch.cat(
            [
                torch.rand(3, dtype=torch.float64),
                torch.tensor([random.random(), float(np.random.rand())], dtype=torch.float64),  # noqa: NPY002
                torch.tensor([float(index)], dtype=torch.float64),
            ]
        )


KEYS = [(0, i) for i in range(6)] + [(1, 0)]


def _fetch(num_workers: int) -> torch.Tensor:
    loader = DataLoader(
        SeededItems(_RandomItems(), seed=7),
        batch_size=1,
        sampler=KEYS,
        num_workers=num_workers,
        multiprocessing_context="fork" if num_workers else None,
    )
    return torch.cat(list(loader))


def _expected() -> torch.Tensor:
    """The items computed directly: each seeded on its own, as the trainer intends."""
    rows = []
    for epoch, index in KEYS:
        seed_host(item_seed(7, epoch, index))
        rows.append(_RandomItems()[index][None])
    return torch.cat(rows)


def test_items_do_not_touch_cuda_in_the_main_process(monkeypatch):
    expected = _expected()
    _pretend_cuda(monkeypatch, in_forked_worker=False)
    got = _fetch(num_workers=0)
    torch.testing.assert_close(got, expected, rtol=0, atol=0)
    # items are reproducible per key and differ between keys (the seeds reach every RNG)
    assert not torch.equal(got[0, :5], got[1, :5])
    assert not torch.equal(got[0, :5], got[6, :5])
    # an item leaves the main process's generators as they were (the DataLoader itself
    # draws its worker base seed from torch's generator, so fetch directly here)
    random.seed(1)
    before = host_rng_state()
    SeededItems(_RandomItems(), seed=7)[(2, 3)]
    after = host_rng_state()
    assert after["python"] == before["python"]
    assert torch.equal(after["torch"], before["torch"])
    assert all(np.array_equal(a, b) for a, b in zip(after["numpy"], before["numpy"], strict=True))


@pytest.mark.skipif(
    "fork" not in multiprocessing.get_all_start_methods(), reason="needs the fork start method"
)
def test_items_do_not_touch_cuda_in_forked_workers(monkeypatch):
    expected = _expected()
    _pretend_cuda(monkeypatch, in_forked_worker=True)
    torch.testing.assert_close(_fetch(num_workers=2), expected, rtol=0, atol=0)


def test_seed_host_leaves_cuda_alone(monkeypatch):
    _pretend_cuda(monkeypatch, in_forked_worker=False)
    seed_host(3)
    a = (random.random(), float(np.random.rand()), float(torch.rand(())))  # noqa: NPY002
    seed_host(3)
    assert (random.random(), float(np.random.rand()), float(torch.rand(()))) == a  # noqa: NPY002


def test_rng_state_round_trip_on_cpu():
    state = rng_state(torch.device("cpu"))
    assert "cuda" not in state
    first = (random.random(), float(np.random.rand()), torch.rand(4))  # noqa: NPY002
    set_rng_state(state, torch.device("cpu"))
    second = (random.random(), float(np.random.rand()), torch.rand(4))  # noqa: NPY002
    assert first[:2] == second[:2]
    assert torch.equal(first[2], second[2])


class _FakeCudaGenerators:
    """Records what reaches torch.cuda's per-device generator functions."""

    def __init__(self, monkeypatch, count: int = 4, current: int = 2):
        self.read, self.written = [], []
        monkeypatch.setattr(torch.cuda, "is_initialized", lambda: True)
        monkeypatch.setattr(torch.cuda, "current_device", lambda: current)
        monkeypatch.setattr(torch.cuda, "device_count", lambda: count)
        monkeypatch.setattr(torch.cuda, "get_rng_state_all", _forbid("get_rng_state_all"))
        monkeypatch.setattr(torch.cuda, "set_rng_state_all", _forbid("set_rng_state_all"))
        monkeypatch.setattr(torch.cuda, "get_rng_state", self._get)
        monkeypatch.setattr(torch.cuda, "set_rng_state", self._set)

    def _get(self, device):
        self.read.append(device)
        return torch.full((16,), device.index, dtype=torch.uint8)

    def _set(self, state, device):
        assert state.device.type == "cpu", "a CUDA generator state must be restored from the CPU"
        self.written.append((device, state.clone()))


def test_checkpoint_state_covers_only_the_training_device(monkeypatch):
    fake = _FakeCudaGenerators(monkeypatch)
    state = rng_state(torch.device("cuda", 1))
    assert fake.read == [torch.device("cuda", 1)]
    assert torch.equal(state["cuda"], torch.full((16,), 1, dtype=torch.uint8))
    fake.read.clear()
    rng_state()  # no device: the current one, because CUDA is initialised
    assert fake.read == [torch.device("cuda", 2)]
    fake.read.clear()
    assert "cuda" not in rng_state(torch.device("cpu")) and fake.read == []


def test_set_rng_state_moves_states_to_the_cpu(monkeypatch):
    state = rng_state(torch.device("cpu"))
    expected = torch.rand(5)
    fake = _FakeCudaGenerators(monkeypatch)
    # what torch.load(map_location="cuda") returns: the ByteTensors on the GPU. A tensor
    # whose .cpu() is observable stands in for a CUDA one.
    moved = []

    class OnDevice(torch.Tensor):
        def cpu(self, *args, **kwargs):
            moved.append(True)
            return torch.Tensor(self).clone()

    state["torch"] = state["torch"].as_subclass(OnDevice)
    state["cuda"] = torch.arange(16, dtype=torch.uint8).as_subclass(OnDevice)
    set_rng_state(state, torch.device("cuda", 1))
    assert len(moved) == 2
    assert torch.equal(torch.rand(5), expected)
    ((device, written),) = fake.written
    assert device == torch.device("cuda", 1)
    assert torch.equal(written, torch.arange(16, dtype=torch.uint8))


def test_set_rng_state_reads_old_all_device_lists(monkeypatch):
    fake = _FakeCudaGenerators(monkeypatch)
    state = rng_state(torch.device("cpu"))
    state["cuda"] = [torch.full((16,), i, dtype=torch.uint8) for i in range(3)]
    set_rng_state(state, torch.device("cuda", 2))
    ((device, written),) = fake.written
    assert device == torch.device("cuda", 2) and int(written[0]) == 2
    with pytest.raises(ValueError, match="3 device states, none for cuda:5"):
        set_rng_state(state, torch.device("cuda", 5))


def test_bad_state_is_named():
    state = rng_state(torch.device("cpu"))
    state["torch"] = [1, 2, 3]
    with pytest.raises(ValueError, match="RNG state 'torch' must be a uint8 tensor.*list"):
        set_rng_state(state)
