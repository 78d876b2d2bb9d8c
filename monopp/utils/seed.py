"""Seeding and RNG state capture for reproducible, resumable runs.

Two kinds of state, kept apart on purpose:

* the host generators (Python's ``random``, NumPy's global state, torch's CPU generator),
  which data loading draws from. :func:`seed_host`, :func:`host_rng_state` and
  :func:`set_host_rng_state` touch only these and never ``torch.cuda``: they run for every
  data item, also inside DataLoader workers forked after the parent initialised CUDA, where
  any CUDA call fails ("Cannot re-initialize CUDA in forked subprocess").
* the training process's full state for checkpoints: :func:`rng_state` adds the generator of
  the one CUDA device this process trains on (never every GPU's), and :func:`set_rng_state`
  restores it.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch

__all__ = [
    "seed_everything",
    "seed_host",
    "host_rng_state",
    "set_host_rng_state",
    "rng_state",
    "set_rng_state",
    "item_seed",
]


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (CPU and, lazily, every CUDA device). Once per process."""
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 - the global state libraries draw from
    torch.manual_seed(seed)


def seed_host(seed: int) -> None:
    """Seed python, numpy and torch's CPU generator only; nothing in ``torch.cuda`` is touched.

    ``torch.manual_seed`` would also call ``torch.cuda.manual_seed_all``, which reseeds every
    GPU when CUDA is initialised (or queues that for later when it is not).
    """
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002
    torch.default_generator.manual_seed(seed)


def item_seed(seed: int, epoch: int, index: int) -> int:
    """A 32-bit seed for one sample of one epoch, independent of workers and batch order.

    ``index`` -1 is reserved for the epoch's shuffling order.
    """
    return int(np.random.SeedSequence([seed, epoch, index + 1]).generate_state(1)[0])


def host_rng_state() -> dict[str, Any]:
    """The states of the python, numpy and CPU torch generators (no CUDA call)."""
    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002
        "torch": torch.get_rng_state(),
    }


def set_host_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`host_rng_state` captured (no CUDA call).

    The CPU generator's state may come back from a checkpoint loaded with a CUDA
    ``map_location``; it is moved to the CPU first.
    """
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    torch.set_rng_state(_cpu_bytes("torch", state["torch"]))


def _cuda_device(device: torch.device | str | int | None) -> torch.device | None:
    """The CUDA device whose generator a checkpoint covers, or None (no CUDA state to keep).

    None means the current CUDA device, but only once this process has initialised CUDA;
    a process that never used CUDA has no CUDA randomness to save or restore.
    """
    if device is None:
        if not torch.cuda.is_initialized():
            return None
        return torch.device("cuda", torch.cuda.current_device())
    device = torch.device("cuda", device) if isinstance(device, int) else torch.device(device)
    if device.type != "cuda":
        return None
    if device.index is None:
        return torch.device("cuda", torch.cuda.current_device())
    return device


def _cpu_bytes(name: str, value: Any) -> torch.Tensor:
    """A generator state as the CPU ByteTensor the ``set_rng_state`` functions require."""
    if not isinstance(value, torch.Tensor) or value.dtype != torch.uint8:
        got = value.dtype if isinstance(value, torch.Tensor) else type(value).__name__
        raise ValueError(f"RNG state '{name}' must be a uint8 tensor (a ByteTensor), got {got}")
    return value.cpu()


def rng_state(device: torch.device | str | int | None = None) -> dict[str, Any]:
    """Every RNG state the training process draws from, for a checkpoint.

    Args:
        device: the device this process trains on. A CUDA device adds that device's
            generator (key ``"cuda"``); a CPU device adds nothing; None adds the current
            CUDA device's generator if this process has initialised CUDA. Other GPUs are
            never touched.

    Returns:
        The host states (see :func:`host_rng_state`) plus ``"cuda"`` when asked for.
    """
    state = host_rng_state()
    cuda = _cuda_device(device)
    if cuda is not None:
        state["cuda"] = torch.cuda.get_rng_state(cuda)
    return state


def set_rng_state(state: dict[str, Any], device: torch.device | str | int | None = None) -> None:
    """Restore what :func:`rng_state` captured.

    Args:
        state: a dict from :func:`rng_state`; its tensors may live on any device (a checkpoint
            loaded with ``map_location="cuda"`` has them on the GPU). A ``"cuda"`` entry that
            is a list (older checkpoints saved every GPU's generator) restores the entry of
            ``device``'s index.
        device: the device this process trains on (as for :func:`rng_state`). The CUDA state
            is restored only to that CUDA device and only when the state has one.

    Raises:
        ValueError: when a state entry is not a uint8 tensor, or a list of CUDA states has
            no entry for the device.
    """
    set_host_rng_state(state)
    cuda = _cuda_device(device)
    saved = state.get("cuda")
    if cuda is None or saved is None:
        return
    if isinstance(saved, (list, tuple)):
        if cuda.index >= len(saved):
            raise ValueError(f"RNG state 'cuda' holds {len(saved)} device states, none for {cuda}")
        saved = saved[cuda.index]
    torch.cuda.set_rng_state(_cpu_bytes("cuda", saved), cuda)
