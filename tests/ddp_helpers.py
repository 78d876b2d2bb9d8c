"""Two-process gloo jobs for tests: a free port, the process-group join of one rank, and a
spawn with a hang guard."""

from __future__ import annotations

import os
import socket
import sys
import time

import pytest
import torch
import torch.multiprocessing as mp


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def join(rank: int, port: int, world_size: int = 2, timeout_s: int = 60):
    """Join the gloo group of a spawned test worker (one thread); returns its DistInfo."""
    sys.path.insert(0, os.path.dirname(__file__))  # the spawned process imports test helpers
    from monopp.utils.distributed import init_distributed

    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        RANK=str(rank),
        WORLD_SIZE=str(world_size),
    )
    torch.set_num_threads(1)
    return init_distributed("cpu", timeout_s=timeout_s)


def spawn(fn, args=(), nprocs: int = 2, timeout_s: float = 300) -> None:
    """``torch.multiprocessing.spawn`` that cannot hang a test: the ranks are killed and the
    test fails after ``timeout_s`` (a hang guard, not a speed bound). A rank's exception is
    raised here, as with ``mp.spawn(join=True)``."""
    context = mp.spawn(fn, args=args, nprocs=nprocs, join=False)
    deadline = time.monotonic() + timeout_s
    while not context.join(timeout=max(0.0, deadline - time.monotonic())):
        if time.monotonic() >= deadline:
            for process in context.processes:
                if process.is_alive():
                    process.kill()
            for process in context.processes:
                process.join(timeout=30)
            pytest.fail(f"{nprocs} spawned ranks did not finish within {timeout_s} s")
