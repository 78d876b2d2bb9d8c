"""Multi-process training through torchrun (DDP): process group set-up and helpers."""

from __future__ import annotations

import datetime
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

__all__ = [
    "DistInfo",
    "init_distributed",
    "shutdown_distributed",
    "all_reduce_mean",
    "all_reduce_sum",
    "any_rank",
]


@dataclass(frozen=True)
class DistInfo:
    """Where this process sits in the job (world_size 1 = not distributed)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        """Whether several processes train together."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0 logs and writes checkpoints."""
        return self.rank == 0


def init_distributed(device_type: str, timeout_s: int = 600) -> DistInfo:
    """Join the process group torchrun describes in the environment (RANK, WORLD_SIZE, ...).

    gloo on CPU, nccl on CUDA. A collective that waits longer than ``timeout_s`` (a dead
    worker) raises instead of hanging forever.
    """
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return DistInfo()
    rank = int(os.environ["RANK"])
    local_rank = int(os.environ.get("LOCAL_RANK", rank))
    if not dist.is_initialized():
        backend = "nccl" if device_type == "cuda" else "gloo"
        if device_type == "cuda":
            torch.cuda.set_device(local_rank)
        dist.init_process_group(backend, timeout=datetime.timedelta(seconds=timeout_s))
    return DistInfo(rank, world_size, local_rank)


def shutdown_distributed() -> None:
    """Leave the process group if one was joined."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def all_reduce_mean(value: torch.Tensor) -> torch.Tensor:
    """Average a tensor over all processes (identity when not distributed)."""
    if _distributed():
        value = value.clone()
        dist.all_reduce(value, op=dist.ReduceOp.SUM)
        value /= dist.get_world_size()
    return value


def _distributed() -> bool:
    return dist.is_available() and dist.is_initialized()


def all_reduce_sum(value: torch.Tensor) -> torch.Tensor:
    """Sum a tensor over all processes (a copy; identity when not distributed).

    Every rank must call it with a tensor of the same shape on its training device (NCCL
    reduces CUDA tensors only): the caller builds a fixed-length tensor, never one whose
    length depends on the data a rank happened to see.
    """
    if _distributed():
        value = value.clone()
        dist.all_reduce(value, op=dist.ReduceOp.SUM)
    return value


def any_rank(flag: torch.Tensor) -> torch.Tensor:
    """Whether ``flag`` (a bool or number tensor, 0-d or not) is true on at least one process.

    Lets every rank take the same decision (e.g. skip a step together), so no rank waits in
    a gradient all-reduce that the others skipped. Element-wise for a tensor of several
    flags (one all-reduce for all); the result has ``flag``'s shape.
    """
    value = flag.detach().to(torch.float32).reshape(-1)
    if _distributed():
        value = value.clone()
        dist.all_reduce(value, op=dist.ReduceOp.MAX)
    return (value > 0).reshape(flag.shape)
